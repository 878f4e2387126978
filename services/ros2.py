"""The ROS 2 side of the wire contract: topics, Zenoh keys and CDR codecs of the ROS 2 messages.

A ROS 2 vehicle reaches the bus through ``zenoh-bridge-ros2dds`` (eclipse-zenoh/zenoh-plugin-ros2dds).
The bridge routes every ROS 2 topic to the Zenoh key expression that is the topic name without its
leading slash, the bridge's ``namespace`` option (default ``/``) prefixed to every topic it routes,
the payload being the message's CDR serialisation as on DDS (4-byte encapsulation header, then the
fields); the message type is not in the key, it travels in the bridge's admin space and liveliness
tokens (``@/<zenoh id>/@ros2_lv/...``). So a vehicle whose bridge runs with ``namespace: "/asv0"``
and whose nodes publish ``/camera/image_raw`` puts its frames on ``asv0/camera/image_raw``; any
Zenoh application reading or writing that key with CDR payloads talks to its ROS 2 nodes. (Keys of
``rmw_zenoh``, ``<domain>/<topic>/<type>/<hash>``, are a different scheme and not used here.)

Per vehicle ``{v}`` (the ROS namespace is the vehicle id), beside the project's own ``sgnav/{v}/...``
keys of :mod:`services.contract`::

    ROS 2 topic (Zenoh key: no '/')    type
    /{v}/camera/image_raw              sensor_msgs/msg/Image (rgb8; bgr8, rgba8, bgra8, mono8 read)
    /{v}/camera/image_raw/compressed   sensor_msgs/msg/CompressedImage (jpeg; png read)
    /{v}/odom                          nav_msgs/msg/Odometry
    /{v}/cmd_vel                       geometry_msgs/msg/Twist
    /{v}/episode                       std_msgs/msg/String (EpisodeEvent JSON)
    /{v}/grounding/description         std_msgs/msg/String
    /{v}/grounding/detections          vision_msgs/msg/Detection2DArray
    /{v}/grounding/z_t                 std_msgs/msg/Float32MultiArray

Conventions:

* Frames: ``map`` is the simulator's east-north plane (REP 103 ENU: x east, y north, yaw counter-
  clockwise from east, exactly the project's heading); ``{v}/base_link`` is the hull (x forward,
  y to port, as the simulator's surge and sway); the camera's frame id is ``FrameHeader.frame_id``.
* Stamps: ``builtin_interfaces/Time`` from ``stamp_s`` (sim or vehicle time, seconds).
* ``Twist`` carries physical commands: ``angular.z = delta * max_yaw_rate`` (rad/s, positive to port)
  and ``linear.x = v_cmd * max_speed`` (``max_reverse_speed`` below zero), :class:`TwistScale`,
  whose defaults are the simulator's ``VesselParams``.
* ``Detection2DArray``: the header is the grounded frame's; ``detections[0]`` with ``id == "target"``
  is the grounded target (``results[0].hypothesis`` = its phrase as ``class_id`` and its score), then
  one detection per candidate with ``id`` ``"candidate:<index>:<rejected_by or kept>"`` and the
  detector score. Boxes are in the grounded frame's pixels (centre and size). No target: no
  ``"target"`` detection.
* ``Float32MultiArray`` for z_t: ``layout.dim = [{label: "chi,x,y,w,h,rho,q,eta", size: 8, stride: 8}]``
  (the field names of the target state in order), ``data`` the 8 values.
* ``std_msgs/msg/String`` on ``episode`` holds the ``EpisodeEvent`` JSON of :mod:`services.contract`.

vision_msgs (4.x, Humble and later) and foxglove_msgs (image annotations, for recordings and the
live view) are not in rosbags' typestore: their ``.msg`` definitions are registered from the text
below. CDR (de)serialisation is rosbags' (its typestore); every decoder raises ``ContractError``.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.contract import (
    VEHICLE_ID_PATTERN,
    CandidateOut,
    Command,
    DescriptionMessage,
    EpisodeEvent,
    FrameHeader,
    GroundingMessage,
    TargetOut,
    VehicleState,
    decode_message,
    encode_message,
)
from services.errors import ContractError
from services.target_state import Z_FIELDS

# --------------------------------------------------------------------------- topics and keys
#: Topic (relative to the vehicle's namespace) -> ROS 2 message type.
TOPICS: dict[str, str] = {
    "camera/image_raw": "sensor_msgs/msg/Image",
    "camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "odom": "nav_msgs/msg/Odometry",
    "cmd_vel": "geometry_msgs/msg/Twist",
    "episode": "std_msgs/msg/String",
    "grounding/description": "std_msgs/msg/String",
    "grounding/detections": "vision_msgs/msg/Detection2DArray",
    "grounding/z_t": "std_msgs/msg/Float32MultiArray",
}
CAMERA = "camera/image_raw"
CAMERA_COMPRESSED = "camera/image_raw/compressed"
ODOM = "odom"
CMD_VEL = "cmd_vel"
EPISODE = "episode"
DESCRIPTION = "grounding/description"
DETECTIONS = "grounding/detections"
Z_T = "grounding/z_t"

#: Frame ids (see the module docstring).
MAP_FRAME = "map"
TARGET_DETECTION_ID = "target"
Z_T_LABEL = ",".join(Z_FIELDS)


def _vehicle(vehicle: str) -> str:
    import re

    if not re.fullmatch(VEHICLE_ID_PATTERN, vehicle or ""):
        raise ContractError(
            f"vehicle id {vehicle!r} is invalid: use 1-64 letters, digits, '_' or '-' (e.g. 'asv0')"
        )
    return vehicle


def _topic_name(name: str) -> str:
    if name not in TOPICS:
        raise ContractError(f"unknown SGNav ROS 2 topic {name!r}: expected one of {sorted(TOPICS)}")
    return name


def ros2_topic(vehicle: str, name: str) -> str:
    """The ROS 2 topic of ``name`` in the vehicle's namespace (``/asv0/odom``)."""
    return f"/{_vehicle(vehicle)}/{_topic_name(name)}"


