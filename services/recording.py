"""MCAP recordings of an episode, ROS 2 profile: open them in Foxglove, read them with any MCAP reader.

``Recorder(path)`` writes one ``.mcap`` file (profile ``ros2``: schemas are ``ros2msg`` text with their
dependencies embedded, messages are CDR, exactly as rosbag2's MCAP store; CDR from rosbags through
:mod:`services.ros2`, the file through the ``mcap`` library), the simulation time (s) as each
message's log and publish time. Channels for vehicle ``{v}`` (:data:`CHANNELS`)::

    /{v}/camera/image_raw/compressed   sensor_msgs/msg/CompressedImage      the onboard camera (JPEG)
    /{v}/camera/annotations            foxglove_msgs/msg/ImageAnnotations   grounded box, candidates, z_t
    /{v}/odom                          nav_msgs/msg/Odometry                pose in map, body twist
    /{v}/cmd_vel                       geometry_msgs/msg/Twist              the command (physical units)
    /{v}/grounding/detections          vision_msgs/msg/Detection2DArray     target + candidates
    /{v}/grounding/z_t                 std_msgs/msg/Float32MultiArray       z_t, layout labelled
    /{v}/episode                       std_msgs/msg/String                  episode events (JSON)
    /{v}/scene                         visualization_msgs/msg/MarkerArray   top-down harbour, in map
    /{v}/trajectory                    visualization_msgs/msg/MarkerArray   the path so far, in map

The same channels feed the live view (``sgnav view``, :class:`EpisodeMessages` builds both). The file
is written to a temporary name beside ``path`` and renamed when the recorder closes cleanly, so a
crash never leaves a half file under the recording's name.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from services import ros2
from services.colours import FALLBACK_FILL, STRUCTURE_COLOURS
from services.contract import (
    DEFAULT_VEHICLE,
    Command,
    EpisodeEvent,
    GroundingMessage,
    GroundingResult,
    VehicleState,
    encode_message,
)
from services.files import atomic_path

#: Channel name -> (topic relative to the vehicle's namespace, ROS 2 message type).
CHANNELS: dict[str, tuple[str, str]] = {
    "camera": (ros2.CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage"),
    "annotations": ("camera/annotations", "foxglove_msgs/msg/ImageAnnotations"),
    "odom": (ros2.ODOM, "nav_msgs/msg/Odometry"),
    "cmd_vel": (ros2.CMD_VEL, "geometry_msgs/msg/Twist"),
    "detections": (ros2.DETECTIONS, "vision_msgs/msg/Detection2DArray"),
    "z_t": (ros2.Z_T, "std_msgs/msg/Float32MultiArray"),
    "episode": (ros2.EPISODE, "std_msgs/msg/String"),
    "scene": ("scene", "visualization_msgs/msg/MarkerArray"),
    "trajectory": ("trajectory", "visualization_msgs/msg/MarkerArray"),
}
#: JPEG quality of recorded camera frames.
JPEG_QUALITY = 85
#: The trajectory marker is re-sent every this many states (and when the recording closes).
TRAJECTORY_EVERY = 10

# Colours (r, g, b, a in [0, 1]).
TARGET_COLOUR = (0.16, 1.0, 0.16, 1.0)
KEPT_COLOUR = (1.0, 0.85, 0.1, 1.0)
REJECTED_COLOUR = (1.0, 0.3, 0.3, 0.8)
TEXT_COLOUR = (1.0, 1.0, 1.0, 1.0)
TEXT_BACKGROUND = (0.0, 0.0, 0.0, 0.7)
WATER_COLOUR = (0.86, 0.91, 0.96, 1.0)
WATER_EDGE = (0.12, 0.31, 0.47, 1.0)
STANDOFF_COLOUR = (0.0, 0.62, 0.45, 1.0)
TRAJECTORY_COLOUR = (0.9, 0.4, 0.0, 1.0)


def _version() -> str:
    """The installed sgnav distribution's version (``unknown`` when run from an uninstalled tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sgnav")
    except PackageNotFoundError:
        return "unknown"


