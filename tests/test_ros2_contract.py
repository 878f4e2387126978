"""The ROS 2 side of the wire contract (services.ros2): bridge keys, CDR codecs and conversions.

Payloads are checked with readers that are not ours: a fresh rosbags typestore (its own CDR
deserialiser) and mcap-ros2-support's independent CDR decoder built from the embedded message
definitions; the bridge keys with a real Zenoh session pair on loopback.
"""

from __future__ import annotations

import math
import queue

import numpy as np
import pytest

from services import ros2
from services.contract import (
    CAMERA_WILDCARD,
    Z_FIELDS,
    CandidateOut,
    Command,
    DescriptionMessage,
    EpisodeEvent,
    FrameHeader,
    GroundingMessage,
    GroundingResult,
    ImageSize,
    PromptsOut,
    TargetOut,
    VehicleState,
)
from services.errors import ContractError
from tests.conftest import free_port

VEHICLE = "asv0"


def _fresh_store():
    """A rosbags typestore that is not services.ros2's (vision_msgs registered from the .msg text)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in ros2.EXTRA_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _mcap_decode(typename: str, payload: bytes):
    """Decode CDR with mcap-ros2-support's decoder, from the message definition we embed in recordings."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    schema = Schema(id=1, name=typename, encoding="ros2msg", data=ros2.message_definition(typename).encode())
    decoder = DecoderFactory().decoder_for("cdr", schema)
    assert decoder is not None
    return decoder(payload)


def _frame(width: int = 64, height: int = 48) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)


def _state() -> VehicleState:
    return VehicleState(
        vehicle=VEHICLE,
        seq=7,
        stamp_s=12.3,
        east_m=-4.5,
        north_m=17.25,
        heading_rad=2.1,
        surge_mps=1.4,
        sway_mps=-0.05,
        yaw_rate_rps=0.12,
        o_env=[0.1] * 20,
        episode_step=7,
    )


def _grounding(target: bool = True) -> GroundingMessage:
    result = GroundingResult(
        description="the yellow patrol boat",
        target=TargetOut(box=[100.0, 80.0, 180.0, 130.0], score=0.87, phrase="yellow patrol boat")
        if target
        else None,
        z_t=[1.0, 0.4, 0.3, 0.2, 0.1, 0.02, 0.9, 0.0] if target else [0.0] * 7 + [1.0],
        candidates=[
            CandidateOut(
                box=[100.0, 80.0, 180.0, 130.0], phrase="yellow patrol boat", det_score=0.8, similarity=0.9
            ),
            CandidateOut(
                box=[10.0, 20.0, 30.0, 60.0], phrase="red buoy", det_score=0.6, rejected_by="semantic"
            ),
        ],
        prompts=PromptsOut(positive=["yellow patrol boat"], negative=["red buoy"]),
        timings_ms={"total": 3.0},
        image=ImageSize(width=320, height=240),
        session=VEHICLE,
    )
    return GroundingMessage(vehicle=VEHICLE, frame_seq=4, frame_stamp_s=0.5, result=result)


# --------------------------------------------------------------------------- keys
def test_bridge_key_mapping() -> None:
    assert ros2.ros2_topic(VEHICLE, ros2.CAMERA) == "/asv0/camera/image_raw"
    assert ros2.ros2_key(VEHICLE, ros2.CAMERA) == "asv0/camera/image_raw"
    assert ros2.topic_to_key("/asv0/cmd_vel") == "asv0/cmd_vel"
    assert ros2.key_to_topic("asv0/cmd_vel") == "/asv0/cmd_vel"
    assert ros2.ros2_wildcard(ros2.DETECTIONS) == "*/grounding/detections"
    assert ros2.vehicle_from_ros2_key("boat7/camera/image_raw", ros2.CAMERA) == "boat7"
    assert ros2.msgtype(ros2.ODOM) == "nav_msgs/msg/Odometry"
    for bad in ("sgnav/asv0/camera/image_raw", "camera/image_raw", "asv0/odom"):
        with pytest.raises(ContractError):
            ros2.vehicle_from_ros2_key(bad, ros2.CAMERA)
    with pytest.raises(ContractError):
        ros2.ros2_key("bad id", ros2.CAMERA)
    with pytest.raises(ContractError):
        ros2.ros2_key(VEHICLE, "no/such/topic")