def topic_to_key(topic: str) -> str:
    """The Zenoh key ``zenoh-bridge-ros2dds`` routes a ROS 2 topic to: the name without its leading slash."""
    key = str(topic).strip("/")
    if not key or "//" in key:
        raise ContractError(f"ROS 2 topic {topic!r} is not a valid topic name")
    return key


def key_to_topic(key: str) -> str:
    """The ROS 2 topic behind a bridge key (inverse of :func:`topic_to_key`)."""
    return "/" + str(key).strip("/")


def ros2_key(vehicle: str, name: str) -> str:
    """The Zenoh key of a vehicle's ROS 2 topic (``asv0/camera/image_raw``)."""
    return topic_to_key(ros2_topic(vehicle, name))


def ros2_wildcard(name: str) -> str:
    """Every vehicle's key of one topic (``*/camera/image_raw``); never matches a ``sgnav/...`` key."""
    return f"*/{_topic_name(name)}"


def vehicle_from_ros2_key(key: str, name: str) -> str:
    """The vehicle (namespace) in ``{v}/{name}``."""
    key = str(key).strip("/")
    suffix = "/" + _topic_name(name)
    if not key.endswith(suffix) or "/" in key[: -len(suffix)]:
        raise ContractError(f"key {key!r} is not an SGNav ROS 2 key '<vehicle>{suffix}'")
    return _vehicle(key[: -len(suffix)])


def msgtype(name: str) -> str:
    """The ROS 2 message type of a topic name."""
    return TOPICS[_topic_name(name)]


# --------------------------------------------------------------------------- message definitions
#: Message definitions not in rosbags' ROS 2 typestore (ROS 2 .msg text, comments left out).
EXTRA_MSG_DEFINITIONS: dict[str, str] = {
    # vision_msgs 4.x (ROS 2 Humble and later)
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
    # foxglove_msgs (image annotations drawn by Foxglove's Image panel)
    "foxglove_msgs/msg/Point2": "float64 x\nfloat64 y\n",
    "foxglove_msgs/msg/Color": "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
    "foxglove_msgs/msg/CircleAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nfloat64 diameter\n"
        "float64 thickness\nfoxglove_msgs/Color fill_color\nfoxglove_msgs/Color outline_color\n"
    ),
    "foxglove_msgs/msg/PointsAnnotation": (
        "uint8 UNKNOWN=0\nuint8 POINTS=1\nuint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\nuint8 LINE_LIST=4\n"
        "builtin_interfaces/Time timestamp\nuint8 type\nfoxglove_msgs/Point2[] points\n"
        "foxglove_msgs/Color outline_color\nfoxglove_msgs/Color[] outline_colors\n"
        "foxglove_msgs/Color fill_color\nfloat64 thickness\n"
    ),
    "foxglove_msgs/msg/TextAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nstring text\nfloat64 font_size\n"
        "foxglove_msgs/Color text_color\nfoxglove_msgs/Color background_color\n"
    ),
    "foxglove_msgs/msg/ImageAnnotations": (
        "foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\n"
        "foxglove_msgs/TextAnnotation[] texts\n"
    ),
}