def topic(vehicle: str, channel: str) -> str:
    """The recording's topic of a channel (``/asv0/odom``)."""
    relative, _ = CHANNELS[channel]
    return f"/{vehicle}/{relative}"


def sim_time_ns(t: float) -> int:
    """Log time (ns) of a simulation time in seconds (never negative)."""
    if not math.isfinite(t):
        raise ValueError(f"time {t!r} is not finite")
    return max(0, int(round(t * 1e9)))


# --------------------------------------------------------------------------- scene outline
class Outline(BaseModel):
    """One filled polygon of the top-down scene (east-north metres, colour r, g, b in [0, 1])."""

    model_config = ConfigDict(extra="forbid")

    id: str
    kind: str
    polygon: list[tuple[float, float]]
    colour: tuple[float, float, float]


class SceneOutline(BaseModel):
    """What the top-down map shows: water, structures, objects, the target's stand-off, the start."""

    model_config = ConfigDict(extra="forbid")

    water: list[tuple[float, float]]
    structures: list[Outline] = []
    objects: list[Outline] = []
    target_id: str | None = None
    target_label: str | None = None
    target_standoff: list[tuple[float, float]] | None = None
    start_pose: tuple[float, float, float] | None = None


def _hex_rgb(colour: str) -> tuple[float, float, float]:
    colour = colour.lstrip("#")
    return tuple(int(colour[i : i + 2], 16) / 255.0 for i in (0, 2, 4))  # type: ignore[return-value]


def scene_outline(scene: Any, t: float = 0.0) -> SceneOutline:
    """The outline of a ``sim_service.world.Scene`` at time ``t`` (moving traffic where it is then)."""
    structures = [
        Outline(
            id=s.id,
            kind=s.kind,
            polygon=[(float(x), float(y)) for x, y in s.polygon],
            colour=_hex_rgb(STRUCTURE_COLOURS.get(s.kind, FALLBACK_FILL)),
        )
        for s in scene.structures
    ]
    objects = []
    for obj in scene.objects:
        rgb = scene.palette.get(obj.colour)
        colour = tuple(c / 255.0 for c in rgb) if rgb is not None else _hex_rgb(FALLBACK_FILL)
        objects.append(
            Outline(
                id=obj.id,
                kind=obj.category,
                polygon=[(float(x), float(y)) for x, y in np.asarray(obj.outline_world(t))],
                colour=colour,
            )
        )
    target = scene.target()
    standoff = target.standoff_region(t)
    exterior = getattr(standoff, "exterior", None)
    return SceneOutline(
        water=[(float(x), float(y)) for x, y in scene.water_bounds],
        structures=structures,
        objects=objects,
        target_id=target.id,
        target_label=f"target: {target.colour} {target.category.replace('_', ' ')}",
        target_standoff=[(float(x), float(y)) for x, y in exterior.coords] if exterior is not None else None,
        start_pose=tuple(float(v) for v in scene.start_pose),
    )


# --------------------------------------------------------------------------- ROS 2 messages
def _cls(name: str) -> Any:
    return ros2.message_class(name)


def _colour(rgba: Sequence[float], typename: str = "std_msgs/msg/ColorRGBA") -> Any:
    r, g, b, a = (float(v) for v in rgba)
    return _cls(typename)(r=r, g=g, b=b, a=a)


def _fox_colour(rgba: Sequence[float]) -> Any:
    return _colour(rgba, "foxglove_msgs/msg/Color")


def _point2(x: float, y: float) -> Any:
    return _cls("foxglove_msgs/msg/Point2")(x=float(x), y=float(y))


def _box_annotation(stamp: Any, box: Sequence[float], colour: Sequence[float], thickness: float) -> Any:
    x1, y1, x2, y2 = (float(v) for v in box)
    points_cls = _cls("foxglove_msgs/msg/PointsAnnotation")
    return points_cls(
        timestamp=stamp,
        type=points_cls.LINE_LOOP,
        points=[_point2(x1, y1), _point2(x2, y1), _point2(x2, y2), _point2(x1, y2)],
        outline_color=_fox_colour(colour),
        outline_colors=[],
        fill_color=_fox_colour((0.0, 0.0, 0.0, 0.0)),
        thickness=float(thickness),
    )


