"""The grounded target control state z_t and its short-term cache (paper section 3.2.5).

``z_t = [chi, x, y, w, h, rho, q, eta]`` (layout in ``services.contract.Z_FIELDS``): validity,
box centre / W and / H, box width / W, height / H, area / (W H), confidence
``q = sigmoid(alpha s + beta r_det)`` and cache age / max age. A cached state keeps ``chi = 1`` (it is
still a valid target state) while ``eta`` grows; once ``eta`` would exceed 1 the null state is used.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from services.contract import Z_DIM, null_target_state
from services.errors import InputError

Box = tuple[float, float, float, float]


def sigmoid(x: float) -> float:
    """Numerically safe logistic function."""
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def build_target_state(
    box: Box,
    image_size: tuple[int, int],
    similarity: float,
    det_score: float,
    alpha: float,
    beta: float,
) -> np.ndarray:
    """z_t of a freshly verified target.

    Args:
        box: ``(x1, y1, x2, y2)`` in pixels; clipped to the image.
        image_size: ``(W, H)`` in pixels.
        similarity: Verifier similarity s_t of the selected box (cosine).
        det_score: Detector confidence r_t^det of the selected box, in [0, 1].
        alpha: Weight of ``similarity`` in q.
        beta: Weight of ``det_score`` in q.

    Returns:
        float32 array (8,): ``[1, cx/W, cy/H, w/W, h/H, wh/(WH), q, 0]``.

    Raises:
        InputError: the image size is not positive or a value is not finite.
    """
    width, height = (float(v) for v in image_size)
    if not (width > 0 and height > 0):
        raise InputError(f"image_size must be positive (W, H), got {image_size}")
    values = (*box, similarity, det_score)
    if not all(math.isfinite(float(v)) for v in values):
        raise InputError(
            f"box/similarity/det_score must be finite, got box={box} s={similarity} r={det_score}"
        )
    x1, x2 = sorted((min(max(float(box[0]), 0.0), width), min(max(float(box[2]), 0.0), width)))
    y1, y2 = sorted((min(max(float(box[1]), 0.0), height), min(max(float(box[3]), 0.0), height)))
    w, h = x2 - x1, y2 - y1
    q = sigmoid(alpha * float(similarity) + beta * float(det_score))
    z = [
        1.0,
        (x1 + x2) / 2 / width,
        (y1 + y2) / 2 / height,
        w / width,
        h / height,
        w * h / (width * height),
        q,
        0.0,
    ]
    return np.asarray(z, dtype=np.float32)


def is_valid(z: np.ndarray | None) -> bool:
    """True for a z_t that carries a target (chi = 1)."""
    return z is not None and len(z) == Z_DIM and float(z[0]) >= 0.5


def age_state(z: np.ndarray, steps: int, max_age_steps: int) -> np.ndarray:
    """Age a state by ``steps`` control steps: ``eta += steps / max_age_steps``.

    Returns the null state when ``z`` is null or the new age exceeds 1 (the cache expired).
    """
    if max_age_steps < 1:
        raise InputError(f"max_age_steps must be >= 1, got {max_age_steps}")
    if steps < 0:
        raise InputError(f"steps must be >= 0, got {steps}")
    if not is_valid(z):
        return null_target_state()
    eta = float(z[7]) + steps / max_age_steps
    if eta > 1.0 + 1e-9:
        return null_target_state()
    aged = np.array(z, dtype=np.float32, copy=True)
    aged[7] = min(eta, 1.0)
    return aged


class TargetStateCache:
    """Short-term cache of the last valid z_t, one per vehicle/session. Thread-safe.

    Args:
        max_age_steps: A cached state stays valid this many control steps.
        steps_per_refresh: Control steps between refreshes: a refresh without a target ages the
            cache by this much.
    """

    def __init__(self, max_age_steps: int, steps_per_refresh: int) -> None:
        if max_age_steps < 1 or steps_per_refresh < 1:
            raise InputError(
                f"max_age_steps ({max_age_steps}) and steps_per_refresh ({steps_per_refresh}) must be >= 1"
            )
        self.max_age_steps = int(max_age_steps)
        self.steps_per_refresh = int(steps_per_refresh)
        self._z: np.ndarray | None = None
        self._lock = threading.Lock()

    def observe(self, z_obs: np.ndarray | None) -> np.ndarray:
        """One refresh: a valid observation replaces the cache (age 0); None (or a null state)
        ages the cache by ``steps_per_refresh`` and returns it, or the null state once expired."""
        with self._lock:
            if is_valid(z_obs):
                self._z = np.array(z_obs, dtype=np.float32, copy=True)
                self._z[7] = 0.0
            else:
                self._age(self.steps_per_refresh)
            return self._current()

    def tick(self, steps: int = 1) -> np.ndarray:
        """Age the cache by ``steps`` control steps between refreshes and return the current z_t."""
        with self._lock:
            self._age(steps)
            return self._current()

    @property
    def current(self) -> np.ndarray:
        """The current z_t (a copy): the cached state, or null."""
        with self._lock:
            return self._current()

    def reset(self) -> None:
        """Forget the cached target (new episode or new description)."""
        with self._lock:
            self._z = None

    def _age(self, steps: int) -> None:
        if self._z is not None:
            aged = age_state(self._z, steps, self.max_age_steps)
            self._z = aged if is_valid(aged) else None

    def _current(self) -> np.ndarray:
        return null_target_state() if self._z is None else self._z.copy()