_STORE_LOCK = threading.Lock()


@functools.cache
def typestore() -> Any:
    """rosbags' ROS 2 Humble typestore with the extra definitions registered (built once)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    with _STORE_LOCK:
        store = get_typestore(Stores.ROS2_HUMBLE)
        types: dict = {}
        for name, text in EXTRA_MSG_DEFINITIONS.items():
            types.update(get_types_from_msg(text, name))
        store.register(types)
        return store


def message_class(typename: str) -> Any:
    """The rosbags dataclass of a ROS 2 message type (``sensor_msgs/msg/Image``)."""
    try:
        return typestore().types[typename]
    except KeyError:
        raise ContractError(f"ROS 2 message type {typename!r} is not known to the SGNav typestore") from None


@functools.cache
def message_definition(typename: str) -> str:
    """The ``ros2msg`` text of a type with its dependencies (``MSG:`` sections), as rosbag2 puts in MCAP."""
    message_class(typename)
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return text


def serialize(message: Any, typename: str | None = None) -> bytes:
    """CDR bytes (little-endian, with the encapsulation header) of a rosbags message object."""
    typename = typename or message.__msgtype__
    return bytes(typestore().serialize_cdr(message, typename))


def deserialize(payload: bytes | bytearray | memoryview, typename: str) -> Any:
    """The rosbags message object of CDR bytes; ``ContractError`` if they are not a ``typename``."""
    message_class(typename)
    try:
        return typestore().deserialize_cdr(bytes(payload), typename)
    except Exception as error:  # rosbags raises struct, index and its own errors on bad bytes
        raise ContractError(f"payload is not a CDR {typename}: {type(error).__name__}: {error}") from None


# --------------------------------------------------------------------------- common pieces
def to_time(stamp_s: float) -> Any:
    """``builtin_interfaces/Time`` of a time in seconds."""
    if not math.isfinite(stamp_s):
        raise ContractError(f"stamp {stamp_s!r} is not finite")
    sec = math.floor(stamp_s)
    nanosec = int(round((stamp_s - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return message_class("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=nanosec)


def from_time(stamp: Any) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def header(stamp_s: float, frame_id: str) -> Any:
    return message_class("std_msgs/msg/Header")(stamp=to_time(stamp_s), frame_id=frame_id)


def _point(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return message_class("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=float(z))


def _vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return message_class("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def yaw_quaternion(yaw_rad: float) -> Any:
    """The ``geometry_msgs/Quaternion`` of a rotation by ``yaw_rad`` about z."""
    return message_class("geometry_msgs/msg/Quaternion")(
        x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0)
    )


def quaternion_yaw(q: Any) -> float:
    """Yaw (about z, counter-clockwise) of a quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose(x: float, y: float, yaw_rad: float = 0.0, z: float = 0.0) -> Any:
    return message_class("geometry_msgs/msg/Pose")(
        position=_point(x, y, z), orientation=yaw_quaternion(yaw_rad)
    )


def base_link_frame(vehicle: str) -> str:
    """The hull's frame id of a vehicle (``asv0/base_link``)."""
    return f"{_vehicle(vehicle)}/base_link"


def _check_rgb(image: np.ndarray, width: int, height: int) -> np.ndarray:
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ContractError(f"frame must be HxWx3 uint8 RGB, got {image.dtype} {image.shape}")
    if (image.shape[1], image.shape[0]) != (width, height):
        raise ContractError(f"frame is {image.shape[1]}x{image.shape[0]} but header says {width}x{height}")
    return image