def _text_annotation(stamp: Any, x: float, y: float, text: str, size: float, colour=TEXT_COLOUR) -> Any:
    return _cls("foxglove_msgs/msg/TextAnnotation")(
        timestamp=stamp,
        position=_point2(x, y),
        text=text,
        font_size=float(size),
        text_color=_fox_colour(colour),
        background_color=_fox_colour(TEXT_BACKGROUND),
    )


def annotations_message(
    result: GroundingResult, stamp_s: float, image_size: tuple[int, int] | None = None
) -> Any:
    """``foxglove_msgs/msg/ImageAnnotations`` of a grounding result, in the pixels of an image of
    ``image_size`` (width, height; default: the grounded frame's own size)."""
    stamp = ros2.to_time(stamp_s)
    width, height = image_size or (result.image.width, result.image.height)
    sx, sy = width / result.image.width, height / result.image.height

    def scaled(box: Sequence[float]) -> list[float]:
        return [box[0] * sx, box[1] * sy, box[2] * sx, box[3] * sy]

    points, texts = [], []
    for candidate in result.candidates:
        box = scaled(candidate.box)
        kept = candidate.rejected_by is None
        points.append(_box_annotation(stamp, box, KEPT_COLOUR if kept else REJECTED_COLOUR, 1.0))
        why = "" if kept else f" ({candidate.rejected_by})"
        texts.append(_text_annotation(stamp, box[0], box[3] + 12.0, f"{candidate.phrase}{why}", 10.0))
    if result.target is not None:
        box = scaled(result.target.box)
        points.append(_box_annotation(stamp, box, TARGET_COLOUR, 3.0))
        label = f"{result.target.phrase} {result.target.score:.2f}"
        texts.append(_text_annotation(stamp, box[0], max(14.0, box[1] - 4.0), label, 14.0, TARGET_COLOUR))
    z_text = "z_t " + " ".join(f"{k}={v:.2f}" for k, v in ros2.z_t_fields(result.z_t).items())
    texts.append(_text_annotation(stamp, 6.0, height - 6.0, z_text, 12.0))
    return _cls("foxglove_msgs/msg/ImageAnnotations")(circles=[], points=points, texts=texts)


