"""The grounded target control state z_t (paper section 3.2.5): its type, building, ageing and cache.

``z_t = [chi, x, y, w, h, rho, q, eta]`` (:data:`Z_FIELDS`): validity, box centre / W and / H, box
width / W, height / H, area / (W H), confidence ``q = sigmoid(alpha s + beta r_det)`` and cache age /
max age. A cached state keeps ``chi = 1`` (it is still a valid target state) while ``eta`` grows; once
``eta`` would exceed 1 the null state is used.

On the wire (``GroundingResult.z_t``) and in the policy's observation z_t is a vector of 8 float32
values; in code it is a :class:`TargetState`, whose fields hold exactly those float32 values, so
``TargetState.from_vector(v).to_vector()`` equals ``np.float32(v)``. Read it by name, never by position.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace
from operator import attrgetter

import numpy as np

from services.errors import ContractError, InputError
from services.geometry import Box, clip_box

Z_FIELDS: tuple[str, ...] = ("chi", "x", "y", "w", "h", "rho", "q", "eta")
Z_DIM = len(Z_FIELDS)
#: The null target state: no target observed, no valid cache (age saturated).
NULL_TARGET_STATE: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
#: A state carries a target when its validity flag ``chi`` is at least this (chi is 0 or 1 by design).
CHI_VALID = 0.5

_VALUES = attrgetter(*Z_FIELDS)

#: Control steps between two target-state refreshes (the env's ``refresh_interval``, the control
#: client's ``refresh_every``, the grounding cache's ``steps_per_refresh``).
DEFAULT_REFRESH_INTERVAL_STEPS = 5
#: Control steps a cached target stays valid (``max_age_steps`` of grounding and control client).
DEFAULT_CACHE_MAX_AGE_STEPS = 10


def null_target_state() -> np.ndarray:
    """A fresh float32 copy of the null z_t vector."""
    return np.asarray(NULL_TARGET_STATE, dtype=np.float32)


def sigmoid(x: float) -> float:
    """Numerically safe logistic function."""
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


@dataclass(frozen=True, slots=True)
class TargetState:
    """z_t with named fields. Each value is rounded to float32 on construction (as on the wire).

    Attributes:
        chi: Validity (1: a target, fresh or cached; 0: none).
        x: Box centre / image width.
        y: Box centre / image height.
        w: Box width / image width.
        h: Box height / image height.
        rho: Box area / image area.
        q: Confidence ``sigmoid(alpha s + beta r_det)``.
        eta: Cache age / max age (0: observed in this refresh; 1: about to expire).
    """

    chi: float
    x: float
    y: float
    w: float
    h: float
    rho: float
    q: float
    eta: float

    def __post_init__(self) -> None:
        rounded = np.asarray(_VALUES(self), dtype=np.float32).tolist()
        for name, value in zip(Z_FIELDS, rounded, strict=True):
            object.__setattr__(self, name, value)

    @classmethod
    def null(cls) -> TargetState:
        """No target observed and no valid cache."""
        return cls(*NULL_TARGET_STATE)

    @classmethod
    def from_vector(cls, z: Sequence[float] | np.ndarray) -> TargetState:
        """The state of an 8-value z_t vector (``GroundingResult.z_t``, the tail of an observation).

        Raises:
            ContractError: ``z`` does not have exactly :data:`Z_DIM` values.
        """
        values = np.asarray(z, dtype=np.float32).reshape(-1)
        if values.shape != (Z_DIM,):
            raise ContractError(f"z_t needs {Z_DIM} values {list(Z_FIELDS)}, got {values.size}")
        return cls(*values.tolist())

    def to_vector(self) -> np.ndarray:
        """The float32 z_t vector, shape ``(Z_DIM,)``, in the order of :data:`Z_FIELDS`."""
        return np.asarray(_VALUES(self), dtype=np.float32)

    @property
    def is_valid(self) -> bool:
        """True for a state that carries a target (fresh or cached): ``chi >= CHI_VALID``."""
        return self.chi >= CHI_VALID

    @property
    def is_fresh(self) -> bool:
        """True for a valid state observed in this refresh (age 0)."""
        return self.is_valid and self.eta <= 0.0

    def box(self, width: float, height: float) -> Box:
        """The encoded box ``(x1, y1, x2, y2)`` in pixels of a ``width`` x ``height`` frame."""
        return (
            (self.x - self.w / 2.0) * width,
            (self.y - self.h / 2.0) * height,
            (self.x + self.w / 2.0) * width,
            (self.y + self.h / 2.0) * height,
        )


def is_valid(state: TargetState | Sequence[float] | np.ndarray | None) -> bool:
    """The one validity rule, for a state or a z_t vector: present, 8 values, ``chi >= CHI_VALID``."""
    if state is None:
        return False
    if isinstance(state, TargetState):
        return state.is_valid
    return len(state) == Z_DIM and float(state[0]) >= CHI_VALID


def build_target_state(
    box: Box | Sequence[float],
    image_size: tuple[int, int],
    similarity: float,
    det_score: float,
    alpha: float,
    beta: float,
) -> TargetState:
    """z_t of a freshly verified target.

    Args:
        box: ``(x1, y1, x2, y2)`` in pixels; clipped to the image.
        image_size: ``(W, H)`` in pixels.
        similarity: Verifier similarity s_t of the selected box (cosine).
        det_score: Detector confidence r_t^det of the selected box, in [0, 1].
        alpha: Weight of ``similarity`` in q.
        beta: Weight of ``det_score`` in q.

    Returns:
        ``TargetState(1, cx/W, cy/H, w/W, h/H, wh/(WH), q, 0)``.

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
    x1, y1, x2, y2 = clip_box(box, width, height)
    w, h = x2 - x1, y2 - y1
    return TargetState(
        chi=1.0,
        x=(x1 + x2) / 2 / width,
        y=(y1 + y2) / 2 / height,
        w=w / width,
        h=h / height,
        rho=w * h / (width * height),
        q=sigmoid(alpha * float(similarity) + beta * float(det_score)),
        eta=0.0,
    )


