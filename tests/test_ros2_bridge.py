"""``--ros2``: ROS 2 messages on the zenoh-bridge-ros2dds keys beside the project's keys, over real Zenoh
peers on loopback. The ROS 2 side is played by a plain session publishing and reading CDR (checked
with a fresh rosbags typestore), as a vehicle behind zenoh-bridge-ros2dds would."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

import numpy as np
import pytest

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.settings import StreamConfig
from grounding_service.stream import GroundingStream
from services import ros2
from services.bus import BusConfig, open_session
from services.contract import (
    Command,
    EpisodeEvent,
    FrameHeader,
    VehicleState,
    camera_key,
    command_key,
    decode_frame,
    decode_message,
    encode_frame,
    encode_message,
    episode_key,
    sim_liveliness_key,
    state_key,
)
from services.ros2_bridge import Ros2Bridge, Ros2BridgeConfig
from tests.conftest import free_port
from tests.test_server_support import harbour_frame, synth_backend

zenoh = pytest.importorskip("zenoh")
WAIT_S = 20.0
DESCRIPTION = "the yellow patrol boat"


def _store():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in ros2.EXTRA_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


class Inbox:
    """Collects (key, payload) of one key expression."""

    def __init__(self, session, key: str) -> None:
        self.items: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.subscriber = session.declare_subscriber(
            key, lambda s: self.items.put((str(s.key_expr), s.payload.to_bytes()))
        )

    def until(self, send: Callable[[], None], what: str, timeout_s: float = WAIT_S) -> tuple[str, bytes]:
        """Call ``send`` (a put on the other side) until something arrives here."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            send()
            try:
                return self.items.get(timeout=0.2)
            except queue.Empty:
                continue
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _state(seq: int) -> VehicleState:
    return VehicleState(
        vehicle="asv0",
        seq=seq,
        stamp_s=0.1 * seq,
        east_m=3.0,
        north_m=4.0,
        heading_rad=0.25,
        surge_mps=1.2,
        sway_mps=0.0,
        yaw_rate_rps=0.05,
        o_env=[0.0] * 20,
        episode_step=seq,
    )


@pytest.fixture(scope="module")
def grounder():
    built = Grounder(GroundingConfig(), backend=synth_backend())
    built.warmup()
    return built


def test_ros2_vehicle_sends_cdr_images_and_gets_detections_and_z_t(grounder) -> None:
    """The done-when round trip: CDR Image and String description in, Detection2DArray and z_t out."""
    endpoint = _endpoint()
    stream_config = StreamConfig(bus=BusConfig(listen=[endpoint]), instance="ros2test")
    bridge_config = Ros2BridgeConfig(
        bus=BusConfig(connect=[endpoint]),
        grounding_out=True,
        camera_in=True,
        description_in=True,
        yield_to=["sim", "control"],
    )
    store = _store()
    with (
        GroundingStream(stream_config, grounder) as stream,
        Ros2Bridge(bridge_config) as bridge,
        open_session(BusConfig(connect=[endpoint])) as vehicle,
    ):
        detections = Inbox(vehicle, ros2.ros2_key("boat7", ros2.DETECTIONS))
        z_ts = Inbox(vehicle, ros2.ros2_key("boat7", ros2.Z_T))
        camera = vehicle.declare_publisher(
            ros2.ros2_key("boat7", ros2.CAMERA), congestion_control=zenoh.CongestionControl.BLOCK
        )
        description = store.types["std_msgs/msg/String"](data=DESCRIPTION)
        description_cdr = bytes(store.serialize_cdr(description, "std_msgs/msg/String"))
        sent = {"n": 0}

        def send() -> None:
            n = sent["n"] = sent["n"] + 1
            vehicle.put(ros2.ros2_key("boat7", ros2.DESCRIPTION), description_cdr)
            header = FrameHeader(
                vehicle="boat7", seq=0, stamp_s=100.0 + n, width=640, height=480, frame_id="cam"
            )
            camera.put(ros2.encode_image(header, harbour_frame(seed=n)))

        key, payload = detections.until(send, "a Detection2DArray for the ROS 2 vehicle's image")
        _, z_payload = z_ts.items.get(timeout=WAIT_S)
    assert key == "boat7/grounding/detections"
    array = store.deserialize_cdr(payload, "vision_msgs/msg/Detection2DArray")
    assert array.header.frame_id == "cam" and array.header.stamp.sec > 100
    target = array.detections[0]
    assert target.id == "target" and "patrol boat" in target.results[0].hypothesis.class_id
    assert target.bbox.size_x > 0 and target.bbox.size_y > 0
    z = store.deserialize_cdr(z_payload, "std_msgs/msg/Float32MultiArray")
    assert z.layout.dim[0].label == "chi,x,y,w,h,rho,q,eta" and z.data[0] == 1.0
    assert stream.stats.frames_grounded >= 1 and bridge.stats.get("ros_image", 0) >= 1


