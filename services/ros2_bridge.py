"""The ``--ros2`` of the services: ROS 2 messages on the bridge keys beside the project's own keys.

One :class:`Ros2Bridge` per process translates between the project's keys (``sgnav/{v}/...``, JSON and
the SGF1 frame codec, :mod:`services.contract`) and the keys ``zenoh-bridge-ros2dds`` uses for a ROS 2
vehicle's topics (``{v}/...``, CDR, :mod:`services.ros2`). The services themselves keep speaking only
their own keys; which translations a process runs is its role:

``sim_out`` + ``grounding_out`` (the simulator's ``--ros2``, one vehicle)
    its camera -> ``sensor_msgs/Image`` (rgb8 frames) or ``CompressedImage`` (jpeg frames, the file
    passed through), state -> ``nav_msgs/Odometry``, episode events -> ``std_msgs/String``, its
    grounding results -> ``Detection2DArray`` and z_t; a ROS 2 ``geometry_msgs/Twist`` on
    ``{v}/cmd_vel`` -> a ``Command`` answering the latest state.
``grounding_out`` + ``camera_in`` + ``description_in`` (the grounding stream's ``--ros2``, every vehicle)
    the grounding results of vehicles without a simulator -> ``vision_msgs/Detection2DArray`` and z_t;
    a ROS 2 vehicle's camera and ``std_msgs/String`` description -> the project's frames and
    description, so the stream grounds it.
``camera_in`` + ``description_in`` + ``odometry_in`` + ``command_out`` (the control client's ``--ros2``)
    a ROS 2 vehicle's camera, description and odometry in (the policy's ``o_env`` from the odometry,
    through the ``o_env`` hook), the client's commands out as ``Twist``.

No message goes round in a loop: inbound translations (ROS 2 -> project) skip a vehicle whose native
peers are on the bus (``yield_to``: the liveliness tokens of a simulator, ``sgnav/alive/sim/{v}``, and
for the grounding stream also of a control client, which then translates that vehicle's camera
itself), and a process never translates a message back the way it came. Bus callbacks only enqueue
(camera frames: the newest per vehicle); one worker thread decodes and publishes.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections.abc import Callable
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from services import ros2
from services.bus import BusConfig, open_session
from services.contract import (
    ROOT,
    VEHICLE_ID_PATTERN,
    Command,
    DescriptionMessage,
    EpisodeEvent,
    FrameHeader,
    GroundingMessage,
    VehicleState,
    camera_key,
    command_key,
    decode_frame_header,
    decode_message,
    description_key,
    encode_frame,
    encode_message,
    episode_key,
    state_key,
    vehicle_from_key,
)
from services.errors import ConfigError, SGNavError

log = logging.getLogger("sgnav.ros2")

GROUNDING_WILDCARD = f"{ROOT}/*/grounding/target"
LIVELINESS = {"sim": f"{ROOT}/alive/sim/*", "control": f"{ROOT}/alive/control/*"}
#: Messages waiting for the worker (camera frames are held apart, newest per vehicle).
QUEUE_SIZE = 1024
POLL_S = 0.2

#: ``o_env`` hook of ``odometry_in``: (the state read from the odometry, the last command sent) -> o_env.
OEnvHook = Callable[[VehicleState, Command | None], list[float]]


class Ros2BridgeConfig(BaseModel):
    """Which translations a process runs (see the module docstring) and for which vehicle."""

    model_config = ConfigDict(extra="forbid")

    bus: BusConfig = Field(default_factory=BusConfig)
    vehicle: str | None = Field(None, pattern=VEHICLE_ID_PATTERN, description="None: every vehicle")
    sim_out: bool = False
    grounding_out: bool = False
    camera_in: bool = False
    description_in: bool = False
    odometry_in: bool = False
    command_out: bool = False
    yield_to: list[Literal["sim", "control"]] = Field(default_factory=lambda: ["sim"])


class Ros2Bridge:
    """Runs the translations of a :class:`Ros2BridgeConfig`; ``start()``/``stop()`` or a context manager."""

    def __init__(self, config: Ros2BridgeConfig, o_env: OEnvHook | None = None) -> None:
        if (config.sim_out or config.odometry_in or config.command_out) and config.vehicle is None:
            raise ConfigError("ROS 2 bridge: sim_out, odometry_in and command_out need one vehicle id")
        if config.odometry_in and o_env is None:
            raise ConfigError("ROS 2 bridge: odometry_in needs an o_env hook (the policy's observation)")
        self.config = config
        self.o_env = o_env
        self.stats: dict[str, int] = {}
        self._queue: queue.Queue[tuple[str, str, bytes]] = queue.Queue(maxsize=QUEUE_SIZE)
        self._frames: dict[tuple[str, str], bytes] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._alive: set[tuple[str, str]] = set()
        self._seq: dict[str, int] = {}
        self._frame_ids: dict[str, str] = {}
        self._last_state_seq: dict[str, int] = {}
        self._last_command: dict[str, Command] = {}
        self._publishers: dict[str, Any] = {}
        self._session: Any = None
        self._stack: contextlib.ExitStack | None = None
        self._worker: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Ros2Bridge:
        stack = contextlib.ExitStack()
        try:
            session = self._session = stack.enter_context(open_session(self.config.bus))
            for kind in self.config.yield_to:
                stack.enter_context(
                    _undeclaring(
                        session.liveliness().declare_subscriber(
                            LIVELINESS[kind], self._liveliness(kind), history=True
                        )
                    )
                )
            for key, kind in self._subscriptions().items():
                stack.enter_context(_undeclaring(session.declare_subscriber(key, self._enqueuer(kind))))
            self._worker = threading.Thread(target=self._work, name="sgnav-ros2", daemon=True)
            self._worker.start()
            stack.callback(self._join)
        except BaseException:
            stack.close()
            self._session = None
            raise
        self._stack = stack
        log.info("ROS 2 bridge up: %s", ", ".join(k for k, v in self._roles().items() if v) or "nothing")
        return self

    def stop(self) -> None:
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()
        self._session = None
        self._publishers.clear()

    def __enter__(self) -> Ros2Bridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _join(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)

    def _roles(self) -> dict[str, bool]:
        c = self.config
        return {
            "sim_out": c.sim_out,
            "grounding_out": c.grounding_out,
            "camera_in": c.camera_in,
            "description_in": c.description_in,
            "odometry_in": c.odometry_in,
            "command_out": c.command_out,
        }

    def _subscriptions(self) -> dict[str, str]:
        """Key expression -> kind of message it carries."""
        c, v = self.config, self.config.vehicle
        ros_key = (lambda name: ros2.ros2_key(v, name)) if v else ros2.ros2_wildcard
        keys: dict[str, str] = {}
        if c.sim_out:
            keys[camera_key(v)] = "sgnav_camera"
            keys[state_key(v)] = "sgnav_state"
            keys[episode_key(v)] = "sgnav_episode"
            keys[ros2.ros2_key(v, ros2.CMD_VEL)] = "ros_twist"
        if c.grounding_out:
            keys[GROUNDING_WILDCARD if v is None else f"{ROOT}/{v}/grounding/target"] = "sgnav_grounding"
        if c.camera_in:
            keys[ros_key(ros2.CAMERA)] = "ros_image"
            keys[ros_key(ros2.CAMERA_COMPRESSED)] = "ros_compressed"
        if c.description_in:
            keys[ros_key(ros2.DESCRIPTION)] = "ros_description"
        if c.odometry_in:
            keys[ros2.ros2_key(v, ros2.ODOM)] = "ros_odometry"
        if c.command_out:
            keys[command_key(v)] = "sgnav_command"
        return keys

    # ------------------------------------------------------------------ callbacks: enqueue only
    def _liveliness(self, kind: str):
        import zenoh

        def callback(sample: Any) -> None:
            vehicle = str(sample.key_expr).rsplit("/", 1)[-1]
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._alive.add((kind, vehicle))
                else:
                    self._alive.discard((kind, vehicle))

        return callback

    def _enqueuer(self, kind: str):
        frames = kind in ("ros_image", "ros_compressed", "sgnav_camera")

        def callback(sample: Any) -> None:
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
            if frames:
                with self._lock:
                    self._frames[(kind, key)] = payload
            else:
                try:
                    self._queue.put_nowait((kind, key, payload))
                except queue.Full:
                    self._count("dropped")
            self._wake.set()

        return callback

    # ------------------------------------------------------------------ worker
    def _count(self, what: str) -> None:
        self.stats[what] = self.stats.get(what, 0) + 1

    def _work(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(POLL_S)
            self._wake.clear()
            while True:
                try:
                    kind, key, payload = self._queue.get_nowait()
                except queue.Empty:
                    break
                self._handle(kind, key, payload)
            with self._lock:
                frames, self._frames = self._frames, {}
            for (kind, key), payload in frames.items():
                self._handle(kind, key, payload)

    def _yields(self, vehicle: str) -> bool:
        """True when a native peer of ``vehicle`` is on the bus: inbound translations then stay off."""
        with self._lock:
            native = any((kind, vehicle) in self._alive for kind in self.config.yield_to)
        if native:
            self._count("yielded")
        return native

    def _native_sim(self, vehicle: str) -> bool:
        with self._lock:
            return "sim" in self.config.yield_to and ("sim", vehicle) in self._alive

    def _put(self, key: str, payload: bytes) -> None:
        import zenoh

        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        publisher.put(payload)

    def _next_seq(self, vehicle: str, what: str) -> int:
        name = f"{what}/{vehicle}"
        seq = self._seq.get(name, 0)
        self._seq[name] = seq + 1
        return seq

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        try:
            getattr(self, f"_{kind}")(key, payload)
            self._count(kind)
        except SGNavError as error:
            self._count("errors")
            log.warning("ROS 2 bridge: dropped a %s message on %s: %s", kind, key, error)
        except Exception as error:  # zenoh raises its own errors while the session closes
            if not self._stop.is_set():
                self._count("errors")
                log.warning("ROS 2 bridge: %s on %s failed: %s", kind, key, error)

    # project -> ROS 2
    def _sgnav_camera(self, key: str, payload: bytes) -> None:
        header, pixels = decode_frame_header(payload)
        vehicle = vehicle_from_key(key)
        if header.encoding == "jpeg":
            message = ros2.compressed_image_message(header.stamp_s, header.frame_id, pixels)
            self._put(ros2.ros2_key(vehicle, ros2.CAMERA_COMPRESSED), ros2.serialize(message))
        else:
            import numpy as np

            image = np.frombuffer(pixels, np.uint8).reshape(header.height, header.width, 3)
            self._put(ros2.ros2_key(vehicle, ros2.CAMERA), ros2.encode_image(header, image))

    def _sgnav_state(self, key: str, payload: bytes) -> None:
        state = decode_message(VehicleState, payload)
        self._last_state_seq[state.vehicle] = state.seq
        self._put(ros2.ros2_key(state.vehicle, ros2.ODOM), ros2.encode_odometry(state))

    def _sgnav_episode(self, key: str, payload: bytes) -> None:
        event = decode_message(EpisodeEvent, payload)
        self._put(ros2.ros2_key(event.vehicle, ros2.EPISODE), ros2.encode_episode(event))

    def _sgnav_grounding(self, key: str, payload: bytes) -> None:
        message = decode_message(GroundingMessage, payload)
        if self.config.vehicle is None and self._native_sim(message.vehicle):
            return  # a simulated vehicle's results go out through its simulator's bridge
        frame_id = self._frame_ids.get(message.vehicle, "camera")
        self._put(ros2.ros2_key(message.vehicle, ros2.DETECTIONS), ros2.encode_detections(message, frame_id))
        self._put(ros2.ros2_key(message.vehicle, ros2.Z_T), ros2.encode_z_t(message.result.z_t))

    def _sgnav_command(self, key: str, payload: bytes) -> None:
        command = decode_message(Command, payload)
        if self._yields(command.vehicle):
            return
        self._last_command[command.vehicle] = command
        self._put(ros2.ros2_key(command.vehicle, ros2.CMD_VEL), ros2.encode_twist(command))

    # ROS 2 -> project
    def _ros_twist(self, key: str, payload: bytes) -> None:
        vehicle = ros2.vehicle_from_ros2_key(key, ros2.CMD_VEL)
        seq = self._last_state_seq.get(vehicle, 0)
        command = ros2.decode_twist(payload, vehicle, seq=seq, source="ros2")
        self._put(command_key(vehicle), encode_message(command))

    def _ros_frame(self, vehicle: str, header: FrameHeader, image: Any) -> None:
        self._frame_ids[vehicle] = header.frame_id
        header = header.model_copy(update={"seq": self._next_seq(vehicle, "frame")})
        self._put(camera_key(vehicle), encode_frame(header, image))

    def _ros_image(self, key: str, payload: bytes) -> None:
        vehicle = ros2.vehicle_from_ros2_key(key, ros2.CAMERA)
        if not self._yields(vehicle):
            self._ros_frame(vehicle, *ros2.decode_image(payload, vehicle))

    def _ros_compressed(self, key: str, payload: bytes) -> None:
        vehicle = ros2.vehicle_from_ros2_key(key, ros2.CAMERA_COMPRESSED)
        if not self._yields(vehicle):
            self._ros_frame(vehicle, *ros2.decode_compressed_image(payload, vehicle))

    def _ros_description(self, key: str, payload: bytes) -> None:
        vehicle = ros2.vehicle_from_ros2_key(key, ros2.DESCRIPTION)
        if self._yields(vehicle):
            return
        message: DescriptionMessage = ros2.decode_description(payload, vehicle)
        self._put(description_key(vehicle), encode_message(message))

    def _ros_odometry(self, key: str, payload: bytes) -> None:
        vehicle = ros2.vehicle_from_ros2_key(key, ros2.ODOM)
        if self._yields(vehicle):
            return
        seq = self._next_seq(vehicle, "state")
        state = ros2.decode_odometry(payload, vehicle, seq=seq, episode_step=seq)
        assert self.o_env is not None
        state = state.model_copy(update={"o_env": list(self.o_env(state, self._last_command.get(vehicle)))})
        self._put(state_key(vehicle), encode_message(state))


@contextlib.contextmanager
def _undeclaring(entity: Any):
    try:
        yield entity
    finally:
        with contextlib.suppress(Exception):
            entity.undeclare()


# --------------------------------------------------------------------------- the services' --ros2
def companion_bus(bus: BusConfig) -> BusConfig:
    """The bridge's bus beside a service's: connect where the service listens (wildcard addresses as
    loopback) and where it connects; never listen, so the service keeps its ports. Everything else is
    the service's own (TLS, user and password, message size, timeouts): on a locked bus the bridge logs
    in as its service does, and a service in ``client`` mode (a locked bus's) has a ``client`` bridge."""
    endpoints = [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]") for e in bus.listen] + list(
        bus.connect
    )
    mode = "client" if bus.mode == "client" else "peer"
    return bus.model_copy(update={"mode": mode, "listen": [], "connect": endpoints}, deep=True)


