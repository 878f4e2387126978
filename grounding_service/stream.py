"""The Zenoh grounding stream: camera frames of every vehicle on the bus in, grounding results out.

For each vehicle ``v`` it subscribes to ``sgnav/v/camera/image_raw`` and ``sgnav/v/grounding/description``
(through the contract's wildcards), grounds the newest frame against v's current description with
session ``v`` (so z_t's cache age carries across frames), and publishes a ``GroundingMessage`` with the
frame's seq and stamp on ``sgnav/v/grounding/target``. A liveliness token
``sgnav/alive/grounding/{instance}`` tells vehicles that grounding is up.

Only the newest frame of each vehicle is kept: subscriber callbacks just hand the payload to a bounded
:class:`FrameScheduler` (one slot per vehicle, overwriting an unprocessed older frame, vehicles served round
robin, at most ``max_pending_vehicles`` waiting); worker threads do all decoding and grounding, one frame per
vehicle at a time. A slow backend therefore drops frames, never builds a backlog, and a flood of vehicle ids
waits behind, never ahead of, vehicles that were grounded before.

No frame can stop the stream: every size is checked from the headers before decoding
(``services.contract.decode_frame``), and whatever one frame or description raises is counted and logged
as one (rate-limited) warning. Beneath that, a supervisor thread watches a heartbeat of every worker: a
worker that died, or that has been on one frame for ``stuck_after_s``, is replaced, and until it is the
liveliness token is withdrawn and :meth:`GroundingStream.health_problem` (``/readyz`` with ``--zenoh``) says
why. What the stream remembers per vehicle lives as long as the vehicle's session (same cap, same TTL): a
forgotten vehicle is forgotten entirely, its description included.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, Literal

from grounding_service.pipeline import Grounder
from grounding_service.server.sessions import GroundingSessions
from grounding_service.server.settings import MAX_SESSIONS, SESSION_SWEEP_S, StreamConfig
from services.bus import open_session
from services.contract import (
    CAMERA_WILDCARD,
    DESCRIPTION_WILDCARD,
    MAX_FRAME_BYTES,
    DescriptionMessage,
    GroundingMessage,
    decode_frame,
    decode_frame_header,
    decode_message,
    encode_message,
    grounding_key,
    grounding_liveliness_key,
    vehicle_from_key,
)
from services.errors import ContractError, SGNavError
from services.images import large_image_turn

log = logging.getLogger("sgnav.stream")

#: Description messages waiting to be applied; beyond this the oldest are dropped (a flood, not a stream).
MAX_PENDING_DESCRIPTIONS = 256
#: One warning per vehicle and kind of problem per this many seconds; the rest are counted.
WARN_PERIOD_S = 60.0
#: Warnings logged at most per ``WARN_PERIOD_S`` over all vehicles (a flood of vehicle ids is one line).
MAX_WARNINGS_PER_PERIOD = 20


@dataclass
class StreamStats:
    """Counters since start (frames are camera frames received on the bus)."""

    frames_received: int = 0
    frames_grounded: int = 0
    frames_superseded: int = 0
    frames_without_description: int = 0
    frames_dropped: int = 0  # the scheduler was full, or the payload over the frame limit
    descriptions: int = 0
    descriptions_dropped: int = 0
    errors: int = 0
    worker_restarts: int = 0


Offer = Literal["queued", "superseded", "displaced", "dropped"]


class FrameScheduler:
    """The newest frame of each vehicle, served round robin, at most ``capacity`` vehicles waiting.

    A newer frame of a waiting vehicle replaces the older one in place (it keeps its turn). A vehicle that is
    served leaves the queue; its next frame joins at the back, behind every vehicle already waiting. When
    ``capacity`` vehicles wait, a frame of a vehicle that was grounded before (``established``) displaces the
    longest-waiting frame of one that never was; any other new frame is dropped. Not thread-safe: the stream
    calls it under its own lock.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._pending: OrderedDict[str, tuple[str, bytes, bool]] = OrderedDict()
        self._busy: set[str] = set()

    def __len__(self) -> int:
        return len(self._pending)

    def offer(self, vehicle: str, key: str, payload: bytes, established: bool) -> Offer:
        if vehicle in self._pending:
            self._pending[vehicle] = (key, payload, established)
            return "superseded"
        outcome: Offer = "queued"
        if len(self._pending) >= self.capacity:
            victim = None
            if established:
                victim = next((name for name, item in self._pending.items() if not item[2]), None)
            if victim is None:
                return "dropped"
            del self._pending[victim]
            outcome = "displaced"
        self._pending[vehicle] = (key, payload, established)
        return outcome

    def take(self) -> tuple[str, str, bytes] | None:
        """The longest-waiting frame of a vehicle no worker is grounding now, marked busy; or None."""
        for vehicle in self._pending:
            if vehicle not in self._busy:
                key, payload, _ = self._pending.pop(vehicle)
                self._busy.add(vehicle)
                return vehicle, key, payload
        return None

    def done(self, vehicle: str) -> None:
        self._busy.discard(vehicle)