# --------------------------------------------------------------------------- camera
def image_message(header_: FrameHeader, image: np.ndarray) -> Any:
    """``sensor_msgs/msg/Image`` (rgb8) of a frame."""
    image = _check_rgb(image, header_.width, header_.height)
    return message_class("sensor_msgs/msg/Image")(
        header=header(header_.stamp_s, header_.frame_id),
        height=header_.height,
        width=header_.width,
        encoding="rgb8",
        is_bigendian=0,
        step=header_.width * 3,
        data=image.reshape(-1),
    )


def encode_image(header_: FrameHeader, image: np.ndarray) -> bytes:
    """CDR ``sensor_msgs/msg/Image`` (rgb8) of an HxWx3 uint8 RGB frame."""
    return serialize(image_message(header_, image), "sensor_msgs/msg/Image")


_IMAGE_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


def decode_image(
    payload: bytes | bytearray | memoryview, vehicle: str, seq: int = 0
) -> tuple[FrameHeader, np.ndarray]:
    """A CDR ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8 or mono8) as a header and an RGB frame.

    ROS 2 headers carry no sequence number: ``seq`` is the receiver's count of frames.
    """
    message = deserialize(payload, "sensor_msgs/msg/Image")
    channels = _IMAGE_CHANNELS.get(message.encoding)
    if channels is None:
        raise ContractError(
            f"Image encoding {message.encoding!r} is not supported: use one of {sorted(_IMAGE_CHANNELS)}"
        )
    width, height, step = int(message.width), int(message.height), int(message.step)
    if width <= 0 or height <= 0 or step < width * channels:
        raise ContractError(f"Image is {width}x{height} with step {step}: not a {message.encoding} image")
    data = np.asarray(message.data, dtype=np.uint8)
    if data.size < step * height:
        raise ContractError(
            f"Image has {data.size} bytes, {width}x{height} with step {step} needs {step * height}"
        )
    pixels = (
        data[: step * height].reshape(height, step)[:, : width * channels].reshape(height, width, channels)
    )
    if message.encoding == "rgb8":
        rgb = np.ascontiguousarray(pixels)
    else:
        import cv2

        code = {
            "bgr8": cv2.COLOR_BGR2RGB,
            "rgba8": cv2.COLOR_RGBA2RGB,
            "bgra8": cv2.COLOR_BGRA2RGB,
            "mono8": cv2.COLOR_GRAY2RGB,
        }[message.encoding]
        rgb = cv2.cvtColor(np.ascontiguousarray(pixels), code)
    frame_header = FrameHeader(
        vehicle=_vehicle(vehicle),
        seq=seq,
        stamp_s=from_time(message.header.stamp),
        width=width,
        height=height,
        encoding="rgb8",
        frame_id=message.header.frame_id or "camera",
    )
    return frame_header, rgb


def jpeg_bytes(image: np.ndarray, quality: int = 90) -> bytes:
    """A JPEG file of an HxWx3 uint8 RGB image."""
    import cv2

    ok, buffer = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [int(cv2.IMWRITE_JPEG_QUALITY), quality]
    )
    if not ok:
        raise ContractError("JPEG encoding failed")
    return buffer.tobytes()


def compressed_image_message(stamp_s: float, frame_id: str, data: bytes, image_format: str = "jpeg") -> Any:
    """``sensor_msgs/msg/CompressedImage`` of an already compressed image file."""
    return message_class("sensor_msgs/msg/CompressedImage")(
        header=header(stamp_s, frame_id), format=image_format, data=np.frombuffer(data, dtype=np.uint8)
    )


def encode_compressed_image(header_: FrameHeader, image: np.ndarray, quality: int = 90) -> bytes:
    """CDR ``sensor_msgs/msg/CompressedImage`` (format ``jpeg``) of an RGB frame."""
    image = _check_rgb(image, header_.width, header_.height)
    message = compressed_image_message(header_.stamp_s, header_.frame_id, jpeg_bytes(image, quality))
    return serialize(message, "sensor_msgs/msg/CompressedImage")