def simulator_bridge(bus: BusConfig, vehicle: str) -> Ros2Bridge:
    """The simulator's ``--ros2``: its sensors and its grounding results out as ROS 2 messages, Twist in."""
    config = Ros2BridgeConfig(
        bus=companion_bus(bus), vehicle=vehicle, sim_out=True, grounding_out=True, yield_to=[]
    )
    return Ros2Bridge(config)


def grounding_bridge(bus: BusConfig) -> Ros2Bridge:
    """The grounding stream's ``--ros2``: results out for every vehicle that has no simulator on the bus
    (a simulated one's go out through its simulator's ``--ros2``), ROS 2 vehicles' camera and description
    in (unless the vehicle's simulator or control client is on the bus)."""
    config = Ros2BridgeConfig(
        bus=companion_bus(bus),
        grounding_out=True,
        camera_in=True,
        description_in=True,
        yield_to=["sim", "control"],
    )
    return Ros2Bridge(config)


def control_bridge(bus: BusConfig, vehicle: str, o_env: OEnvHook) -> Ros2Bridge:
    """The control client's ``--ros2``: a ROS 2 vehicle's camera, description and odometry in, Twist out."""
    config = Ros2BridgeConfig(
        bus=companion_bus(bus),
        vehicle=vehicle,
        camera_in=True,
        description_in=True,
        odometry_in=True,
        command_out=True,
        yield_to=["sim"],
    )
    return Ros2Bridge(config, o_env=o_env)


@contextlib.contextmanager
def started_when(bridge: Ros2Bridge | None, ready: threading.Event):
    """Run ``bridge`` from when ``ready`` is set (its service's session is up) to the end of the block,
    retrying every second while the bus cannot be joined."""
    if bridge is None:
        yield None
        return
    done = threading.Event()

    def run() -> None:
        while not ready.wait(POLL_S):
            if done.is_set():
                return
        while not done.is_set():
            try:
                with bridge:
                    done.wait()
                return
            except Exception as error:  # zenoh's own error while the peer is not up yet: try again
                log.warning("ROS 2 bridge: cannot join the bus (%s); retrying", error)
                done.wait(1.0)

    thread = threading.Thread(target=run, name="sgnav-ros2-start", daemon=True)
    thread.start()
    try:
        yield bridge
    finally:
        done.set()
        thread.join(timeout=10.0)
