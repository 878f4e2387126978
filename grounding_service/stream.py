"""The Zenoh grounding stream: camera frames of every vehicle on the bus in, grounding results out.

For each vehicle ``v`` it subscribes to ``sgnav/v/camera/image_raw`` and ``sgnav/v/grounding/description``
(through the contract's wildcards), grounds the newest frame against v's current description with
session ``v`` (so z_t's cache age carries across frames), and publishes a ``GroundingMessage`` with the
frame's seq and stamp on ``sgnav/v/grounding/target``. A liveliness token
``sgnav/alive/grounding/{instance}`` tells vehicles that grounding is up.

Only the newest frame of each vehicle is kept: subscriber callbacks just store the payload bytes in a
one-slot-per-vehicle table (overwriting an unprocessed older frame); worker threads do all decoding and
grounding, one frame per vehicle at a time. A slow backend therefore drops frames, never builds a backlog.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

from grounding_service.pipeline import Grounder
from grounding_service.server.sessions import GroundingSessions
from grounding_service.server.settings import MAX_SESSIONS, StreamConfig
from services.contract import (
    CAMERA_WILDCARD,
    DESCRIPTION_WILDCARD,
    DescriptionMessage,
    GroundingMessage,
    decode_frame,
    decode_message,
    encode_message,
    grounding_key,
    grounding_liveliness_key,
    vehicle_from_key,
)
from services.errors import ContractError, ServiceUnavailableError, SGNavError

log = logging.getLogger("sgnav.stream")

#: Description messages waiting to be applied; beyond this the oldest are dropped (a flood, not a stream).
MAX_PENDING_DESCRIPTIONS = 256


@dataclass
class StreamStats:
    """Counters since start (frames are camera frames received on the bus)."""

    frames_received: int = 0
    frames_grounded: int = 0
    frames_superseded: int = 0
    frames_without_description: int = 0
    descriptions: int = 0
    errors: int = 0


class GroundingStream:
    """Grounds vehicles' camera frames from the bus and publishes their target states.

    Use as a context manager, or call :meth:`start` and :meth:`stop` (always: an open Zenoh session
    with callback subscribers keeps the process alive).

    Args:
        config: bus endpoints, liveliness instance name and worker threads.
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
        if sessions is None:
            sessions = GroundingSessions(grounder, grounder.config.session_ttl_s, MAX_SESSIONS)
        self.sessions = sessions
        self.metrics = metrics
        self.stats = StreamStats()
        self._condition = threading.Condition()
        self._frames: dict[
            str, bytes
        ] = {}  # newest unprocessed frame per camera key (insertion = arrival order)
        # Descriptions are rare and each one matters (the newest may be invalid): kept in order, bounded.
        self._descriptions: deque[tuple[str, bytes]] = deque(maxlen=MAX_PENDING_DESCRIPTIONS)
        self._busy: set[str] = set()
        self._last_description: dict[str, str] = {}  # what each vehicle was last grounded against
        self._warned: set[str] = set()
        self._stopping = False
        self._workers: list[threading.Thread] = []
        self._publishers: dict[str, Any] = {}
        self._publishers_lock = threading.Lock()
        self._session: Any = None
        self._subscribers: list[Any] = []  # held: the subscribers live as long as the stream
        self._token: Any = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> GroundingStream:
        """Open the Zenoh session, declare the liveliness token and subscribers, start the workers."""
        import zenoh

        if self._session is not None:
            return self
        self._stopping = False
        session = zenoh.open(self.config.bus.to_zenoh())
        self._session = session
        try:
            self._subscribers = [
                session.declare_subscriber(DESCRIPTION_WILDCARD, self._on_description),
                session.declare_subscriber(CAMERA_WILDCARD, self._on_frame),
            ]
            for index in range(self.config.workers):
                worker = threading.Thread(target=self._work, name=f"sgnav-stream-{index}", daemon=True)
                worker.start()
                self._workers.append(worker)
            # Announced last: a vehicle that sees the token can rely on the subscribers being there.
            self._token = session.liveliness().declare_token(grounding_liveliness_key(self.config.instance))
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
        """Stop the workers and close the Zenoh session (undeclaring everything); idempotent."""
        with self._condition:
            self._stopping = True
            self._condition.notify_all()
        session, self._session = self._session, None
        try:
            if session is not None:
                session.close()  # undeclares the token (DELETE to vehicles), subscribers and publishers
        finally:
            for worker in self._workers:
                worker.join()
            self._workers.clear()
            with self._publishers_lock:
                self._publishers.clear()
            self._subscribers.clear()
            self._token = None

    def __enter__(self) -> GroundingStream:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ callbacks: hand over only
    def _on_frame(self, sample: Any) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        with self._condition:
            self.stats.frames_received += 1
            if key in self._frames:
                self.stats.frames_superseded += 1
            self._frames[key] = payload
            self._condition.notify()

    def _on_description(self, sample: Any) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        with self._condition:
            self._descriptions.append((key, payload))
            self._condition.notify()

    # ------------------------------------------------------------------ workers
    def _next_frame(self) -> tuple[str, bytes] | None:
        for key in self._frames:
            if key not in self._busy:
                self._busy.add(key)
                return key, self._frames.pop(key)
        return None

    def _work(self) -> None:
        while True:
            with self._condition:
                frame = None
                while not self._stopping:
                    descriptions = list(self._descriptions)
                    self._descriptions.clear()
                    frame = None if descriptions else self._next_frame()
                    if descriptions or frame:
                        break
                    self._condition.wait()
                if self._stopping:
                    return
            for key, payload in descriptions:
                self._apply_description(key, payload)
            if frame is not None:
                try:
                    self._ground(*frame)
                finally:
                    with self._condition:
                        self._busy.discard(frame[0])
                        self._condition.notify_all()

    def _apply_description(self, key: str, payload: bytes) -> None:
        try:
            vehicle = vehicle_from_key(key)
            message = decode_message(DescriptionMessage, payload)
            if message.vehicle != vehicle:
                raise ContractError(f"description on {key!r} names vehicle {message.vehicle!r}")
            self.sessions.set_description(vehicle, message.description)
            self._last_description[vehicle] = message.description
            self.stats.descriptions += 1
            self._warned.discard(vehicle)
            log.info("vehicle %s: description %r", vehicle, message.description)
        except SGNavError as error:
            self.stats.errors += 1
            log.warning("description on %s refused: %s", key, error)

    def _ground(self, key: str, payload: bytes) -> None:
        try:
            vehicle = vehicle_from_key(key)
            header, image = decode_frame(payload)
            if header.vehicle != vehicle:
                raise ContractError(f"frame on {key!r} names vehicle {header.vehicle!r}")
            # The session's description (bus or HTTP, newest wins); once the session expired, the last used.
            description = self.sessions.current_description(vehicle) or self._last_description.get(vehicle)
            if description is None:
                self.stats.frames_without_description += 1
                if vehicle not in self._warned:
                    self._warned.add(vehicle)
                    log.warning(
                        "vehicle %s sends frames but has no description: publish a DescriptionMessage "
                        "on sgnav/%s/grounding/description",
                        vehicle,
                        vehicle,
                    )
                return
            result = self.sessions.ground(image, description, vehicle)
            self._last_description[vehicle] = description
            message = GroundingMessage(
                vehicle=vehicle, frame_seq=header.seq, frame_stamp_s=header.stamp_s, result=result
            )
            # Count before publishing: whoever receives the result then also sees it in the stats.
            self.stats.frames_grounded += 1
            if self.metrics is not None:
                self.metrics.observe_stages(result.timings_ms, "zenoh")
            self._publish(vehicle, encode_message(message))
        except SGNavError as error:
            self.stats.errors += 1
            log.warning("frame on %s not grounded: %s", key, error)

    def _publish(self, vehicle: str, payload: bytes) -> None:
        try:
            self._publisher(vehicle).put(payload)
        except SGNavError:
            raise
        except Exception as error:  # zenoh raises its own error once the session is closing
            if self._stopping:
                return
            raise ServiceUnavailableError(f"publishing on {grounding_key(vehicle)} failed: {error}") from None

    def _publisher(self, vehicle: str) -> Any:
        import zenoh

        with self._publishers_lock:
            publisher = self._publishers.get(vehicle)
            if publisher is None:
                if self._session is None:
                    raise ServiceUnavailableError("the grounding stream is stopped")
                publisher = self._session.declare_publisher(
                    grounding_key(vehicle),
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    # Results are small, and a dropped one leaves a vehicle waiting: block rather than drop.
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                self._publishers[vehicle] = publisher
            return publisher
