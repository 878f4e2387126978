"""Prometheus metrics of one app, and the ASGI middleware that records them, checks tokens, bounds bodies.

Each app owns its ``CollectorRegistry`` (several apps in one test process do not collide). With
``--workers N`` the workers write their values to one shared folder (prometheus_client's multiprocess
mode, switched on by :func:`multiprocess_folder` before they start), and ``/metrics`` from any worker
reports the sum over all of them.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import tempfile
import time
from collections.abc import Awaitable, Callable, Iterator, MutableMapping
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest, multiprocess

from grounding_service.server.auth import PUBLIC_PATHS, bearer_problem
from grounding_service.server.errors import PayloadTooLargeError, RequestTimeoutError, error_body

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: Latency buckets in seconds: 1 ms .. 10 s, dense where the lite backend lives (5-50 ms).
LATENCY_BUCKETS_S = (
    0.001,
    0.0025,
    0.005,
    0.0075,
    0.01,
    0.015,
    0.02,
    0.03,
    0.05,
    0.075,
    0.1,
    0.25,
    0.5,
    1,
    2.5,
    10,
)
UNMATCHED_ROUTE = "<unmatched>"
#: prometheus_client reads this variable when a process first imports it: it is the library's switch
#: to multiprocess mode, set only for the worker processes this server spawns.
MULTIPROCESS_ENV = "PROMETHEUS_MULTIPROC_DIR"


@contextlib.contextmanager
def multiprocess_folder() -> Iterator[str]:
    """A fresh folder for the workers' metric files, exported to processes started inside the block."""
    previous = os.environ.get(MULTIPROCESS_ENV)
    with tempfile.TemporaryDirectory(prefix="sgnav-metrics-") as folder:
        os.environ[MULTIPROCESS_ENV] = folder
        try:
            yield folder
        finally:
            if previous is None:
                os.environ.pop(MULTIPROCESS_ENV, None)
            else:
                os.environ[MULTIPROCESS_ENV] = previous


def _multiprocess_active() -> bool:
    from prometheus_client import values

    return values.ValueClass is not values.MutexValue


class Metrics:
    """The server's Prometheus collectors."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.multiprocess = _multiprocess_active()
        self.requests = Counter(
            "sgnav_http_requests",
            "HTTP requests by route, method and status.",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "sgnav_http_request_duration_seconds",
            "HTTP request latency by route (s).",
            ["route"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.stages = Histogram(
            "sgnav_grounding_stage_duration_seconds",
            "Latency of each grounding stage (s).",
            ["stage"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.frames = Counter(
            "sgnav_grounded_frames",
            "Frames grounded, by source (http or zenoh).",
            ["source"],
            registry=self.registry,
        )
        # Gauges across workers: in-flight requests and sessions add up; ready is the least ready worker.
        self.inflight = Gauge(
            "sgnav_http_inflight_requests",
            "Requests being handled.",
            registry=self.registry,
            multiprocess_mode="livesum",
        )
        self.overloaded = Counter(
            "sgnav_overload_rejections",
            "Requests refused with 503 because the queue was full.",
            registry=self.registry,
        )
        self.ready = Gauge(
            "sgnav_ready",
            "1 once the backend is loaded and warmed.",
            registry=self.registry,
            multiprocess_mode="livemin",
        )
        self.sessions = Gauge(
            "sgnav_sessions", "Sessions remembered.", registry=self.registry, multiprocess_mode="livesum"
        )

    def exposition(self) -> bytes:
        """The Prometheus text of this process, or of all workers in multiprocess mode."""
        if not self.multiprocess:
            return generate_latest(self.registry)
        registry = CollectorRegistry()
        multiprocess.MultiProcessCollector(registry)
        return generate_latest(registry)

    def close(self) -> None:
        """A worker that stops removes its live gauges from the shared folder."""
        if self.multiprocess:
            multiprocess.mark_process_dead(os.getpid())

    def observe_stages(self, timings_ms: dict[str, float], source: str) -> None:
        """Record one grounded frame's per-stage timings (milliseconds in, seconds out)."""
        for stage, milliseconds in timings_ms.items():
            self.stages.labels(stage).observe(max(0.0, float(milliseconds)) / 1000.0)
        self.frames.labels(source).inc()