def test_inbound_translation_yields_to_a_native_simulator() -> None:
    """A vehicle whose simulator is on the bus is not translated back in (no loop, no duplicate frames)."""
    endpoint = _endpoint()
    config = Ros2BridgeConfig(bus=BusConfig(connect=[endpoint]), camera_in=True, description_in=True)
    with open_session(BusConfig(listen=[endpoint])) as session:
        token = session.liveliness().declare_token(sim_liveliness_key("asv0"))  # held: dropped, it undeclares
        frames = Inbox(session, camera_key("boat7"))
        natives = Inbox(session, camera_key("asv0"))
        with Ros2Bridge(config) as bridge:
            header = FrameHeader(vehicle="asv0", seq=0, stamp_s=1.0, width=8, height=6)
            image = np.zeros((6, 8, 3), np.uint8)
            native = ros2.encode_image(header, image)
            foreign = ros2.encode_image(header.model_copy(update={"vehicle": "boat7"}), image)

            def send() -> None:
                session.put(ros2.ros2_key("asv0", ros2.CAMERA), native)
                session.put(ros2.ros2_key("boat7", ros2.CAMERA), foreign)

            key, payload = frames.until(send, "the foreign vehicle's frame")
            deadline = time.monotonic() + WAIT_S
            while bridge.stats.get("yielded", 0) == 0 and time.monotonic() < deadline:
                send()
                time.sleep(0.05)
        token.undeclare()
    assert key == "sgnav/boat7/camera/image_raw"
    header_back, image_back = decode_frame(payload)
    assert header_back.vehicle == "boat7" and image_back.shape == (6, 8, 3)
    assert bridge.stats["yielded"] >= 1 and natives.items.empty()