def decode_compressed_image(
    payload: bytes | bytearray | memoryview, vehicle: str, seq: int = 0
) -> tuple[FrameHeader, np.ndarray]:
    """A CDR ``sensor_msgs/msg/CompressedImage`` (JPEG or PNG) as a header and an RGB frame."""
    import cv2

    message = deserialize(payload, "sensor_msgs/msg/CompressedImage")
    decoded = cv2.imdecode(np.asarray(message.data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if decoded is None:
        raise ContractError(f"CompressedImage (format {message.format!r}) is not a decodable JPEG or PNG")
    frame_header = FrameHeader(
        vehicle=_vehicle(vehicle),
        seq=seq,
        stamp_s=from_time(message.header.stamp),
        width=decoded.shape[1],
        height=decoded.shape[0],
        encoding="rgb8",
        frame_id=message.header.frame_id or "camera",
    )
    return frame_header, cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------- state and command
def odometry_message(state: VehicleState) -> Any:
    """``nav_msgs/msg/Odometry`` of a vehicle state: pose in ``map``, twist in ``{v}/base_link``."""
    covariance = np.zeros(36, dtype=np.float64)
    return message_class("nav_msgs/msg/Odometry")(
        header=header(state.stamp_s, MAP_FRAME),
        child_frame_id=base_link_frame(state.vehicle),
        pose=message_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=pose(state.east_m, state.north_m, state.heading_rad), covariance=covariance
        ),
        twist=message_class("geometry_msgs/msg/TwistWithCovariance")(
            twist=message_class("geometry_msgs/msg/Twist")(
                linear=_vector3(state.surge_mps, state.sway_mps),
                angular=_vector3(0.0, 0.0, state.yaw_rate_rps),
            ),
            covariance=covariance.copy(),
        ),
    )


def encode_odometry(state: VehicleState) -> bytes:
    """CDR ``nav_msgs/msg/Odometry`` of a ``VehicleState``."""
    return serialize(odometry_message(state), "nav_msgs/msg/Odometry")


def decode_odometry(
    payload: bytes | bytearray | memoryview,
    vehicle: str,
    seq: int = 0,
    o_env: list[float] | None = None,
    episode_step: int = 0,
) -> VehicleState:
    """A ``VehicleState`` of a CDR ``nav_msgs/msg/Odometry`` (position and yaw in ``map``, body twist).

    Odometry carries no sequence, policy observation or episode step: the receiver supplies them
    (``o_env`` defaults to empty).
    """
    message = deserialize(payload, "nav_msgs/msg/Odometry")
    p, twist = message.pose.pose, message.twist.twist
    values = (p.position.x, p.position.y, twist.linear.x, twist.linear.y, twist.angular.z)
    if not all(math.isfinite(v) for v in values):
        raise ContractError(f"Odometry has non-finite values {values}")
    return VehicleState(
        vehicle=_vehicle(vehicle),
        seq=seq,
        stamp_s=from_time(message.header.stamp),
        east_m=float(p.position.x),
        north_m=float(p.position.y),
        heading_rad=quaternion_yaw(p.orientation),
        surge_mps=float(twist.linear.x),
        sway_mps=float(twist.linear.y),
        yaw_rate_rps=float(twist.angular.z),
        o_env=list(o_env or []),
        episode_step=episode_step,
    )


@dataclass(frozen=True)
class TwistScale:
    """Physical range of the normalised ``u_t = [delta, v_cmd]`` (defaults: the simulator's VesselParams)."""

    max_speed_mps: float = 2.5
    max_reverse_speed_mps: float = 0.5
    max_yaw_rate_rps: float = math.radians(20.0)


#: The simulator's command range.
DEFAULT_TWIST_SCALE = TwistScale()


def twist_message(command: Command, scale: TwistScale = DEFAULT_TWIST_SCALE) -> Any:
    """``geometry_msgs/msg/Twist`` of a command: ``linear.x`` m/s, ``angular.z`` rad/s."""
    speed = command.v_cmd * (scale.max_speed_mps if command.v_cmd >= 0.0 else scale.max_reverse_speed_mps)
    return message_class("geometry_msgs/msg/Twist")(
        linear=_vector3(speed), angular=_vector3(0.0, 0.0, command.delta * scale.max_yaw_rate_rps)
    )


def encode_twist(command: Command, scale: TwistScale = DEFAULT_TWIST_SCALE) -> bytes:
    """CDR ``geometry_msgs/msg/Twist`` of a ``Command``."""
    return serialize(twist_message(command, scale), "geometry_msgs/msg/Twist")


def decode_twist(
    payload: bytes | bytearray | memoryview,
    vehicle: str,
    seq: int = 0,
    scale: TwistScale = DEFAULT_TWIST_SCALE,
    source: str = "ros2",
) -> Command:
    """A ``Command`` of a CDR ``geometry_msgs/msg/Twist`` (scaled back to [-1, 1] and clipped)."""
    message = deserialize(payload, "geometry_msgs/msg/Twist")
    speed, yaw_rate = float(message.linear.x), float(message.angular.z)
    if not (math.isfinite(speed) and math.isfinite(yaw_rate)):
        raise ContractError(f"Twist has non-finite values linear.x={speed}, angular.z={yaw_rate}")
    if speed >= 0.0:
        v_cmd = speed / scale.max_speed_mps
    else:
        v_cmd = speed / scale.max_reverse_speed_mps if scale.max_reverse_speed_mps > 0 else 0.0
    delta = yaw_rate / scale.max_yaw_rate_rps
    return Command(
        vehicle=_vehicle(vehicle),
        seq=seq,
        delta=max(-1.0, min(1.0, delta)),
        v_cmd=max(-1.0, min(1.0, v_cmd)),
        source=source,
    )


# --------------------------------------------------------------------------- strings
def encode_string(text: str) -> bytes:
    """CDR ``std_msgs/msg/String``."""
    return serialize(message_class("std_msgs/msg/String")(data=str(text)), "std_msgs/msg/String")


def decode_string(payload: bytes | bytearray | memoryview) -> str:
    return str(deserialize(payload, "std_msgs/msg/String").data)


def encode_description(message: DescriptionMessage) -> bytes:
    """CDR ``std_msgs/msg/String`` holding the description text."""
    return encode_string(message.description)


def decode_description(payload: bytes | bytearray | memoryview, vehicle: str) -> DescriptionMessage:
    text = decode_string(payload).strip()
    try:
        return DescriptionMessage(vehicle=_vehicle(vehicle), description=text)
    except ValueError as error:
        raise ContractError(f"description String is invalid: {error}") from None


def encode_episode(event: EpisodeEvent) -> bytes:
    """CDR ``std_msgs/msg/String`` holding the ``EpisodeEvent`` JSON."""
    return encode_string(encode_message(event).decode("utf-8"))


def decode_episode(payload: bytes | bytearray | memoryview) -> EpisodeEvent:
    return decode_message(EpisodeEvent, decode_string(payload))


# --------------------------------------------------------------------------- grounding
def _detection(stamp: Any, frame_id: str, box: list[float], class_id: str, score: float, ident: str) -> Any:
    x1, y1, x2, y2 = (float(v) for v in box)
    hypothesis = message_class("vision_msgs/msg/ObjectHypothesisWithPose")(
        hypothesis=message_class("vision_msgs/msg/ObjectHypothesis")(class_id=class_id, score=float(score)),
        pose=message_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=pose(0.0, 0.0), covariance=np.zeros(36, dtype=np.float64)
        ),
    )
    bbox = message_class("vision_msgs/msg/BoundingBox2D")(
        center=message_class("vision_msgs/msg/Pose2D")(
            position=message_class("vision_msgs/msg/Point2D")(x=(x1 + x2) / 2.0, y=(y1 + y2) / 2.0), theta=0.0
        ),
        size_x=x2 - x1,
        size_y=y2 - y1,
    )
    return message_class("vision_msgs/msg/Detection2D")(
        header=message_class("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id),
        results=[hypothesis],
        bbox=bbox,
        id=ident,
    )


def detections_message(message: GroundingMessage, frame_id: str = "camera") -> Any:
    """``vision_msgs/msg/Detection2DArray`` of a grounding result (layout in the module docstring)."""
    stamp = to_time(message.frame_stamp_s)
    result = message.result
    detections = []
    if result.target is not None:
        detections.append(
            _detection(
                stamp,
                frame_id,
                result.target.box,
                result.target.phrase,
                result.target.score,
                TARGET_DETECTION_ID,
            )
        )
    for index, candidate in enumerate(result.candidates):
        ident = f"candidate:{index}:{candidate.rejected_by or 'kept'}"
        detections.append(
            _detection(stamp, frame_id, candidate.box, candidate.phrase, candidate.det_score, ident)
        )
    return message_class("vision_msgs/msg/Detection2DArray")(
        header=message_class("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id), detections=detections
    )


def encode_detections(message: GroundingMessage, frame_id: str = "camera") -> bytes:
    """CDR ``vision_msgs/msg/Detection2DArray`` of a ``GroundingMessage``."""
    return serialize(detections_message(message, frame_id), "vision_msgs/msg/Detection2DArray")


@dataclass(frozen=True)
class Detections:
    """What a ``Detection2DArray`` of the grounding service says: the frame's stamp, target and candidates."""

    stamp_s: float
    frame_id: str
    target: TargetOut | None
    candidates: list[CandidateOut]


def _box(detection: Any) -> list[float]:
    c, sx, sy = detection.bbox.center.position, float(detection.bbox.size_x), float(detection.bbox.size_y)
    return [float(c.x) - sx / 2.0, float(c.y) - sy / 2.0, float(c.x) + sx / 2.0, float(c.y) + sy / 2.0]


def decode_detections(payload: bytes | bytearray | memoryview) -> Detections:
    """Target and candidates of a CDR ``vision_msgs/msg/Detection2DArray`` (see :func:`encode_detections`)."""
    message = deserialize(payload, "vision_msgs/msg/Detection2DArray")
    target, candidates = None, []
    for detection in message.detections:
        hypothesis = detection.results[0].hypothesis if detection.results else None
        phrase = str(hypothesis.class_id) if hypothesis is not None else ""
        score = float(hypothesis.score) if hypothesis is not None else 0.0
        if detection.id == TARGET_DETECTION_ID and target is None:
            target = TargetOut(box=_box(detection), score=score, phrase=phrase)
            continue
        parts = str(detection.id).split(":")
        rejected = parts[2] if len(parts) == 3 and parts[0] == "candidate" and parts[2] != "kept" else None
        candidates.append(
            CandidateOut(box=_box(detection), phrase=phrase, det_score=score, rejected_by=rejected)
        )
    return Detections(
        stamp_s=from_time(message.header.stamp),
        frame_id=str(message.header.frame_id),
        target=target,
        candidates=candidates,
    )


def z_t_message(z_t: list[float] | np.ndarray) -> Any:
    """``std_msgs/msg/Float32MultiArray`` of z_t with a layout naming its fields."""
    values = np.asarray(z_t, dtype=np.float32).reshape(-1)
    if values.size != len(Z_FIELDS):
        raise ContractError(f"z_t has {values.size} values, expected {len(Z_FIELDS)} ({Z_T_LABEL})")
    dimension = message_class("std_msgs/msg/MultiArrayDimension")(
        label=Z_T_LABEL, size=len(Z_FIELDS), stride=len(Z_FIELDS)
    )
    layout = message_class("std_msgs/msg/MultiArrayLayout")(dim=[dimension], data_offset=0)
    return message_class("std_msgs/msg/Float32MultiArray")(layout=layout, data=values)


def encode_z_t(z_t: list[float] | np.ndarray) -> bytes:
    """CDR ``std_msgs/msg/Float32MultiArray`` of z_t."""
    return serialize(z_t_message(z_t), "std_msgs/msg/Float32MultiArray")


def decode_z_t(payload: bytes | bytearray | memoryview) -> list[float]:
    """z_t of a CDR ``std_msgs/msg/Float32MultiArray`` whose layout names the target-state fields."""
    message = deserialize(payload, "std_msgs/msg/Float32MultiArray")
    dims = message.layout.dim
    if len(dims) != 1 or dims[0].label != Z_T_LABEL or int(dims[0].size) != len(Z_FIELDS):
        labels = [(d.label, int(d.size)) for d in dims]
        raise ContractError(
            f"Float32MultiArray layout {labels} is not z_t ([{Z_T_LABEL!r}, {len(Z_FIELDS)}])"
        )
    data = np.asarray(message.data, dtype=np.float32)[int(message.layout.data_offset) :]
    if data.size != len(Z_FIELDS) or not np.all(np.isfinite(data)):
        raise ContractError(f"z_t data {data.tolist()} is not {len(Z_FIELDS)} finite values")
    return [float(v) for v in data]


def z_t_fields(z_t: list[float]) -> dict[str, float]:
    """z_t by field name."""
    return dict(zip(Z_FIELDS, (float(v) for v in z_t), strict=True))