def test_ros2_keys_and_project_keys_do_not_overlap() -> None:
    zenoh = pytest.importorskip("zenoh")
    ros_camera = zenoh.KeyExpr(ros2.ros2_wildcard(ros2.CAMERA))
    assert not ros_camera.intersects(zenoh.KeyExpr("sgnav/asv0/camera/image_raw"))
    assert not zenoh.KeyExpr(CAMERA_WILDCARD).intersects(zenoh.KeyExpr(ros2.ros2_key(VEHICLE, ros2.CAMERA)))
    assert ros_camera.intersects(zenoh.KeyExpr(ros2.ros2_key(VEHICLE, ros2.CAMERA)))


def test_twist_scale_is_the_simulators() -> None:
    from sim_service.dynamics import VesselParams

    params, scale = VesselParams(), ros2.DEFAULT_TWIST_SCALE
    assert scale.max_speed_mps == params.max_speed_mps
    assert scale.max_reverse_speed_mps == params.max_reverse_speed_mps
    assert scale.max_yaw_rate_rps == pytest.approx(params.max_yaw_rate_rps)


def test_z_fields_come_from_the_target_state_module() -> None:
    assert ros2.Z_FIELDS == tuple(Z_FIELDS)
    assert ros2.Z_T_LABEL == "chi,x,y,w,h,rho,q,eta"


# --------------------------------------------------------------------------- camera
def test_image_round_trip_and_third_party_decoders() -> None:
    frame = _frame()
    header = FrameHeader(vehicle=VEHICLE, seq=3, stamp_s=1.25, width=64, height=48, frame_id="camera")
    payload = ros2.encode_image(header, frame)
    assert payload[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation, as DDS puts it on the wire

    decoded_header, decoded = ros2.decode_image(payload, VEHICLE, seq=3)
    assert decoded_header == header
    np.testing.assert_array_equal(decoded, frame)

    message = _fresh_store().deserialize_cdr(payload, "sensor_msgs/msg/Image")
    assert (message.width, message.height, message.encoding, message.step) == (64, 48, "rgb8", 192)
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (1, 250_000_000)
    np.testing.assert_array_equal(np.asarray(message.data).reshape(48, 64, 3), frame)

    other = _mcap_decode("sensor_msgs/msg/Image", payload)
    assert (other.width, other.height, other.header.frame_id) == (64, 48, "camera")
    assert bytes(other.data) == frame.tobytes()


def test_image_from_a_ros_camera_bgr8_with_row_padding() -> None:
    """A ROS driver's bgr8 image with padded rows (step > width * 3) decodes to the same RGB frame."""
    store = _fresh_store()
    frame = _frame(10, 4)
    bgr = frame[..., ::-1]
    padded = np.zeros((4, 36), dtype=np.uint8)
    padded[:, :30] = bgr.reshape(4, 30)
    types = store.types
    message = types["sensor_msgs/msg/Image"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=5, nanosec=1), frame_id="cam"
        ),
        height=4,
        width=10,
        encoding="bgr8",
        is_bigendian=0,
        step=36,
        data=padded.reshape(-1),
    )
    header, rgb = ros2.decode_image(
        bytes(store.serialize_cdr(message, "sensor_msgs/msg/Image")), "boat7", seq=9
    )
    assert (header.vehicle, header.seq, header.width, header.height, header.frame_id) == (
        "boat7",
        9,
        10,
        4,
        "cam",
    )
    assert header.stamp_s == pytest.approx(5.000000001)
    np.testing.assert_array_equal(rgb, frame)


def test_bad_images_are_contract_errors() -> None:
    with pytest.raises(ContractError):
        ros2.decode_image(b"\x00\x01\x00\x00garbage", VEHICLE)
    store = _fresh_store()
    types = store.types
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
    )
    odd = types["sensor_msgs/msg/Image"](
        header=header,
        height=2,
        width=2,
        encoding="32FC1",
        is_bigendian=0,
        step=8,
        data=np.zeros(16, np.uint8),
    )
    with pytest.raises(ContractError, match="32FC1"):
        ros2.decode_image(bytes(store.serialize_cdr(odd, "sensor_msgs/msg/Image")), VEHICLE)
    short = types["sensor_msgs/msg/Image"](
        header=header, height=2, width=2, encoding="rgb8", is_bigendian=0, step=6, data=np.zeros(5, np.uint8)
    )
    with pytest.raises(ContractError, match="bytes"):
        ros2.decode_image(bytes(store.serialize_cdr(short, "sensor_msgs/msg/Image")), VEHICLE)


