"""``sgnav view``: a real Zenoh peer publishes a loop's messages, a plain WebSocket client speaking the
Foxglove WebSocket protocol receives them (server info, advertised channels, subscribed messages)."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import numpy as np
import pytest

from services import ros2
from services.bus import BusConfig, open_session
from services.contract import (
    Command,
    EpisodeEvent,
    FrameHeader,
    VehicleState,
    camera_key,
    command_key,
    encode_frame,
    encode_message,
    episode_key,
    state_key,
)
from services.recording import CHANNELS, topic
from sgnav.view import LiveView, ViewConfig
from tests.conftest import free_port

zenoh = pytest.importorskip("zenoh")
websockets = pytest.importorskip("websockets")

VEHICLE = "asv0"
#: The protocol's subprotocol names: the classic one and the foxglove-sdk server's current name for it.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
WAIT_S = 15.0


class LoopOnTheBus(threading.Thread):
    """Publishes what a running loop would: a reset event, then states, frames and commands at 20 Hz."""

    def __init__(self, session) -> None:
        super().__init__(daemon=True)
        self.session = session
        self.stop = threading.Event()

    def run(self) -> None:
        camera = self.session.declare_publisher(
            camera_key(VEHICLE), congestion_control=zenoh.CongestionControl.BLOCK
        )
        frame = np.full((48, 64, 3), 90, dtype=np.uint8)
        reset = EpisodeEvent(
            vehicle=VEHICLE, event="reset", task=1, layout="A", seed=3, info={"distractors": "none"}
        )
        deadline = time.monotonic() + WAIT_S
        seq = 0
        while not self.stop.is_set() and time.monotonic() < deadline:
            t = 0.1 * seq
            if seq % 20 == 0:
                self.session.put(episode_key(VEHICLE), encode_message(reset))
            header = FrameHeader(vehicle=VEHICLE, seq=seq, stamp_s=t, width=64, height=48)
            camera.put(encode_frame(header, frame))
            state = VehicleState(
                vehicle=VEHICLE,
                seq=seq,
                stamp_s=t,
                east_m=1.5,
                north_m=-2.0,
                heading_rad=0.5,
                surge_mps=1.0,
                sway_mps=0.0,
                yaw_rate_rps=0.0,
                o_env=[0.0] * 20,
            )
            self.session.put(state_key(VEHICLE), encode_message(state))
            command = Command(vehicle=VEHICLE, seq=seq, delta=0.25, v_cmd=0.5)
            self.session.put(command_key(VEHICLE), encode_message(command))
            seq += 1
            time.sleep(0.05)


async def _foxglove_client(port: int, wanted: list[str]) -> tuple[dict, dict[str, dict], dict[str, bytes]]:
    """Read serverInfo and the advertised channels, subscribe to ``wanted``, get one message of each."""
    uri = f"ws://127.0.0.1:{port}"
    async with websockets.connect(uri, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        info = json.loads(await asyncio.wait_for(ws.recv(), WAIT_S))
        channels: dict[str, dict] = {}
        while not set(wanted) <= set(channels):
            message = json.loads(await asyncio.wait_for(ws.recv(), WAIT_S))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
        subscriptions = {index + 1: topic_ for index, topic_ in enumerate(wanted)}
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": i, "channelId": channels[t]["id"]} for i, t in subscriptions.items()
                    ],
                }
            )
        )
        received: dict[str, bytes] = {}
        deadline = time.monotonic() + WAIT_S
        while set(received) != set(wanted):
            assert time.monotonic() < deadline, f"only {sorted(received)} arrived of {wanted}"
            raw = await asyncio.wait_for(ws.recv(), WAIT_S)
            if (
                isinstance(raw, bytes) and raw[0] == 0x01
            ):  # messageData: op, subscription id, log time, payload
                subscription, _log_time = struct.unpack_from("<IQ", raw, 1)
                received.setdefault(subscriptions[subscription], raw[13:])
        return info, channels, received


def test_live_view_relays_the_bus_to_a_foxglove_websocket_client() -> None:
    from rosbags.typesys import Stores, get_typestore

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    wanted = [
        topic(VEHICLE, "odom"),
        topic(VEHICLE, "camera"),
        topic(VEHICLE, "cmd_vel"),
        topic(VEHICLE, "scene"),
    ]
    with open_session(BusConfig(listen=[endpoint])) as session:
        config = ViewConfig(
            vehicle=VEHICLE, port=0, bus=BusConfig(connect=[endpoint], connect_timeout_ms=5000)
        )
        with LiveView(config) as view:
            loop = LoopOnTheBus(session)
            loop.start()
            try:
                info, channels, received = asyncio.run(_foxglove_client(view.port, wanted))
            finally:
                loop.stop.set()
                loop.join()
    assert info["op"] == "serverInfo" and info["name"] == "sgnav"
    # Every recording channel is advertised, with its ROS 2 schema embedded.
    for name, (_, typename) in CHANNELS.items():
        advertised = channels[topic(VEHICLE, name)]
        assert (advertised["encoding"], advertised["schemaName"], advertised["schemaEncoding"]) == (
            "cdr",
            typename,
            "ros2msg",
        )
        assert advertised["schema"] == ros2.message_definition(typename)
    store = get_typestore(Stores.ROS2_HUMBLE)
    odometry = store.deserialize_cdr(received[topic(VEHICLE, "odom")], "nav_msgs/msg/Odometry")
    assert (odometry.pose.pose.position.x, odometry.pose.pose.position.y) == (1.5, -2.0)
    image = store.deserialize_cdr(received[topic(VEHICLE, "camera")], "sensor_msgs/msg/CompressedImage")
    assert image.format == "jpeg" and bytes(image.data[:2]) == b"\xff\xd8"
    twist = store.deserialize_cdr(received[topic(VEHICLE, "cmd_vel")], "geometry_msgs/msg/Twist")
    assert twist.linear.x == pytest.approx(0.5 * ros2.DEFAULT_TWIST_SCALE.max_speed_mps)
    scene = store.deserialize_cdr(received[topic(VEHICLE, "scene")], "visualization_msgs/msg/MarkerArray")
    assert any(marker.ns == "objects" for marker in scene.markers)


def test_view_command_is_registered() -> None:
    from typer.testing import CliRunner

    from sgnav.cli import build_app

    result = CliRunner().invoke(build_app(), ["view", "--help"])
    assert result.exit_code == 0, result.output
    for option in ("--connect", "--vehicle", "--port", "--host"):
        assert option in result.output


def test_relay_records_the_bus_to_mcap_without_a_server(tmp_path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "bus.mcap"
    with open_session(BusConfig(listen=[endpoint])) as session:
        config = ViewConfig(
            vehicle=VEHICLE,
            serve=False,
            record=path,
            scene=(1, "A", "none", 3),
            bus=BusConfig(connect=[endpoint], connect_timeout_ms=5000),
        )
        view = LiveView(config).start()
        loop = LoopOnTheBus(session)
        loop.start()
        try:
            deadline = time.monotonic() + WAIT_S
            while view.relayed.get("odom", 0) < 5 and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            loop.stop.set()
            loop.join()
            view.stop()
    topics: dict[str, int] = {}
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == topic(VEHICLE, "odom"):
                assert message.log_time == round(ros2.from_time(decoded.header.stamp) * 1e9)  # sim time
    assert topics[topic(VEHICLE, "odom")] >= 5 and topics[topic(VEHICLE, "scene")] >= 1
    assert topics[topic(VEHICLE, "cmd_vel")] >= 1 and topics[topic(VEHICLE, "camera")] >= 1


@pytest.mark.slow
def test_sgnav_up_records_the_episode(tmp_path) -> None:
    """``sgnav up --record``: the loop's episode, from the bus, in an MCAP file ending with its outcome."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from sgnav.loop import load_loop_config
    from sgnav.up import run_up

    loop = load_loop_config().model_copy(update={"zenoh_port": free_port(), "grounding_port": free_port()})
    path = tmp_path / "up.mcap"
    outcome, exits = run_up(loop, tmp_path / "logs", timeout_s=240.0, record=path)
    assert outcome is not None and outcome.outcome == "success", exits
    counts: dict[str, int] = {}
    events = []
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == topic(VEHICLE, "episode"):
                events.append(json.loads(decoded.data))
    assert counts[topic(VEHICLE, "cmd_vel")] >= outcome.steps - 2
    assert counts[topic(VEHICLE, "detections")] >= 1 and counts[topic(VEHICLE, "scene")] >= 1
    assert events[-1]["event"] == "done" and events[-1]["outcome"] == "success"
