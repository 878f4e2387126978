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
from sgnav.recording import CHANNELS, topic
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