class _Warnings:
    """Rate-limited warnings: one per (vehicle, kind) per period, at most a few per period in all."""

    def __init__(self, capacity: int, clock: Any = time.monotonic) -> None:
        self.capacity = capacity
        self._clock = clock
        self._last: OrderedDict[tuple[str, str], float] = OrderedDict()
        self._window_start = -float("inf")
        self._in_window = 0
        self._suppressed = 0
        self._lock = threading.Lock()

    def warn(self, vehicle: str, kind: str, message: str, *args: object) -> None:
        now = self._clock()
        with self._lock:
            last = self._last.get((vehicle, kind))
            if last is not None and now - last < WARN_PERIOD_S:
                self._suppressed += 1
                return
            if now - self._window_start >= WARN_PERIOD_S:
                if self._suppressed:
                    log.warning(
                        "%d more warnings like those above in the last %.0f s",
                        self._suppressed,
                        WARN_PERIOD_S,
                    )
                self._window_start, self._in_window, self._suppressed = now, 0, 0
            if self._in_window >= MAX_WARNINGS_PER_PERIOD:
                self._suppressed += 1
                return
            self._in_window += 1
            self._last[(vehicle, kind)] = now
            self._last.move_to_end((vehicle, kind))
            while len(self._last) > self.capacity:
                self._last.popitem(last=False)
        log.warning(message, *args)

    def forget(self, vehicle: str, kinds: tuple[str, ...] = ()) -> None:
        """Warn about ``vehicle`` again at once (for ``kinds``, or every kind)."""
        with self._lock:
            for kind in kinds or _WARNING_KINDS:
                self._last.pop((vehicle, kind), None)


#: The kinds of problem warned about per vehicle.
_WARNING_KINDS = ("size", "full", "description", "no-description", "frame")


@dataclass
class _Worker:
    """One worker thread and its heartbeat."""

    slot: int
    thread: threading.Thread | None = None
    beat: float = field(default_factory=time.monotonic)
    busy_since: float | None = None
    retired: bool = False  # replaced while stuck: it exits once its frame returns


