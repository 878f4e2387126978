"""The simulator as a service on the Zenoh bus (``sgnav sim run``).

Per step it publishes the camera frame (``services.contract.encode_frame``, congestion control
BLOCK so no frame is dropped) and then the ``VehicleState`` (whose ``o_env`` is exactly the
environment's observation minus z_t), and ``EpisodeEvent`` messages at episode reset and end.
It takes ``Command`` messages on ``cmd_vel``, answers ``ResetRequest`` queries on the reset key and
holds a liveliness token while up. Keys and schemas: :mod:`services.contract`.

Modes:
    * ``lockstep``: one step per command, and only for a command whose ``seq`` equals the last
      published state's ``seq`` (a deterministic run: same seed and commands, same episode).
    * ``realtime``: steps at ``rate_hz`` of wall clock with the latest valid command; a command older
      than ``stale_command_s`` is replaced by zero (``v_cmd = 0`` stops the vehicle).

Invalid commands (undecodable, NaN, out of range, wrong vehicle) are logged, counted in
:class:`ServiceStats` and ignored. Zenoh callbacks only enqueue; all work happens in ``run()``'s
thread. The session is closed on every exit path; SIGINT/SIGTERM stop the loop when ``run()`` is
called from the main thread.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from services.bus import DEFAULT_ENDPOINT, BusConfig, open_session
from services.contract import (
    DEFAULT_VEHICLE,
    Command,
    EpisodeEvent,
    FrameHeader,
    ResetRequest,
    VehicleId,
    VehicleState,
    camera_key,
    command_key,
    decode_message,
    encode_frame,
    encode_message,
    episode_key,
    reset_key,
    sim_liveliness_key,
    state_key,
)
from services.errors import ContractError, SGNavError
from services.signals import stop_on_signals
from sim_service.env import EnvConfig, HarbourEnv
from sim_service.world import build_scene

log = logging.getLogger("sgnav.sim")

#: How long ``run()`` waits for an event before re-checking the stop flag (s).
POLL_S = 0.2
#: Commands and reset queries waiting to be handled; beyond this new ones are dropped (a flood, not a
#: controller: one command per step is expected).
MAX_PENDING_EVENTS = 1024
#: Largest command payload read (a real Command is about 100 bytes of JSON).
MAX_COMMAND_BYTES = 64 * 1024
#: Episode-end info fields copied into the ``done`` EpisodeEvent.
END_INFO_FIELDS: tuple[str, ...] = (
    "target_id",
    "wrong_target_id",
    "collision_id",
    "path_length_m",
    "shortest_path_m",
    "completion_time_s",
    "steps",
    "protocol",
    "start_pose",
    "placements",
    "current_mps",
    "wind_drift_mps",
)


class SimServiceConfig(BaseModel):
    """Configuration of one simulated vehicle on the bus."""

    model_config = ConfigDict(extra="forbid")

    vehicle: VehicleId = DEFAULT_VEHICLE
    task: int = Field(1, ge=1, le=3)
    layout: str = "A"
    distractors: Literal["none", "colour", "shape", "semantic", "all"] = "none"
    protocol: Literal["paper", "randomised"] = "paper"  # scene protocol (sim_service.world)
    seed: int = Field(0, ge=0, description="Seed of the first episode; episode k uses seed + k")
    mode: Literal["realtime", "lockstep"] = "realtime"
    rate_hz: float = Field(10.0, gt=0, le=100, description="Realtime step rate (Hz)")
    camera_width: int = Field(640, ge=16, le=4096)
    camera_height: int = Field(480, ge=16, le=4096)
    encoding: Literal["rgb8", "jpeg"] = "rgb8"
    jpeg_quality: int = Field(90, ge=10, le=100)
    episodes: int | None = Field(None, ge=1, description="Stop after this many episodes; None: run on")
    stale_command_s: float = Field(0.5, gt=0, description="Realtime: older commands count as zero (s)")
    linger_s: float = Field(0.3, ge=0, le=10, description="Pause before closing, so last messages flush (s)")
    bus: BusConfig = Field(default_factory=lambda: BusConfig(listen=[DEFAULT_ENDPOINT]))
    env: EnvConfig = Field(default_factory=lambda: EnvConfig(compute_shortest_path=True))


@dataclass
class ServiceStats:
    """Counters of one ``run()``."""

    steps: int = 0
    episodes: int = 0
    commands: int = 0
    invalid_commands: int = 0
    out_of_sequence_commands: int = 0
    frames: int = 0
    resets: int = 0
    dropped_events: int = 0


class SimService:
    """One simulated vehicle on the bus; ``SimService(config).run()`` blocks until stopped.

    Args:
        config: The service configuration.
    """

    def __init__(self, config: SimServiceConfig) -> None:
        self.config = config
        self.stats = ServiceStats()
        #: Set once every publisher, subscriber, queryable and token is declared.
        self.ready = threading.Event()
        self._events: queue.Queue[tuple[str, Any]] = queue.Queue(MAX_PENDING_EVENTS)
        self._stop = threading.Event()
        self._seq = 0
        self._episode_index = 0
        self._episode_return = 0.0
        self._done = False
        env_config = config.env.model_copy(
            update={
                "tasks": (config.task,),
                "layout": config.layout,
                "distractors": config.distractors,
                "protocol": config.protocol,
            }
        )
        self.env = HarbourEnv(env_config)
        # Fail on an unknown layout or a broken scene file before joining the bus.
        build_scene(
            config.task, config.layout, config.distractors, config.seed, env_config.world_dir, config.protocol
        )
        self._reset_args: dict[str, Any] = {
            "task": config.task,
            "layout": config.layout,
            "distractors": config.distractors,
        }

    # ----------------------------------------------------------------- control
    def stop(self) -> None:
        """Ask ``run()`` to return (thread-safe, also from a signal handler)."""
        self._stop.set()
        with contextlib.suppress(queue.Full):  # the loops also see the flag within POLL_S
            self._events.put_nowait(("stop", None))

    def _enqueue(self, kind: str, item: Any) -> None:
        """Hand a command or reset query to the service thread; drop it if a flood filled the queue."""
        try:
            self._events.put_nowait((kind, item))
        except queue.Full:
            self.stats.dropped_events += 1
            if kind == "reset":
                with contextlib.suppress(Exception):
                    item.reply_err(b"simulator busy: too many pending requests")
                    item.drop()

    def run(self) -> ServiceStats:
        """Serve until stopped, or until ``episodes`` episodes have ended. Returns the counters."""
        import zenoh

        with stop_on_signals(self._stop), open_session(self.config.bus) as session:
            self._serve(session, zenoh)
        return self.stats

    def _serve(self, session: Any, zenoh: Any) -> None:
        v = self.config.vehicle
        block = zenoh.CongestionControl.BLOCK
        self._pub_frame = session.declare_publisher(
            camera_key(v), encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM, congestion_control=block
        )
        self._pub_state = session.declare_publisher(
            state_key(v), encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=block
        )
        self._pub_episode = session.declare_publisher(
            episode_key(v), encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=block
        )
        # Callbacks only hand data over; decoding and stepping happen in this thread.
        subscriber = session.declare_subscriber(
            command_key(v), lambda sample: self._enqueue("command", sample.payload.to_bytes())
        )
        queryable = session.declare_queryable(reset_key(v), lambda query: self._enqueue("reset", query))
        token = session.liveliness().declare_token(sim_liveliness_key(v))
        try:
            self._start_episode(seed=self.config.seed)
            self.ready.set()
            if self.config.mode == "lockstep":
                self._lockstep()
            else:
                self._realtime()
            if self.config.linger_s:
                time.sleep(self.config.linger_s)
        finally:
            for entity in (token, queryable, subscriber):
                entity.undeclare()
            self.ready.clear()

    # ----------------------------------------------------------------- loops
    def _lockstep(self) -> None:
        while not self._stop.is_set():
            try:
                kind, payload = self._events.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if kind == "command":
                command = self._parse_command(payload)
                if command is None:
                    continue
                if command.seq != self._seq:
                    self.stats.out_of_sequence_commands += 1
                    log.warning("ignored command seq %d: waiting for seq %d", command.seq, self._seq)
                    continue
                self._advance((command.delta, command.v_cmd))
            elif kind == "reset":
                self._answer_reset(payload)

    def _realtime(self) -> None:
        period = 1.0 / self.config.rate_hz
        latest: tuple[float, float] | None = None
        received_at = -math.inf
        next_tick = time.monotonic() + period
        while not self._stop.is_set():
            timeout = next_tick - time.monotonic()
            if timeout > 0:
                try:
                    kind, payload = self._events.get(timeout=min(timeout, POLL_S))
                except queue.Empty:
                    continue
                if kind == "command":
                    command = self._parse_command(payload)
                    if command is not None:
                        latest, received_at = (command.delta, command.v_cmd), time.monotonic()
                elif kind == "reset":
                    self._answer_reset(payload)
                    latest, next_tick = None, time.monotonic() + period
                continue
            now = time.monotonic()
            fresh = latest is not None and now - received_at <= self.config.stale_command_s
            self._advance(latest if fresh and latest is not None else (0.0, 0.0))
            # Keep the cadence, but never burst to catch up after a stall.
            next_tick = max(next_tick + period, now)

    # ----------------------------------------------------------------- episode
    def _parse_command(self, payload: bytes) -> Command | None:
        self.stats.commands += 1
        try:
            if len(payload) > MAX_COMMAND_BYTES:
                raise ContractError(f"command of {len(payload)} bytes; the limit is {MAX_COMMAND_BYTES}")
            command = decode_message(Command, payload)
            if command.vehicle != self.config.vehicle:
                raise ContractError(
                    f"command for vehicle {command.vehicle!r}, this is {self.config.vehicle!r}"
                )
        except ContractError as error:
            self.stats.invalid_commands += 1
            log.warning("ignored invalid command: %s", error)
            return None
        return command

    def _start_episode(self, seed: int, request: ResetRequest | None = None) -> EpisodeEvent:
        options = dict(self._reset_args)
        if request is not None:
            options.update(
                {
                    k: v
                    for k, v in request.model_dump().items()
                    if v is not None and k in ("task", "layout", "distractors", "description")
                }
            )
            if request.seed is not None:
                seed = request.seed
        self.env.reset(seed=seed, options=options)
        self._episode_seed = seed
        self._episode_return = 0.0
        self._done = False
        scene = self.env.scene
        assert scene is not None
        event = EpisodeEvent(
            vehicle=self.config.vehicle,
            event="reset",
            task=scene.task,
            layout=scene.layout,
            seed=seed,
            description=self.env.description,
            step=0,
            info={
                "target_id": scene.target_id,
                "distractors": scene.distractors,
                "protocol": scene.protocol,
                "state_seq": self._seq,
            },
        )
        self._pub_episode.put(encode_message(event))
        self._publish(done=False)
        return event

    def _answer_reset(self, query: Any) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = decode_message(ResetRequest, payload or b"{}")
            self._seq += 1
            # Without a seed the current episode restarts (same seed: same episode).
            event = self._start_episode(self._episode_seed, request)
            self.stats.resets += 1
            query.reply(reset_key(self.config.vehicle), encode_message(event))
        except Exception as error:  # noqa: BLE001 - one request must never end the simulator's loop
            message = (
                str(error)
                if isinstance(error, SGNavError)
                else f"internal error {type(error).__name__}: {error}"
            )
            log.warning("reset refused: %s", message)
            with contextlib.suppress(Exception):
                query.reply_err(message.encode("utf-8", "replace"))
        finally:
            query.drop()

    def _advance(self, action: tuple[float, float]) -> None:
        if self._done:
            return
        _, reward, terminated, truncated, info = self.env.step(action)
        self._seq += 1
        self.stats.steps += 1
        self._episode_return += reward
        self._done = terminated or truncated
        self._publish(done=self._done)
        if not self._done:
            return
        self.stats.episodes += 1
        self._episode_index += 1
        end = {k: info.get(k) for k in END_INFO_FIELDS}
        end["return"] = self._episode_return
        end = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in end.items()}
        event = EpisodeEvent(
            vehicle=self.config.vehicle,
            event="done",
            task=info["task"],
            layout=self.env.scene.layout,
            seed=self._episode_seed,
            description=info["description"],
            step=info["steps"],
            outcome=info["outcome"],
            info=end,
        )
        self._pub_episode.put(encode_message(event))
        log.info("episode %d ended: %s after %d steps", self._episode_index, info["outcome"], info["steps"])
        if self.config.episodes is not None and self._episode_index >= self.config.episodes:
            self._stop.set()
            return
        self._seq += 1
        self._start_episode(self.config.seed + self._episode_index)

    def _publish(self, done: bool) -> None:
        """The frame, then the state, of the current step (frame first: grounding can start)."""
        env, cfg = self.env, self.config
        s = env.dynamics.state
        frame, _ = env.render_camera(cfg.camera_width, cfg.camera_height)
        header = FrameHeader(
            vehicle=cfg.vehicle,
            seq=self._seq,
            stamp_s=s.time_s,
            width=cfg.camera_width,
            height=cfg.camera_height,
            encoding=cfg.encoding,
        )
        self._pub_frame.put(encode_frame(header, frame, jpeg_quality=cfg.jpeg_quality))
        self.stats.frames += 1
        state = VehicleState.of_env(
            env, cfg.vehicle, seq=self._seq, episode_step=env.elapsed_steps, done=done
        )
        self._pub_state.put(encode_message(state))


def run(config: SimServiceConfig) -> ServiceStats:
    """Run the simulator service (what ``sgnav sim run`` calls)."""
    return SimService(config).run()