def test_simulator_role_mirrors_sensors_and_takes_twist() -> None:
    endpoint = _endpoint()
    config = Ros2BridgeConfig(bus=BusConfig(connect=[endpoint]), vehicle="asv0", sim_out=True)
    store = _store()
    with open_session(BusConfig(listen=[endpoint])) as session, Ros2Bridge(config):
        images = Inbox(session, ros2.ros2_key("asv0", ros2.CAMERA))
        compressed = Inbox(session, ros2.ros2_key("asv0", ros2.CAMERA_COMPRESSED))
        odometry = Inbox(session, ros2.ros2_key("asv0", ros2.ODOM))
        episodes = Inbox(session, ros2.ros2_key("asv0", ros2.EPISODE))
        commands = Inbox(session, command_key("asv0"))
        image = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
        header = FrameHeader(vehicle="asv0", seq=5, stamp_s=0.5, width=8, height=6)
        _, raw = images.until(
            lambda: session.put(camera_key("asv0"), encode_frame(header, image)), "an Image"
        )
        jpeg = header.model_copy(update={"encoding": "jpeg"})
        _, cmp = compressed.until(
            lambda: session.put(camera_key("asv0"), encode_frame(jpeg, image)), "a CompressedImage"
        )
        _, odom = odometry.until(
            lambda: session.put(state_key("asv0"), encode_message(_state(42))), "Odometry"
        )
        event = EpisodeEvent(vehicle="asv0", event="reset", task=1, layout="A", seed=3)
        _, episode = episodes.until(
            lambda: session.put(episode_key("asv0"), encode_message(event)), "episode"
        )
        twist = store.types["geometry_msgs/msg/Twist"](
            linear=store.types["geometry_msgs/msg/Vector3"](x=1.25, y=0.0, z=0.0),
            angular=store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=-0.1),
        )
        twist_cdr = bytes(store.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
        _, command_payload = commands.until(
            lambda: session.put(ros2.ros2_key("asv0", ros2.CMD_VEL), twist_cdr), "a Command from the Twist"
        )
    decoded = store.deserialize_cdr(raw, "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(np.asarray(decoded.data).reshape(6, 8, 3), image)
    assert store.deserialize_cdr(cmp, "sensor_msgs/msg/CompressedImage").format == "jpeg"
    assert store.deserialize_cdr(odom, "nav_msgs/msg/Odometry").pose.pose.position.y == 4.0
    assert ros2.decode_episode(episode) == event
    command = decode_message(Command, command_payload)
    assert command.seq == 42 and command.source == "ros2"  # answers the latest state (lockstep)
    assert command.v_cmd == pytest.approx(1.25 / ros2.DEFAULT_TWIST_SCALE.max_speed_mps)
    assert command.delta == pytest.approx(-0.1 / ros2.DEFAULT_TWIST_SCALE.max_yaw_rate_rps)


def test_control_role_reads_odometry_and_sends_twist() -> None:
    endpoint = _endpoint()
    seen: list[Command | None] = []

    def o_env(state: VehicleState, last: Command | None) -> list[float]:
        seen.append(last)
        return [state.surge_mps, 0.5]

    config = Ros2BridgeConfig(
        bus=BusConfig(connect=[endpoint]), vehicle="boat7", odometry_in=True, command_out=True, camera_in=True
    )
    with open_session(BusConfig(listen=[endpoint])) as session, Ros2Bridge(config, o_env=o_env):
        states = Inbox(session, state_key("boat7"))
        twists = Inbox(session, ros2.ros2_key("boat7", ros2.CMD_VEL))
        odom = ros2.encode_odometry(_state(0).model_copy(update={"vehicle": "boat7"}))
        _, state_payload = states.until(
            lambda: session.put(ros2.ros2_key("boat7", ros2.ODOM), odom), "a state"
        )
        command = Command(vehicle="boat7", seq=0, delta=0.5, v_cmd=0.4)
        _, twist_payload = twists.until(
            lambda: session.put(command_key("boat7"), encode_message(command)), "Twist"
        )
    state = decode_message(VehicleState, state_payload)
    assert (state.vehicle, state.east_m, state.north_m, state.o_env) == ("boat7", 3.0, 4.0, [1.2, 0.5])
    twist = _store().deserialize_cdr(twist_payload, "geometry_msgs/msg/Twist")
    assert twist.linear.x == pytest.approx(0.4 * ros2.DEFAULT_TWIST_SCALE.max_speed_mps)
    assert twist.angular.z == pytest.approx(0.5 * ros2.DEFAULT_TWIST_SCALE.max_yaw_rate_rps)


def test_bridge_config_is_checked() -> None:
    from services.errors import ConfigError

    with pytest.raises(ConfigError, match="one vehicle"):
        Ros2Bridge(Ros2BridgeConfig(sim_out=True))
    with pytest.raises(ConfigError, match="o_env"):
        Ros2Bridge(Ros2BridgeConfig(vehicle="asv0", odometry_in=True))


def test_o_env_of_a_ros2_vehicle_has_the_policy_layout() -> None:
    from control_client.ros2_vehicle import o_env_from_odometry
    from sim_service.sensors import O_ENV_DIM

    state = _state(0).model_copy(update={"surge_mps": 1.25, "yaw_rate_rps": -0.2})
    o_env = o_env_from_odometry(state, Command(vehicle="asv0", seq=0, delta=0.5, v_cmd=-0.25))
    assert len(o_env) == O_ENV_DIM
    assert o_env[:5] == pytest.approx(
        [0.5, 0.0, -0.2 / ros2.DEFAULT_TWIST_SCALE.max_yaw_rate_rps, 0.5, -0.25]
    )
    assert o_env[5:] == [1.0] * (O_ENV_DIM - 5)  # no range sensor: every beam clear


@pytest.mark.slow
def test_sim_run_ros2_publishes_odometry_and_steps_on_twist(tmp_path) -> None:
    """``sgnav sim run --ros2`` in lockstep: CDR Image and Odometry out; a ROS 2 Twist steps the simulator."""
    import subprocess

    from tests.conftest import SGNAV_EXE

    endpoint = _endpoint()
    command = [SGNAV_EXE, "sim", "run", "--mode", "lockstep", "--listen", endpoint, "--ros2"]
    log = (tmp_path / "sim.log").open("w")
    process = subprocess.Popen(
        [*command, "--camera-width", "160", "--camera-height", "120"], stdout=log, stderr=log
    )
    store = _store()
    try:
        with open_session(BusConfig(connect=[endpoint], connect_timeout_ms=-1)) as session:
            odometry = Inbox(session, ros2.ros2_key("asv0", ros2.ODOM))
            images = Inbox(session, ros2.ros2_key("asv0", ros2.CAMERA))
            twist = store.types["geometry_msgs/msg/Twist"](
                linear=store.types["geometry_msgs/msg/Vector3"](x=2.0, y=0.0, z=0.0),
                angular=store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            )
            twist_cdr = bytes(store.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
            cmd_vel = ros2.ros2_key("asv0", ros2.CMD_VEL)
            stamps: list[float] = []
            deadline = time.monotonic() + 60.0
            while len(set(stamps)) < 3 and time.monotonic() < deadline:
                assert process.poll() is None, (tmp_path / "sim.log").read_text()[-2000:]
                session.put(cmd_vel, twist_cdr)
                try:
                    _, payload = odometry.items.get(timeout=0.2)
                except queue.Empty:
                    continue
                stamps.append(
                    ros2.from_time(store.deserialize_cdr(payload, "nav_msgs/msg/Odometry").header.stamp)
                )
            assert len(set(stamps)) >= 3, f"the simulator did not step on ROS 2 Twist: stamps {stamps}"
            _, image_payload = images.items.get(timeout=WAIT_S)
            image = store.deserialize_cdr(image_payload, "sensor_msgs/msg/Image")
            assert (image.width, image.height, image.encoding) == (160, 120, "rgb8")
    finally:
        process.terminate()
        process.wait(timeout=30)
        log.close()


def test_serve_zenoh_ros2_answers_a_ros2_vehicle() -> None:
    """``sgnav serve --zenoh --ros2``: the server's own stream and the stream's translator answer a ROS 2
    vehicle's CDR Image and String description with Detection2DArray and z_t; closing stops both."""
    from grounding_service.server_cli import build_server_config
    from tests.test_server_support import serve

    endpoint = _endpoint()
    config = build_server_config(listen=endpoint, instance="ros2serve", ros2=True, log_level="warning")
    assert config.zenoh and config.stream.ros2  # --ros2 turns the stream on, as --listen does
    store = _store()
    description = bytes(
        store.serialize_cdr(store.types["std_msgs/msg/String"](data=DESCRIPTION), "std_msgs/msg/String")
    )
    with open_session(BusConfig(connect=[endpoint], connect_timeout_ms=-1)) as vehicle:
        with serve(config, backend=synth_backend()) as running:
            detections = Inbox(vehicle, ros2.ros2_key("boat9", ros2.DETECTIONS))
            z_ts = Inbox(vehicle, ros2.ros2_key("boat9", ros2.Z_T))
            sent = {"n": 0}

            def send() -> None:
                n = sent["n"] = sent["n"] + 1
                vehicle.put(ros2.ros2_key("boat9", ros2.DESCRIPTION), description)
                header = FrameHeader(vehicle="boat9", seq=0, stamp_s=50.0 + n, width=640, height=480)
                vehicle.put(
                    ros2.ros2_key("boat9", ros2.CAMERA_COMPRESSED),
                    ros2.encode_compressed_image(header, harbour_frame(seed=n)),
                )

            key, payload = detections.until(send, "a Detection2DArray from sgnav serve --ros2")
            _, z_payload = z_ts.items.get(timeout=WAIT_S)
            assert running.service.stream is not None and running.service.stream.stats.frames_grounded >= 1
        # The server stopped: nothing answers the vehicle on the ROS 2 keys any more.
        while not detections.items.empty():
            detections.items.get_nowait()
        send()
        with pytest.raises(queue.Empty):
            detections.items.get(timeout=1.5)
    assert key == "boat9/grounding/detections"
    array = store.deserialize_cdr(payload, "vision_msgs/msg/Detection2DArray")
    assert array.header.stamp.sec >= 50
    assert (
        array.detections[0].id == "target"
        and "patrol boat" in array.detections[0].results[0].hypothesis.class_id
    )
    z = store.deserialize_cdr(z_payload, "std_msgs/msg/Float32MultiArray")
    assert z.layout.dim[0].label == "chi,x,y,w,h,rho,q,eta" and z.data[0] == 1.0


def test_the_bridges_bus_keeps_the_services_tls_and_login(tmp_path) -> None:
    """The translator beside a service joins the bus as the service does: same TLS files, user and
    password, message size; only its endpoints change (connect where the service listens, never listen)."""
    from services.bus import TlsConfig
    from services.ros2_bridge import companion_bus, control_bridge, grounding_bridge, simulator_bridge

    password = tmp_path / "password"
    password.write_text("s3cret\n")
    tls = TlsConfig(
        root_ca_certificate=tmp_path / "ca.pem",
        listen_certificate=tmp_path / "sim.pem",
        listen_private_key=tmp_path / "sim.key",
        verify_name_on_connect=False,
    )
    listening = BusConfig(
        listen=["tls/0.0.0.0:7447"],
        connect=["tls/router.example:7448"],
        tls=tls,
        user="asv0",
        password_file=password,
        max_message_bytes=32 * 1024 * 1024,
        connect_timeout_ms=-1,
    )
    client = BusConfig(
        mode="client",
        connect=["tls/router.example:7448"],
        tls=TlsConfig(root_ca_certificate=tmp_path / "ca.pem"),
        user="grounding",
        password_file=password,
    )
    for service_bus in (listening, client):
        for bus in (
            companion_bus(service_bus),
            simulator_bridge(service_bus, "asv0").config.bus,
            grounding_bridge(service_bus).config.bus,
            control_bridge(service_bus, "asv0", lambda state, command: []).config.bus,
        ):
            assert bus.listen == []
            assert bus.tls == service_bus.tls and bus.tls is not service_bus.tls
            assert (bus.user, bus.password_file, bus.secret()) == (service_bus.user, password, "s3cret")
            assert bus.locked and bus.max_message_bytes == service_bus.max_message_bytes
            assert bus.connect_timeout_ms == service_bus.connect_timeout_ms
            settings = bus.zenoh_settings()
            assert settings["transport/auth/usrpwd/user"] == service_bus.user
            assert settings["transport/link/tls/root_ca_certificate"] == str(tmp_path / "ca.pem")
            assert "listen/endpoints" not in settings
    assert companion_bus(listening).connect == ["tls/127.0.0.1:7447", "tls/router.example:7448"]
    assert companion_bus(listening).mode == "peer"
    # A locked bus's services are clients of the router: so is their bridge (no peer-to-peer links).
    assert companion_bus(client).mode == "client" and companion_bus(client).connect == client.connect