class GroundingStream:
    """Grounds vehicles' camera frames from the bus and publishes their target states.

    Use as a context manager, or call :meth:`start` and :meth:`stop` (always: an open Zenoh session
    with callback subscribers keeps the process alive).

    Args:
        config: bus endpoints, liveliness instance name, worker threads, heartbeat and limits.
        grounder: the process's one Grounder (already warmed up).
        sessions: the session table shared with the HTTP API (one is made if None), so a description
            set over HTTP applies to the vehicle's frames on the bus and vice versa.
        metrics: optional server metrics to record stage timings in.
    """

    def __init__(
        self,
        config: StreamConfig,
        grounder: Grounder,
        sessions: GroundingSessions | None = None,
        metrics: Any | None = None,
    ) -> None:
        self.config = config
        self.grounder = grounder
        self._owns_sessions = sessions is None
        if sessions is None:
            sessions = GroundingSessions(grounder, grounder.config.session_ttl_s, MAX_SESSIONS)
        self.sessions = sessions
        self.metrics = metrics
        self.stats = StreamStats()
        self._condition = threading.Condition()
        self._scheduler = FrameScheduler(config.max_pending_vehicles)
        # Descriptions are rare and each one matters (the newest may be invalid): kept in order, bounded.
        self._descriptions: deque[tuple[str, bytes]] = deque(maxlen=MAX_PENDING_DESCRIPTIONS)
        # Vehicles grounded before -> when last (monotonic): the scheduler's "established"; same cap and TTL
        # as the sessions, and pruned with them.
        self._vehicles: OrderedDict[str, float] = OrderedDict()
        self._warnings = _Warnings(sessions.max_sessions)
        self._stopping = False
        self._workers: list[_Worker] = []
        self._abandoned: list[_Worker] = []
        self._supervisor: threading.Thread | None = None
        self._supervisor_stop = threading.Event()
        self._exit = contextlib.ExitStack()
        self._session: Any = None
        self._subscribers: list[Any] = []  # held: the subscribers live as long as the stream
        self._token: Any = None
        self._token_lock = threading.Lock()
        self._next_sweep = 0.0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> GroundingStream:
        """Open the Zenoh session, declare the subscribers, start the workers and the supervisor, then
        declare the liveliness token."""
        if self._session is not None:
            return self
        self._stopping = False
        self._supervisor_stop.clear()
        self._session = self._exit.enter_context(open_session(self.config.bus))
        try:
            self._subscribers = [
                self._session.declare_subscriber(DESCRIPTION_WILDCARD, self._on_description),
                self._session.declare_subscriber(CAMERA_WILDCARD, self._on_frame),
            ]
            with self._condition:
                self._workers = [self._spawn(_Worker(slot)) for slot in range(self.config.workers)]
            self._supervisor = threading.Thread(
                target=self._supervise_forever, name="sgnav-stream-supervisor", daemon=True
            )
            self._supervisor.start()
            # Announced last: a vehicle that sees the token can rely on the subscribers being there.
            self._set_token(True)
        except BaseException:
            self.stop()
            raise
        log.info(
            "grounding stream %r on the bus (listen=%s connect=%s)",
            self.config.instance,
            self.config.bus.listen,
            self.config.bus.connect,
        )
        return self

    def stop(self) -> None:
        """Stop the supervisor and the workers and close the Zenoh session (undeclaring everything);
        idempotent."""
        with self._condition:
            self._stopping = True
            self._condition.notify_all()
        self._supervisor_stop.set()
        supervisor, self._supervisor = self._supervisor, None
        if supervisor is not None:
            supervisor.join()
        session, self._session = self._session, None
        try:
            if session is not None:
                self._exit.close()  # closing the session undeclares the token (DELETE) and subscribers
        finally:
            with self._condition:
                workers = [*self._workers, *self._abandoned]
            for worker in workers:
                # A stuck worker is not waited for forever: its thread is a daemon.
                if worker.thread is not None:
                    worker.thread.join(None if worker.busy_since is None else 1.0)
            with self._condition:
                self._workers.clear()
                self._abandoned.clear()
            self._subscribers.clear()
            with self._token_lock:
                self._token = None

    def __enter__(self) -> GroundingStream:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ health
    def health_problem(self, now: float | None = None) -> str | None:
        """Why the stream cannot ground frames now (a dead, stuck or silent worker), or None."""
        now = time.monotonic() if now is None else now
        if self._session is None:
            return "the stream is stopped"
        with self._condition:
            workers = list(self._workers)
        silent_after = max(5.0 * self.config.heartbeat_s, 2.0)
        for worker in workers:
            if worker.thread is None or not worker.thread.is_alive():
                return f"worker {worker.slot} is dead"
            if worker.busy_since is not None:
                if now - worker.busy_since > self.config.stuck_after_s:
                    return f"worker {worker.slot} has been on one frame for {now - worker.busy_since:.0f} s"
            elif now - worker.beat > silent_after:
                return f"worker {worker.slot} has not beaten for {now - worker.beat:.1f} s"
        return None

    @property
    def healthy(self) -> bool:
        return self.health_problem() is None

    def _supervise_forever(self) -> None:
        while not self._supervisor_stop.wait(self.config.heartbeat_s):
            try:
                self._supervise()
            except Exception:  # noqa: BLE001 - the supervisor itself must outlive any surprise
                log.exception("grounding stream supervisor: unexpected error (it keeps running)")

    def _supervise(self) -> None:
        """Replace dead and stuck workers (withdrawing the token until they beat), sweep the tables."""
        now = time.monotonic()
        problem = self.health_problem(now)
        if problem is not None:
            if self._set_token(False):
                log.error(
                    "grounding stream %r withdrew its liveliness token: %s", self.config.instance, problem
                )
            self._replace_workers(now)
        elif self._set_token(True):
            log.warning(
                "grounding stream %r is grounding again: liveliness token declared", self.config.instance
            )
        if now >= self._next_sweep:
            self._next_sweep = now + SESSION_SWEEP_S
            self.sweep()

    def _replace_workers(self, now: float) -> None:
        with self._condition:
            if self._stopping:
                return
            self._abandoned = [w for w in self._abandoned if w.thread is not None and w.thread.is_alive()]
            for index, worker in enumerate(self._workers):
                dead = worker.thread is None or not worker.thread.is_alive()
                stuck = worker.busy_since is not None and now - worker.busy_since > self.config.stuck_after_s
                if not dead and not stuck:
                    continue
                if stuck:
                    if len(self._abandoned) >= self.config.workers:
                        continue  # as many threads stuck as workers: the backend is stuck; stay unhealthy
                    worker.retired = True
                    self._abandoned.append(worker)
                    log.error("stream worker %d stuck on one frame: replacing it", worker.slot)
                else:
                    log.error("stream worker %d died: restarting it", worker.slot)
                self.stats.worker_restarts += 1
                self._workers[index] = self._spawn(_Worker(worker.slot))

    def _spawn(self, worker: _Worker) -> _Worker:
        worker.thread = threading.Thread(
            target=self._work, args=(worker,), name=f"sgnav-stream-{worker.slot}", daemon=True
        )
        worker.thread.start()
        return worker

    def _set_token(self, declared: bool) -> bool:
        """Declare or withdraw the liveliness token; True if that changed it."""
        with self._token_lock:
            if declared == (self._token is not None) or self._session is None:
                return False
            if declared:
                self._token = self._session.liveliness().declare_token(
                    grounding_liveliness_key(self.config.instance)
                )
            else:
                token, self._token = self._token, None
                with contextlib.suppress(Exception):  # a closing session has undeclared it already
                    token.undeclare()
            return True

    def sweep(self, now: float | None = None) -> None:
        """Forget vehicles whose session is gone or idle past the TTL; expire the sessions it owns."""
        now = time.monotonic() if now is None else now
        if self._owns_sessions:
            self.sessions.expire()
        with self._condition:
            vehicles = list(self._vehicles.items())
        gone = [
            v for v, last in vehicles if now - last > self.sessions.ttl_s or self.sessions.info(v) is None
        ]
        with self._condition:
            for vehicle in gone:
                self._vehicles.pop(vehicle, None)
        for vehicle in gone:
            self._warnings.forget(vehicle)

    # ------------------------------------------------------------------ callbacks: hand over only
    def _on_frame(self, sample: Any) -> None:
        try:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            vehicle = vehicle_from_key(key)
        except Exception as error:  # noqa: BLE001 - a callback must never raise into zenoh
            self.stats.errors += 1
            self._warnings.warn("?", "key", "frame refused before scheduling: %s", error)
            return
        if len(payload) > MAX_FRAME_BYTES:
            self.stats.frames_dropped += 1
            self._warnings.warn(
                vehicle, "size", "frame on %s dropped: %d bytes, limit %d", key, len(payload), MAX_FRAME_BYTES
            )
            return
        with self._condition:
            self.stats.frames_received += 1
            outcome = self._scheduler.offer(vehicle, key, payload, vehicle in self._vehicles)
            if outcome == "superseded":
                self.stats.frames_superseded += 1
            elif outcome in ("dropped", "displaced"):
                self.stats.frames_dropped += 1
            if outcome != "dropped":
                self._condition.notify()
        if outcome == "dropped":
            self._warnings.warn(
                vehicle,
                "full",
                "frame of vehicle %s dropped: %d vehicles already wait to be grounded",
                vehicle,
                self.config.max_pending_vehicles,
            )

    def _on_description(self, sample: Any) -> None:
        try:
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
        except Exception as error:  # noqa: BLE001 - a callback must never raise into zenoh
            self.stats.errors += 1
            self._warnings.warn("?", "description", "description refused: %s", error)
            return
        with self._condition:
            if len(self._descriptions) == self._descriptions.maxlen:
                self.stats.descriptions_dropped += 1
            self._descriptions.append((key, payload))
            self._condition.notify()

    # ------------------------------------------------------------------ workers
    def _work(self, worker: _Worker) -> None:
        while True:
            with self._condition:
                descriptions: list[tuple[str, bytes]] = []
                frame = None
                while not self._stopping and not worker.retired:
                    worker.beat = time.monotonic()
                    descriptions = list(self._descriptions)
                    self._descriptions.clear()
                    frame = None if descriptions else self._scheduler.take()
                    if descriptions or frame:
                        break
                    self._condition.wait(self.config.heartbeat_s)
                if self._stopping or worker.retired:
                    return
                worker.busy_since = time.monotonic()
            try:
                for key, payload in descriptions:
                    self._apply_description(key, payload)
                if frame is not None:
                    self._ground(*frame)
            finally:
                with self._condition:
                    worker.busy_since = None
                    worker.beat = time.monotonic()
                    if frame is not None:
                        self._scheduler.done(frame[0])
                    self._condition.notify_all()

    def _apply_description(self, key: str, payload: bytes) -> None:
        vehicle = "?"
        try:
            vehicle = vehicle_from_key(key)
            message = decode_message(DescriptionMessage, payload)
            if message.vehicle != vehicle:
                raise ContractError(f"description on {key!r} names vehicle {message.vehicle!r}")
            self.sessions.set_description(vehicle, message.description)
            self.stats.descriptions += 1
            self._warnings.forget(vehicle, ("no-description", "description"))
            log.info("vehicle %s: description %r", vehicle, message.description)
        except Exception as error:  # noqa: BLE001 - one message must never end a worker
            self.stats.errors += 1
            self._warnings.warn(
                vehicle, "description", "description on %s refused: %s", key, _describe(error)
            )

    def _ground(self, vehicle: str, key: str, payload: bytes) -> None:
        try:
            # The session's description (bus or HTTP, newest wins); a forgotten session has none.
            description = self.sessions.current_description(vehicle)
            if description is None:
                self.stats.frames_without_description += 1
                self._warnings.warn(
                    vehicle,
                    "no-description",
                    "vehicle %s sends frames but has no description: publish a DescriptionMessage "
                    "on sgnav/%s/grounding/description",
                    vehicle,
                    vehicle,
                )
                return
            header, _ = decode_frame_header(payload)  # every size checked, nothing decoded yet
            if header.vehicle != vehicle:
                raise ContractError(f"frame on {key!r} names vehicle {header.vehicle!r}")
            with large_image_turn(header.width, header.height):  # one large frame per process at a time
                _, image = decode_frame(payload)
                result = self.sessions.ground(image, description, vehicle)
                del image
            message = GroundingMessage(
                vehicle=vehicle, frame_seq=header.seq, frame_stamp_s=header.stamp_s, result=result
            )
            with self._condition:
                self._vehicles[vehicle] = time.monotonic()
                self._vehicles.move_to_end(vehicle)
                while len(self._vehicles) > self.sessions.max_sessions:
                    self._vehicles.popitem(last=False)
            # Count before publishing: whoever receives the result then also sees it in the stats.
            self.stats.frames_grounded += 1
            if self.metrics is not None:
                self.metrics.observe_stages(result.timings_ms, "zenoh")
            self._publish(vehicle, encode_message(message))
        except Exception as error:  # noqa: BLE001 - one frame must never end a worker
            if self._stopping:
                return
            self.stats.errors += 1
            self._warnings.warn(vehicle, "frame", "frame on %s not grounded: %s", key, _describe(error))
            if not isinstance(error, SGNavError):
                log.debug("frame on %s: unexpected %s", key, type(error).__name__, exc_info=error)

    def _publish(self, vehicle: str, payload: bytes) -> None:
        import zenoh

        session = self._session
        if session is None:
            return
        # Results are small, and a dropped one leaves a vehicle waiting: block rather than drop.
        session.put(
            grounding_key(vehicle),
            payload,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )


def _describe(error: Exception) -> str:
    """An error in one line: the project's own message, or the type and message of anything else."""
    if isinstance(error, SGNavError):
        return str(error)
    text = str(error).strip().splitlines()
    return f"internal error {type(error).__name__}: {text[-1][:200] if text else ''}".rstrip(": ")