def _route_of(scope: Scope) -> str:
    route = scope.get("route")
    path = getattr(route, "path", None)
    return path if isinstance(path, str) else UNMATCHED_ROUTE


class ServiceMiddleware:
    """Pure ASGI middleware: request counts and latency by route, the bearer token, body size and deadline.

    The token and a declared size are checked before the body is read. Without the token (when one is
    configured) every path but ``public_paths`` gets 401. A declared ``Content-Length`` over the limit gets
    413; a chunked body is counted as it streams and stopped with :class:`PayloadTooLargeError` (also
    413). A body still incomplete ``body_timeout_s`` after the app began reading it is answered 408
    (:class:`RequestTimeoutError`), so a slow client cannot hold a request open.
    """

    def __init__(
        self,
        app: ASGIApp,
        metrics: Metrics,
        max_body_bytes: int,
        token: str | None = None,
        body_timeout_s: float | None = None,
        public_paths: frozenset[str] = PUBLIC_PATHS,
    ) -> None:
        self.app = app
        self.metrics = metrics
        self.max_body_bytes = max_body_bytes
        self.token = token
        self.body_timeout_s = body_timeout_s
        self.public_paths = public_paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = {"code": 500}

        async def send_recording(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = int(message["status"])
            await send(message)

        self.metrics.inflight.inc()
        try:
            if self.token is not None and scope["path"] not in self.public_paths:
                problem = bearer_problem(_header(scope, b"authorization"), self.token)
                if problem is not None:
                    await _reject(
                        send_recording, 401, "unauthorized", problem, [(b"www-authenticate", b"Bearer")]
                    )
                    return
            declared = _content_length(scope)
            if declared is not None and declared > self.max_body_bytes:
                message = f"request body is {declared} bytes; the limit is {self.max_body_bytes} bytes"
                await _reject(send_recording, 413, "payload_too_large", message, [(b"connection", b"close")])
                return
            await self.app(scope, self._bounded(receive), send_recording)
        finally:
            self.metrics.inflight.dec()
            route = _route_of(scope)
            self.metrics.requests.labels(route, scope["method"], str(status["code"])).inc()
            self.metrics.latency.labels(route).observe(time.perf_counter() - started)

    def _bounded(self, receive: Receive) -> Receive:
        seen = 0
        limit = self.max_body_bytes
        timeout = self.body_timeout_s
        deadline: float | None = None
        complete = False

        async def receive_bounded() -> Message:
            nonlocal seen, deadline, complete
            if complete or timeout is None:  # after the body only a disconnect can come: no deadline
                message = await receive()
            else:
                loop = asyncio.get_running_loop()
                deadline = loop.time() + timeout if deadline is None else deadline
                try:
                    async with asyncio.timeout_at(deadline):  # no extra task, unlike wait_for
                        message = await receive()
                except TimeoutError:
                    raise RequestTimeoutError(
                        f"the request body did not arrive within {timeout:g} s ({seen} bytes received): "
                        "send it at once"
                    ) from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise PayloadTooLargeError(f"request body exceeds {limit} bytes: send a smaller image")
                complete = not message.get("more_body", False)
            return message

        return receive_bounded


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key == name:
            return value.decode("latin-1")
    return None


def _content_length(scope: Scope) -> int | None:
    value = _header(scope, b"content-length")
    try:
        return int(value) if value is not None else None
    except ValueError:
        return None


async def _reject(
    send: Send, status: int, code: str, message: str, headers: list[tuple[bytes, bytes]] | None = None
) -> None:
    body = json.dumps(error_body(code, message)).encode("utf-8")
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