def _marker(
    stamp: Any,
    ns: str,
    ident: int,
    kind: int,
    colour: Sequence[float],
    points: Iterable[tuple[float, float, float]] = (),
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    pose: Any = None,
    text: str = "",
    action: int = 0,
) -> Any:
    cls = _cls("visualization_msgs/msg/Marker")
    point = _cls("geometry_msgs/msg/Point")
    return cls(
        header=_cls("std_msgs/msg/Header")(stamp=stamp, frame_id=ros2.MAP_FRAME),
        ns=ns,
        id=ident,
        type=kind,
        action=action,
        pose=pose if pose is not None else ros2.pose(0.0, 0.0),
        scale=_cls("geometry_msgs/msg/Vector3")(x=scale[0], y=scale[1], z=scale[2]),
        color=_colour(colour),
        lifetime=_cls("builtin_interfaces/msg/Duration")(sec=0, nanosec=0),
        frame_locked=False,
        points=[point(x=float(x), y=float(y), z=float(z)) for x, y, z in points],
        colors=[],
        texture_resource="",
        texture=_cls("sensor_msgs/msg/CompressedImage")(
            header=_cls("std_msgs/msg/Header")(stamp=stamp, frame_id=""),
            format="",
            data=np.zeros(0, np.uint8),
        ),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=_cls("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )


def _triangles(polygon: Sequence[tuple[float, float]], z: float) -> list[tuple[float, float, float]]:
    """Triangle-list vertices filling a simple polygon (constrained Delaunay, concave shapes included)."""
    import shapely
    from shapely.geometry import Polygon

    shape = Polygon(polygon)
    if not shape.is_valid:
        shape = shape.buffer(0)
    if shape.is_empty:
        return []
    vertices: list[tuple[float, float, float]] = []
    for triangle in shapely.constrained_delaunay_triangles(shape).geoms:
        coords = list(triangle.exterior.coords)[:3]
        vertices.extend((float(x), float(y), z) for x, y in coords)
    return vertices


def _loop(polygon: Sequence[tuple[float, float]], z: float) -> list[tuple[float, float, float]]:
    points = [(float(x), float(y), z) for x, y in polygon]
    if points and points[0] != points[-1]:
        points.append(points[0])
    return points


def scene_markers(outline: SceneOutline, stamp_s: float) -> Any:
    """``visualization_msgs/msg/MarkerArray`` of the top-down scene in ``map`` (a DELETEALL first)."""
    cls = _cls("visualization_msgs/msg/Marker")
    stamp = ros2.to_time(stamp_s)
    markers = [_marker(stamp, "", 0, cls.CUBE, (0, 0, 0, 0), action=cls.DELETEALL)]
    markers.append(
        _marker(stamp, "water", 0, cls.TRIANGLE_LIST, WATER_COLOUR, _triangles(outline.water, -0.05))
    )
    markers.append(
        _marker(stamp, "water_edge", 0, cls.LINE_STRIP, WATER_EDGE, _loop(outline.water, 0.0), (0.4, 0, 0))
    )
    for index, structure in enumerate(outline.structures):
        markers.append(
            _marker(
                stamp,
                "structures",
                index,
                cls.TRIANGLE_LIST,
                (*structure.colour, 1.0),
                _triangles(structure.polygon, 0.0),
            )
        )
    for index, obj in enumerate(outline.objects):
        markers.append(
            _marker(
                stamp, "objects", index, cls.TRIANGLE_LIST, (*obj.colour, 1.0), _triangles(obj.polygon, 0.05)
            )
        )
        edge = STANDOFF_COLOUR if obj.id == outline.target_id else (0.0, 0.0, 0.0, 1.0)
        markers.append(
            _marker(stamp, "object_edges", index, cls.LINE_STRIP, edge, _loop(obj.polygon, 0.06), (0.1, 0, 0))
        )
    if outline.target_standoff:
        markers.append(
            _marker(
                stamp,
                "standoff",
                0,
                cls.LINE_STRIP,
                STANDOFF_COLOUR,
                _loop(outline.target_standoff, 0.07),
                (0.3, 0, 0),
            )
        )
        if outline.target_label:
            xs, ys = zip(*outline.target_standoff, strict=True)
            position = ros2.pose(float(np.mean(xs)), float(max(ys)) + 3.0, 0.0, 1.0)
            markers.append(
                _marker(
                    stamp,
                    "labels",
                    0,
                    cls.TEXT_VIEW_FACING,
                    (0, 0, 0, 1),
                    scale=(0, 0, 3.0),
                    pose=position,
                    text=outline.target_label,
                )
            )
    if outline.start_pose is not None:
        east, north, heading = outline.start_pose
        markers.append(
            _marker(
                stamp,
                "start",
                0,
                cls.ARROW,
                (0.0, 0.0, 0.0, 1.0),
                scale=(4.0, 0.8, 0.8),
                pose=ros2.pose(east, north, heading),
            )
        )
    return _cls("visualization_msgs/msg/MarkerArray")(markers=markers)


def trajectory_markers(points: Sequence[tuple[float, float]], stamp_s: float) -> Any:
    """``visualization_msgs/msg/MarkerArray`` with the path so far as one line strip in ``map``."""
    cls = _cls("visualization_msgs/msg/Marker")
    stamp = ros2.to_time(stamp_s)
    line = [(x, y, 0.1) for x, y in points]
    return _cls("visualization_msgs/msg/MarkerArray")(
        markers=[_marker(stamp, "trajectory", 0, cls.LINE_STRIP, TRAJECTORY_COLOUR, line, (0.4, 0.0, 0.0))]
    )


@dataclass(frozen=True)
class Out:
    """One ROS 2 message ready to write: channel name, time (ns), CDR bytes."""

    channel: str
    time_ns: int
    payload: bytes


class EpisodeMessages:
    """Turns one vehicle's SGNav messages into the recording's ROS 2 messages (:data:`CHANNELS`).

    Remembers what later messages need: the last frame's size (annotations are drawn in its pixels)
    and the trajectory so far.
    """

    def __init__(self, vehicle: str = DEFAULT_VEHICLE, jpeg_quality: int = JPEG_QUALITY) -> None:
        self.vehicle = vehicle
        self.jpeg_quality = jpeg_quality
        self.frame_size: tuple[int, int] | None = None
        self.trajectory: list[tuple[float, float]] = []
        self._states_since_trajectory = 0
        self.last_time = 0.0

    def _out(self, channel: str, t: float, message: Any) -> Out:
        self.last_time = max(self.last_time, t)
        return Out(channel, sim_time_ns(t), ros2.serialize(message, CHANNELS[channel][1]))

    def frame(self, t: float, rgb: np.ndarray, frame_id: str = "camera") -> list[Out]:
        rgb = np.ascontiguousarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"frame must be HxWx3 uint8 RGB, got {rgb.dtype} {rgb.shape}")
        self.frame_size = (rgb.shape[1], rgb.shape[0])
        jpeg = ros2.jpeg_bytes(rgb, self.jpeg_quality)
        return self.compressed_frame(t, jpeg, frame_id, size=self.frame_size)

    def compressed_frame(
        self, t: float, jpeg: bytes, frame_id: str = "camera", size: tuple[int, int] | None = None
    ) -> list[Out]:
        """An already JPEG-encoded frame (``size`` = its width and height, for the annotations)."""
        if size is not None:
            self.frame_size = size
        return [self._out("camera", t, ros2.compressed_image_message(t, frame_id, jpeg))]

    def state(self, t: float, state: VehicleState) -> list[Out]:
        out = [self._out("odom", t, ros2.odometry_message(state))]
        self.trajectory.append((float(state.east_m), float(state.north_m)))
        self._states_since_trajectory += 1
        if self._states_since_trajectory >= TRAJECTORY_EVERY or len(self.trajectory) == 1:
            out.extend(self.trajectory_now(t))
        return out

    def trajectory_now(self, t: float | None = None) -> list[Out]:
        """The trajectory marker as it stands (nothing before the first state)."""
        if not self.trajectory:
            return []
        self._states_since_trajectory = 0
        t = self.last_time if t is None else t
        return [self._out("trajectory", t, trajectory_markers(self.trajectory, t))]

    def command(
        self, t: float, command: Command, scale: ros2.TwistScale = ros2.DEFAULT_TWIST_SCALE
    ) -> list[Out]:
        return [self._out("cmd_vel", t, ros2.twist_message(command, scale))]

    def grounding(
        self, t: float, result: GroundingResult | GroundingMessage, frame_stamp_s: float | None = None
    ) -> list[Out]:
        """Detections, z_t and image annotations of one grounding result (stamped with its frame's time)."""
        if isinstance(result, GroundingMessage):
            message = result
            frame_stamp_s = message.frame_stamp_s if frame_stamp_s is None else frame_stamp_s
        else:
            stamp = t if frame_stamp_s is None else frame_stamp_s
            message = GroundingMessage(vehicle=self.vehicle, frame_seq=0, frame_stamp_s=stamp, result=result)
        stamp_s = message.frame_stamp_s
        return [
            self._out("detections", t, ros2.detections_message(message)),
            self._out("z_t", t, ros2.z_t_message(message.result.z_t)),
            self._out("annotations", t, annotations_message(message.result, stamp_s, self.frame_size)),
        ]

    def z_t(self, t: float, z_t: Sequence[float]) -> list[Out]:
        """z_t alone (between grounding results it ages: its ``eta`` grows)."""
        return [self._out("z_t", t, ros2.z_t_message(list(z_t)))]

    def event(self, t: float, event: EpisodeEvent | dict | str) -> list[Out]:
        """An episode event as a JSON ``std_msgs/String`` (an ``EpisodeEvent``, a dict or JSON text)."""
        if isinstance(event, EpisodeEvent):
            text = encode_message(event).decode("utf-8")
        elif isinstance(event, dict):
            text = json.dumps(event, separators=(",", ":"), default=str)
        else:
            text = str(event)
        return [self._out("episode", t, _cls("std_msgs/msg/String")(data=text))]

    def scene(self, t: float, outline: SceneOutline | Any) -> list[Out]:
        """The top-down scene: a ``SceneOutline`` or a ``sim_service.world.Scene`` (outlined at ``t``)."""
        if not isinstance(outline, SceneOutline):
            outline = scene_outline(outline, t)
        return [self._out("scene", t, scene_markers(outline, t))]


# --------------------------------------------------------------------------- the recorder
class Recorder:
    """Writes an episode to one MCAP file (ROS 2 profile); a context manager.

    ``with Recorder("run.mcap") as rec: rec.write_frame(t, rgb); rec.write_state(t, state); ...``;
    every ``write_*`` takes the simulation time ``t`` in seconds. The file appears under its name
    only when the recorder closes without an error.
    """

    def __init__(
        self, path: str | Path, vehicle: str = DEFAULT_VEHICLE, jpeg_quality: int = JPEG_QUALITY
    ) -> None:
        self.path = Path(path)
        self.messages = EpisodeMessages(vehicle, jpeg_quality)
        self.counts: dict[str, int] = {}
        self._stack: contextlib.ExitStack | None = None
        self._writer: Any = None
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}

    @property
    def vehicle(self) -> str:
        return self.messages.vehicle

    # lifecycle
    def open(self) -> Recorder:
        from mcap.writer import CompressionType, Writer

        if self._stack is not None:
            raise RuntimeError(f"recorder for {self.path} is already open")
        stack = contextlib.ExitStack()
        try:
            tmp = stack.enter_context(atomic_path(self.path))
            handle: IO[bytes] = stack.enter_context(open(tmp, "wb"))
            writer = Writer(handle, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library=f"sgnav {_version()}")
        except BaseException:
            stack.close()
            raise
        self._stack, self._writer = stack, writer
        return self

    def close(self) -> Path:
        """Finish the file and move it into place."""
        if self._stack is None:
            return self.path
        try:
            self._write(self.messages.trajectory_now())
            self._writer.finish()
        except BaseException as error:
            self._abort(error)
            raise
        stack, self._stack, self._writer = self._stack, None, None
        stack.close()
        return self.path

    def abort(self) -> None:
        """Drop the recording: the temporary file is removed, nothing appears under ``path``."""
        self._abort(RuntimeError("recording aborted"))

    def _abort(self, error: BaseException) -> None:
        stack, self._stack, self._writer = self._stack, None, None
        if stack is not None:
            with contextlib.suppress(BaseException):
                stack.__exit__(type(error), error, error.__traceback__)

    def __enter__(self) -> Recorder:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is None:
            self.close()
        else:
            self._abort(exc)

    # writing
    def _channel(self, channel: str) -> int:
        if channel not in self._channel_ids:
            _, typename = CHANNELS[channel]
            if typename not in self._schema_ids:
                self._schema_ids[typename] = self._writer.register_schema(
                    name=typename, encoding="ros2msg", data=ros2.message_definition(typename).encode("utf-8")
                )
            self._channel_ids[channel] = self._writer.register_channel(
                topic=topic(self.vehicle, channel),
                message_encoding="cdr",
                schema_id=self._schema_ids[typename],
                metadata={"offered_qos_profiles": ""},
            )
        return self._channel_ids[channel]

    def _write(self, messages: Iterable[Out]) -> None:
        if self._writer is None:
            raise RuntimeError(f"recorder for {self.path} is not open (use it as a context manager)")
        for message in messages:
            channel_id = self._channel(message.channel)
            sequence = self.counts.get(message.channel, 0)
            self._writer.add_message(
                channel_id=channel_id,
                log_time=message.time_ns,
                data=message.payload,
                publish_time=message.time_ns,
                sequence=sequence,
            )
            self.counts[message.channel] = sequence + 1

    def write(self, messages: Iterable[Out]) -> None:
        """Messages built by :class:`EpisodeMessages` (or another builder of the same channels)."""
        self._write(messages)

    def write_frame(self, t: float, rgb: np.ndarray, frame_id: str = "camera") -> None:
        self._write(self.messages.frame(t, rgb, frame_id))

    def write_state(self, t: float, state: VehicleState) -> None:
        self._write(self.messages.state(t, state))

    def write_command(
        self, t: float, command: Command, scale: ros2.TwistScale = ros2.DEFAULT_TWIST_SCALE
    ) -> None:
        self._write(self.messages.command(t, command, scale))

    def write_grounding(
        self, t: float, result: GroundingResult | GroundingMessage, frame_stamp_s: float | None = None
    ) -> None:
        self._write(self.messages.grounding(t, result, frame_stamp_s))

    def write_z_t(self, t: float, z_t: Sequence[float]) -> None:
        self._write(self.messages.z_t(t, z_t))

    def write_event(self, t: float, event: EpisodeEvent | dict | str) -> None:
        self._write(self.messages.event(t, event))

    def write_scene(self, t: float, scene: SceneOutline | Any) -> None:
        self._write(self.messages.scene(t, scene))


