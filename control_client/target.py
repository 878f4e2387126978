"""The control client's grounded target: asynchronous requests, the newest result, and its age.

Results land whenever the grounding link answers; each replaces the cached z_t aged by the control steps
since its frame was taken, and every control step ages the cache by one more
(``services.target_state.age_state``), so a slow or dead grounding server ages z_t out to null.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from control_client.grounding_link import GroundingLink
from services.contract import GroundingResult
from services.target_state import TargetState, age_state

log = logging.getLogger("sgnav.control")
#: Extra wait (s) beyond the request timeout before a lockstep refresh gives up on its answer.
LOCKSTEP_GRACE_S = 1.0


class GroundedTarget:
    """One vehicle's cached z_t and its in-flight grounding request.

    Args:
        link: Where frames are grounded.
        session: Grounder session (the vehicle id).
        max_age_steps: Control steps after which a cached target is null.
        ground_size: (W, H) in pixels frames are resized to before grounding (None: as they are).
        timeout_s: Per-request timeout (s).
        stats: Counters to update (``grounded``, ``grounding_errors``, ``busy_refreshes``, ``grounding_s``).
        on_result: Called with each result taken and its frame's stamp (the one given when it was sent).
    """

    def __init__(
        self,
        link: GroundingLink,
        session: str,
        max_age_steps: int,
        ground_size: tuple[int, int] | None,
        timeout_s: float,
        stats: dict[str, Any],
        on_result: Callable[[GroundingResult, float | None], None] | None = None,
    ) -> None:
        self.link = link
        self.session = session
        self.max_age_steps = max_age_steps
        self.ground_size = ground_size
        self.timeout_s = timeout_s
        self.stats = stats
        self.on_result = on_result
        self.state = TargetState.null()
        self._pending: Future | None = None
        self._pending_step = 0
        self._pending_t = 0.0
        self._pending_stamp: float | None = None
        self._last_error = ""

    @property
    def z(self) -> np.ndarray:
        """The current z_t as the policy's float32 vector."""
        return self.state.to_vector()

    @property
    def valid(self) -> bool:
        """True while z_t holds a target (chi = 1)."""
        return self.state.is_valid

    def reset(self, wait: bool = False) -> None:
        """New episode or description: null z_t, drop the request in flight, clear the grounder's session
        (``wait``: until it is cleared, bounded by the timeout)."""
        self.state = TargetState.null()
        self._pending = None
        done = self.link.reset_session(self.session)
        if wait and done is not None:
            try:
                done.result(timeout=self.timeout_s)
            except Exception:  # noqa: BLE001 - the server may be down: grounding then fails and ages
                pass

    def age(self, steps: int = 1) -> None:
        """Age the cached z_t by ``steps`` control steps."""
        self.state = age_state(self.state, steps, self.max_age_steps)

    def submit(self, image: np.ndarray, description: str, step: int, stamp_s: float | None = None) -> None:
        """Send ``image`` (taken at control step ``step``, its frame stamped ``stamp_s``) unless a request
        is still in flight."""
        if self._pending is not None:
            self.stats["busy_refreshes"] += 1
            return
        self._pending = self.link.submit(self._resize(image), description, self.session)
        self._pending_step = step
        self._pending_t = time.perf_counter()
        self._pending_stamp = stamp_s

    def poll(self, step: int) -> None:
        """Take the request's result if it has finished (never waits)."""
        if self._pending is None or not self._pending.done():
            return
        future, self._pending = self._pending, None
        self.stats["grounding_s"].append(time.perf_counter() - self._pending_t)
        self._take(future, step - self._pending_step, self._pending_stamp)

    def ground_now(self, image: np.ndarray, description: str, stamp_s: float | None = None) -> None:
        """Lockstep refresh: ground ``image`` and wait for the answer (bounded by the timeout)."""
        future = self.link.submit(self._resize(image), description, self.session)
        try:
            future.result(timeout=self.timeout_s + LOCKSTEP_GRACE_S)
        except Exception:  # noqa: BLE001 - reported by _take
            pass
        self._take(future, 0, stamp_s)

    def _resize(self, image: np.ndarray) -> np.ndarray:
        size = self.ground_size
        if size is None or (image.shape[1], image.shape[0]) == tuple(size):
            return image
        import cv2

        return cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA)

    def _take(self, future: Future, steps_old: int, stamp_s: float | None = None) -> None:
        if not future.done():
            future.cancel()
        try:
            result = future.result(timeout=0)
        except Exception as error:  # noqa: BLE001 - any grounding failure just leaves the cache to age
            self.stats["grounding_errors"] += 1
            message = str(error).splitlines()[0] if str(error) else type(error).__name__
            if message != self._last_error:
                log.warning("control %s: grounding failed (%s); z_t ages out", self.session, message)
                self._last_error = message
            return
        if self._last_error:
            log.info("control %s: grounding answers again", self.session)
            self._last_error = ""
        self.stats["grounded"] += 1
        self.state = age_state(TargetState.from_vector(result.z_t), max(0, steps_old), self.max_age_steps)
        if self.on_result is not None:
            self.on_result(result, stamp_s)