def test_compressed_image_round_trip() -> None:
    frame = np.zeros((48, 64, 3), dtype=np.uint8)
    frame[:, :32] = (200, 30, 30)
    header = FrameHeader(vehicle=VEHICLE, seq=0, stamp_s=2.0, width=64, height=48)
    payload = ros2.encode_compressed_image(header, frame)
    message = _fresh_store().deserialize_cdr(payload, "sensor_msgs/msg/CompressedImage")
    assert message.format == "jpeg" and bytes(message.data[:2]) == b"\xff\xd8"
    decoded_header, decoded = ros2.decode_compressed_image(payload, VEHICLE)
    assert (decoded_header.width, decoded_header.height, decoded_header.stamp_s) == (64, 48, 2.0)
    assert np.abs(decoded.astype(int) - frame.astype(int)).mean() < 3.0


# --------------------------------------------------------------------------- state, command, strings
def test_odometry_round_trip() -> None:
    state = _state()
    payload = ros2.encode_odometry(state)
    message = _fresh_store().deserialize_cdr(payload, "nav_msgs/msg/Odometry")
    assert (message.header.frame_id, message.child_frame_id) == ("map", "asv0/base_link")
    assert (message.pose.pose.position.x, message.pose.pose.position.y) == (-4.5, 17.25)
    q = message.pose.pose.orientation
    assert math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z) == pytest.approx(2.1)
    assert (message.twist.twist.linear.x, message.twist.twist.angular.z) == (1.4, 0.12)
    assert _mcap_decode("nav_msgs/msg/Odometry", payload).twist.twist.linear.y == -0.05

    back = ros2.decode_odometry(payload, VEHICLE, seq=7, o_env=state.o_env, episode_step=7)
    assert (back.vehicle, back.seq, back.o_env, back.episode_step) == (VEHICLE, 7, state.o_env, 7)
    for field in ("east_m", "north_m", "heading_rad", "surge_mps", "sway_mps", "yaw_rate_rps", "stamp_s"):
        assert getattr(back, field) == pytest.approx(getattr(state, field), abs=1e-9)


@pytest.mark.parametrize(("delta", "v_cmd"), [(0.5, 0.8), (-1.0, -0.6), (0.0, 0.0), (1.0, 1.0)])
def test_twist_round_trip(delta: float, v_cmd: float) -> None:
    command = Command(vehicle=VEHICLE, seq=2, delta=delta, v_cmd=v_cmd)
    payload = ros2.encode_twist(command)
    message = _fresh_store().deserialize_cdr(payload, "geometry_msgs/msg/Twist")
    scale = ros2.DEFAULT_TWIST_SCALE
    speed = v_cmd * (scale.max_speed_mps if v_cmd >= 0 else scale.max_reverse_speed_mps)
    assert message.linear.x == pytest.approx(speed)
    assert message.angular.z == pytest.approx(delta * scale.max_yaw_rate_rps)
    back = ros2.decode_twist(payload, VEHICLE, seq=2)
    assert (back.delta, back.v_cmd) == (pytest.approx(delta), pytest.approx(v_cmd))


def test_twist_beyond_the_range_is_clipped() -> None:
    store = _fresh_store()
    types = store.types
    vector = types["geometry_msgs/msg/Vector3"]
    fast = types["geometry_msgs/msg/Twist"](
        linear=vector(x=10.0, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=-3.0)
    )
    command = ros2.decode_twist(bytes(store.serialize_cdr(fast, "geometry_msgs/msg/Twist")), VEHICLE)
    assert (command.delta, command.v_cmd) == (-1.0, 1.0)
    nan = types["geometry_msgs/msg/Twist"](
        linear=vector(x=math.nan, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=0.0)
    )
    with pytest.raises(ContractError, match="non-finite"):
        ros2.decode_twist(bytes(store.serialize_cdr(nan, "geometry_msgs/msg/Twist")), VEHICLE)


def test_strings_description_and_episode() -> None:
    description = DescriptionMessage(vehicle=VEHICLE, description="the large green buoy")
    payload = ros2.encode_description(description)
    assert _fresh_store().deserialize_cdr(payload, "std_msgs/msg/String").data == "the large green buoy"
    assert ros2.decode_description(payload, VEHICLE) == description
    with pytest.raises(ContractError):
        ros2.decode_description(ros2.encode_string("   "), VEHICLE)
    event = EpisodeEvent(
        vehicle=VEHICLE, event="done", task=1, step=40, outcome="success", info={"steps": 40}
    )
    assert ros2.decode_episode(ros2.encode_episode(event)) == event