def age_state(state: TargetState, steps: int, max_age_steps: int) -> TargetState:
    """Age a state by ``steps`` control steps: ``eta += steps / max_age_steps``.

    Returns the null state when ``state`` is null or the new age exceeds 1 (the cache expired).
    """
    if max_age_steps < 1:
        raise InputError(f"max_age_steps must be >= 1, got {max_age_steps}")
    if steps < 0:
        raise InputError(f"steps must be >= 0, got {steps}")
    if not state.is_valid:
        return TargetState.null()
    eta = state.eta + steps / max_age_steps
    if eta > 1.0 + 1e-9:
        return TargetState.null()
    return replace(state, eta=min(eta, 1.0))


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
        self._state: TargetState | None = None
        self._lock = threading.Lock()

    def observe(self, observed: TargetState | None) -> TargetState:
        """One refresh: a valid observation replaces the cache (age 0); None (or a null state)
        ages the cache by ``steps_per_refresh`` and returns it, or the null state once expired."""
        with self._lock:
            if observed is not None and observed.is_valid:
                self._state = replace(observed, eta=0.0)
            else:
                self._age(self.steps_per_refresh)
            return self._current()

    def tick(self, steps: int = 1) -> TargetState:
        """Age the cache by ``steps`` control steps between refreshes and return the current z_t."""
        with self._lock:
            self._age(steps)
            return self._current()

    @property
    def current(self) -> TargetState:
        """The current z_t: the cached state, or null."""
        with self._lock:
            return self._current()

    def reset(self) -> None:
        """Forget the cached target (new episode or new description)."""
        with self._lock:
            self._state = None

    def _age(self, steps: int) -> None:
        if self._state is not None:
            aged = age_state(self._state, steps, self.max_age_steps)
            self._state = aged if aged.is_valid else None

    def _current(self) -> TargetState:
        return TargetState.null() if self._state is None else self._state
