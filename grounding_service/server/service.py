"""The state one app owns: the Grounder (built once, in the lifespan), sessions, admission, metrics."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import anyio.to_thread

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.admission import Admission
from grounding_service.server.errors import NotReadyError, OverloadedError, RequestInputError
from grounding_service.server.images import check_image, decode_b64, decode_image
from grounding_service.server.metrics import Metrics
from grounding_service.server.parsing import GroundJob
from grounding_service.server.sessions import GroundingSessions
from grounding_service.server.settings import ServerConfig
from services.contract import GroundingResult
from services.errors import InputError, SGNavError
from services.images import large_image_turn

if TYPE_CHECKING:
    from grounding_service.stream import GroundingStream

log = logging.getLogger("sgnav.server")

GrounderFactory = Callable[[GroundingConfig], Grounder]


def default_grounder(config: GroundingConfig) -> Grounder:
    """The Grounder with the backend named in ``config`` (models load here)."""
    return Grounder(config)


class GroundingService:
    """Everything a request handler needs; one per app."""

    def __init__(
        self,
        config: ServerConfig,
        grounder_factory: GrounderFactory = default_grounder,
        on_failure: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.metrics = Metrics()
        self._factory = grounder_factory
        self._on_failure = on_failure
        self.admission: Admission | None = None
        self.grounder: Grounder | None = None
        self.sessions: GroundingSessions | None = None
        self.stream: GroundingStream | None = None
        #: The stream's ROS 2 translator (``stream.ros2``), held open until ``close``.
        self._ros2 = contextlib.ExitStack()
        self.ready = False
        #: Set once the backend is warmed up (or failed): lets callers wait without polling.
        self.settled = threading.Event()
        self.failure: str | None = None
        self._closed = False
        self._lifecycle = threading.Lock()  # orders a late-finishing load against close()

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Build the Grounder and warm it up in a worker thread; the server answers /healthz meanwhile."""
        self.admission = Admission(self.config.concurrency)
        try:
            await anyio.to_thread.run_sync(self._load, abandon_on_cancel=True)
        except asyncio.CancelledError:
            raise
        except Exception as error:  # noqa: BLE001 - any load failure must reach /readyz and the log
            self.failure = str(error) if isinstance(error, SGNavError) else f"{type(error).__name__}: {error}"
            log.error("grounding backend failed to load: %s", self.failure)
            if self._on_failure is not None:
                self._on_failure(self.failure)
        finally:
            self.settled.set()

    def _load(self) -> None:
        started = time.perf_counter()
        log.info("loading grounding backend %r", self.config.grounding.backend)
        grounder = self._factory(self.config.grounding)
        grounder.warmup()
        # The models, modules and caches now live for the whole process: move them out of the cyclic
        # collector's view, or every full collection rescans them (a fifth of the CPU under load).
        gc.freeze()
        sessions = GroundingSessions(grounder, self.config.grounding.session_ttl_s, self.config.max_sessions)
        with self._lifecycle:
            if self._closed:  # the server stopped while the models loaded
                return
            self.grounder, self.sessions = grounder, sessions
            if self.config.zenoh:
                from grounding_service.stream import GroundingStream

                self.stream = GroundingStream(
                    self.config.stream, grounder, sessions=sessions, metrics=self.metrics
                )
                self.stream.start()
                if self.config.stream.ros2:
                    self._start_ros2()
            self.ready = True
        self.metrics.ready.set(1)
        log.info("grounding backend %r ready in %.1f s", grounder.backend_name, time.perf_counter() - started)

    def _start_ros2(self) -> None:
        """``sgnav serve --zenoh --ros2``: the grounding stream's ROS 2 translator (the one of ``sgnav
        ground stream --ros2``) beside the stream, started in the background, retrying while the bus is
        not there: a bridge that cannot join never fails the server."""
        from services.ros2_bridge import grounding_bridge, started_when

        up = threading.Event()
        up.set()  # the stream's session is open
        self._ros2.enter_context(started_when(grounding_bridge(self.config.stream.bus), up))

    async def sweep_forever(self) -> None:
        """Expire idle sessions every ``session_sweep_s`` seconds."""
        while True:
            await asyncio.sleep(self.config.session_sweep_s)
            if self.sessions is not None:
                expired = await anyio.to_thread.run_sync(self.sessions.expire)
                if expired:
                    log.info("expired %d idle session(s)", expired)
                self.metrics.sessions.set(len(self.sessions))
            if self.ready:
                self.metrics.ready.set(0 if self.health_problem() else 1)

    async def close(self) -> None:
        """Stop the stream (closing its Zenoh session); idempotent."""
        await anyio.to_thread.run_sync(self._close)

    def _close(self) -> None:
        with self._lifecycle:
            self._closed = True
            self.ready = False
            stream, self.stream = self.stream, None
        self.metrics.ready.set(0)
        self._ros2.close()
        if stream is not None:
            stream.stop()
        self.metrics.close()

    # ------------------------------------------------------------------ requests
    def require_ready(self) -> GroundingSessions:
        """The sessions table, or :class:`NotReadyError` (503) while loading."""
        if not self.ready or self.sessions is None:
            state = f"failed to load: {self.failure}" if self.failure else "is loading and warming up"
            raise NotReadyError(
                f"the grounding backend {self.config.grounding.backend!r} {state}; poll GET /readyz",
                self.config.concurrency.retry_after_s,
            )
        return self.sessions

    def health_problem(self) -> tuple[str, str] | None:
        """Why this server cannot ground now, as ``(code, message)``, or None when it can.

        Beyond the backend being loaded: no model call has been running for longer than
        ``concurrency.stuck_after_s`` (a stuck call holds its thread for good), and, with ``--zenoh``,
        every grounding stream worker beats (the same check that withdraws the liveliness token).
        """
        if not self.ready:
            return None
        if self.admission is not None:
            running_s = self.admission.longest_running_s()
            if running_s > self.config.concurrency.stuck_after_s:
                return "stuck", (
                    f"a model call has been running for {running_s:.0f} s (limit "
                    f"{self.config.concurrency.stuck_after_s:g} s): the backend looks stuck; restart the "
                    "server"
                )
        stream = self.stream
        if stream is not None:
            problem = stream.health_problem()
            if problem is not None:
                return "stream_unhealthy", f"the Zenoh grounding stream cannot ground: {problem}"
        return None

    @property
    def backend_name(self) -> str:
        return self.grounder.backend_name if self.grounder is not None else self.config.grounding.backend

    async def ground(self, jobs: list[GroundJob]) -> list[GroundingResult]:
        """Decode and ground ``jobs`` in a worker thread, under admission control."""
        sessions = self.require_ready()
        assert self.admission is not None
        try:
            results = await self.admission.run(self._ground_jobs, sessions, jobs)
        except OverloadedError:
            self.metrics.overloaded.inc()
            raise
        for result in results:
            self.metrics.observe_stages(result.timings_ms, "http")
        self.metrics.sessions.set(len(sessions))
        return results

    def _ground_jobs(self, sessions: GroundingSessions, jobs: list[GroundJob]) -> list[GroundingResult]:
        limits = self.config.limits
        # Every frame's base64 and header (format, size) first, decoding no pixel: a bad frame refuses the
        # batch before any frame is grounded.
        headers = [check_image(_job_bytes(job), limits, job.field) for job in jobs]
        results = []
        # Then one frame at a time, decoded, grounded and let go: a batch never holds more than one decoded
        # frame (sixteen 4096x4096 16-bit PNGs would be 2 GB at once), and a large frame waits for the
        # process's one large-image turn, so concurrent requests never hold two.
        for index, (job, header) in enumerate(zip(jobs, headers, strict=True)):
            with large_image_turn(header.width, header.height):
                image = decode_image(_job_bytes(job), limits, job.field, rgb8=True)
                try:
                    results.append(sessions.ground(image, job.description, job.session))
                except RequestInputError:
                    raise
                except InputError as error:
                    if len(jobs) == 1:
                        raise
                    raise RequestInputError(f"frame {index}: {error}") from None
                finally:
                    del image
        return results


def _job_bytes(job: GroundJob) -> bytes:
    """The still-encoded image of a job (base64 decoded when it came as JSON)."""
    return decode_b64(job.payload, job.field) if isinstance(job.payload, str) else job.payload