# --------------------------------------------------------------------------- an env episode
#: Moving traffic: the scene markers are re-sent every this many steps.
SCENE_EVERY = 10


class EnvRecorder:
    """Records a ``HarbourEnv`` episode driven by ``sim_service.rollout`` (the demo's ``--record``).

    Hooks: ``reset(obs, info)`` as ``on_reset``, ``step(step, frame, result)`` after every step with the
    step's camera frame and the grounding source's latest result, ``done(summary)`` at the end. The
    command of a step is logged at the time it was given (the previous step's time).
    """

    def __init__(self, path: str | Path, env: Any, vehicle: str = DEFAULT_VEHICLE) -> None:
        self.recorder = Recorder(path, vehicle=vehicle)
        self.env = env
        self.vehicle = vehicle
        self._t = 0.0
        self._moving = False
        self._description: str | None = None

    def __enter__(self) -> EnvRecorder:
        self.recorder.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.recorder.__exit__(exc_type, exc, tb)

    def _state(self, index: int) -> VehicleState:
        return VehicleState.of_env(self.env.unwrapped, self.vehicle, seq=index, episode_step=index)

    def reset(self, obs: Any, info: dict) -> None:
        scene = self.env.unwrapped.scene
        self._t = float(info.get("sim_time_s", 0.0))
        self._moving = any(getattr(obj, "moving", False) for obj in scene.objects)
        self._description = getattr(self.env.unwrapped, "description", None)
        self.recorder.write_scene(self._t, scene)
        event = EpisodeEvent(
            vehicle=self.vehicle,
            event="reset",
            task=scene.task,
            layout=scene.layout,
            seed=scene.seed,
            description=self._description,
            info={"target_id": scene.target_id, "distractors": scene.distractors},
        )
        self.recorder.write_event(self._t, event)
        self.recorder.write_state(self._t, self._state(0))

    def step(self, step: Any, frame: np.ndarray, result: GroundingResult | None) -> None:
        info = step.info
        t = float(info["sim_time_s"])
        delta, v_cmd = (
            max(-1.0, min(1.0, float(v))) for v in np.asarray(step.action, dtype=float).ravel()[:2]
        )
        command = Command(vehicle=self.vehicle, seq=step.index - 1, delta=delta, v_cmd=v_cmd)
        self.recorder.write_command(self._t, command)
        self.recorder.write_frame(t, frame)
        self.recorder.write_state(t, self._state(step.index))
        if info.get("refreshed") and result is not None:
            self.recorder.write_grounding(t, result)
        else:
            self.recorder.write_z_t(t, info["z_t"])
        if self._moving and step.index % SCENE_EVERY == 0:
            self.recorder.write_scene(t, self.env.unwrapped.scene)
        self._t = t

    def done(self, summary: Any) -> None:
        scene = self.env.unwrapped.scene
        event = EpisodeEvent(
            vehicle=self.vehicle,
            event="done",
            task=scene.task,
            layout=scene.layout,
            seed=scene.seed,
            description=self._description,
            step=summary.steps,
            outcome=summary.outcome,
            info={
                "path_length_m": summary.path_length_m,
                "shortest_path_m": summary.shortest_path_m,
                "path_efficiency": summary.path_efficiency,
                "wrong_target_id": summary.wrong_target_id,
                "collision_id": summary.collision_id,
            },
        )
        self.recorder.write_event(self._t, event)