# --------------------------------------------------------------------------- grounding
def test_detections_round_trip() -> None:
    message = _grounding()
    payload = ros2.encode_detections(message)
    decoded = _fresh_store().deserialize_cdr(payload, "vision_msgs/msg/Detection2DArray")
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (0, 500_000_000)
    target = decoded.detections[0]
    assert target.id == "target"
    assert target.results[0].hypothesis.class_id == "yellow patrol boat"
    assert target.results[0].hypothesis.score == pytest.approx(0.87)
    assert (target.bbox.center.position.x, target.bbox.center.position.y) == (140.0, 105.0)
    assert (target.bbox.size_x, target.bbox.size_y) == (80.0, 50.0)
    assert [d.id for d in decoded.detections[1:]] == ["candidate:0:kept", "candidate:1:semantic"]
    other = _mcap_decode("vision_msgs/msg/Detection2DArray", payload)
    assert other.detections[2].results[0].hypothesis.class_id == "red buoy"

    back = ros2.decode_detections(payload)
    assert back.stamp_s == 0.5 and back.target == message.result.target
    assert [(c.box, c.phrase, c.rejected_by) for c in back.candidates] == [
        ([100.0, 80.0, 180.0, 130.0], "yellow patrol boat", None),
        ([10.0, 20.0, 30.0, 60.0], "red buoy", "semantic"),
    ]
    empty = ros2.decode_detections(ros2.encode_detections(_grounding(target=False)))
    assert empty.target is None and len(empty.candidates) == 2


def test_z_t_layout_names_the_fields() -> None:
    z = [1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.75, 0.0]
    payload = ros2.encode_z_t(z)
    decoded = _fresh_store().deserialize_cdr(payload, "std_msgs/msg/Float32MultiArray")
    (dimension,) = decoded.layout.dim
    assert dimension.label.split(",") == list(Z_FIELDS)
    assert (dimension.size, dimension.stride, decoded.layout.data_offset) == (8, 8, 0)
    assert ros2.decode_z_t(payload) == z
    assert ros2.z_t_fields(z)["q"] == 0.75
    with pytest.raises(ContractError):
        ros2.encode_z_t([1.0, 2.0])
    store = _fresh_store()
    types = store.types
    unlabelled = types["std_msgs/msg/Float32MultiArray"](
        layout=types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.zeros(8, np.float32)
    )
    with pytest.raises(ContractError, match="not z_t"):
        ros2.decode_z_t(bytes(store.serialize_cdr(unlabelled, "std_msgs/msg/Float32MultiArray")))


def test_time_conversion_edges() -> None:
    assert (ros2.to_time(0.9999999999).sec, ros2.to_time(0.9999999999).nanosec) == (1, 0)
    assert ros2.from_time(ros2.to_time(-1.5)) == -1.5
    with pytest.raises(ContractError):
        ros2.to_time(math.inf)


# --------------------------------------------------------------------------- over Zenoh
def test_cdr_image_on_the_bridge_key_over_zenoh() -> None:
    """A ROS 2 camera behind zenoh-bridge-ros2dds: a CDR Image on ``asv0/camera/image_raw`` between peers."""
    zenoh = pytest.importorskip("zenoh")
    from services.bus import BusConfig, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    received: queue.Queue[tuple[str, bytes]] = queue.Queue()
    frame = _frame(320, 240)
    with open_session(BusConfig(listen=[endpoint])) as receiver:
        subscriber = receiver.declare_subscriber(
            ros2.ros2_wildcard(ros2.CAMERA), lambda s: received.put((str(s.key_expr), s.payload.to_bytes()))
        )
        with open_session(BusConfig(connect=[endpoint])) as vehicle:
            camera = vehicle.declare_publisher(
                ros2.ros2_key(VEHICLE, ros2.CAMERA), congestion_control=zenoh.CongestionControl.BLOCK
            )
            header = FrameHeader(vehicle=VEHICLE, seq=0, stamp_s=3.5, width=320, height=240)
            payload = ros2.encode_image(header, frame)
            for _ in range(50):  # until the subscription has propagated to the publisher's peer
                camera.put(payload)
                try:
                    key, data = received.get(timeout=0.1)
                    break
                except queue.Empty:
                    continue
            else:
                raise AssertionError("no CDR Image arrived on the bridge key")
        subscriber.undeclare()
    assert key == "asv0/camera/image_raw"
    vehicle_id = ros2.vehicle_from_ros2_key(key, ros2.CAMERA)
    decoded_header, decoded = ros2.decode_image(data, vehicle_id, seq=0)
    assert (decoded_header.vehicle, decoded_header.stamp_s) == (VEHICLE, 3.5)
    np.testing.assert_array_equal(decoded, frame)
