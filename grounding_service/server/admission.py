"""Bounded concurrency for model calls: a fixed number run in worker threads, a bounded number wait.

The event loop never runs a model call itself: work goes to anyio's thread pool through a
``CapacityLimiter`` of ``max_concurrency`` tokens. Requests beyond ``max_concurrency + max_queue``
are refused at once with :class:`OverloadedError` (HTTP 503 + Retry-After) instead of queueing
without bound.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TypeVar

import anyio
import anyio.to_thread

from grounding_service.server.errors import OverloadedError
from grounding_service.server.settings import ConcurrencyConfig

T = TypeVar("T")


class Admission:
    """Admission control in front of the model thread pool. Create it inside the running event loop."""

    def __init__(self, config: ConcurrencyConfig) -> None:
        self.config = config
        self.limiter = anyio.CapacityLimiter(config.max_concurrency)
        # Touched only from the event loop thread, so a plain int is enough.
        self._admitted = 0
        self.rejected = 0
        self._started: dict[int, float] = {}  # model calls running now: id -> monotonic start
        self._started_lock = threading.Lock()
        self._next_call = 0

    @property
    def capacity(self) -> int:
        """Requests admitted at most at once (running + waiting)."""
        return self.config.max_concurrency + self.config.max_queue

    @property
    def admitted(self) -> int:
        return self._admitted

    @property
    def running(self) -> int:
        return int(self.limiter.borrowed_tokens)

    @property
    def waiting(self) -> int:
        return max(0, self._admitted - self.running)

    async def run(self, function: Callable[..., T], *args: object) -> T:
        """Run ``function(*args)`` in a worker thread, or raise :class:`OverloadedError` if full."""
        if self._admitted >= self.capacity:
            self.rejected += 1
            raise OverloadedError(
                f"server overloaded: {self.running} model calls running and {self.waiting} waiting "
                f"(limit {self.config.max_concurrency} + {self.config.max_queue}); "
                f"retry after {self.config.retry_after_s} s",
                self.config.retry_after_s,
            )
        self._admitted += 1
        self._next_call += 1
        try:
            return await anyio.to_thread.run_sync(
                self._timed, self._next_call, function, args, limiter=self.limiter
            )
        finally:
            self._admitted -= 1

    def _timed(self, call: int, function: Callable[..., T], args: tuple[object, ...]) -> T:
        with self._started_lock:
            self._started[call] = time.monotonic()
        try:
            return function(*args)
        finally:
            with self._started_lock:
                self._started.pop(call, None)

    def longest_running_s(self) -> float:
        """Seconds the longest-running model call has been running (0 when none runs)."""
        with self._started_lock:
            oldest = min(self._started.values(), default=None)
        return 0.0 if oldest is None else time.monotonic() - oldest
