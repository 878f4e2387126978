"""The grounding pipeline (paper Algorithm 1, lines 1-10): description + frame -> target box and z_t.

Stages, each timed: prompts (parse + P+/P-), detect (one backend pass over P+ and P-), filter
(horizon, geometry, attribute, conflict), verify (semantic verification and selection) and state
(z_t and the per-session cache).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from grounding_service.backends.base import GroundingBackend
from grounding_service.config import GroundingConfig, Thresholds
from grounding_service.filtering import Candidate, estimate_horizon, filter_candidates
from grounding_service.parse import parse_description
from grounding_service.prompts import PromptBuilder
from grounding_service.verification import select_target
from services.contract import CandidateOut, GroundingResult, ImageSize, PromptsOut, TargetOut
from services.errors import ConfigError, InputError
from services.geometry import Box, normalise_box
from services.target_state import TargetState, TargetStateCache, build_target_state

STAGES: tuple[str, ...] = ("prompts", "detect", "filter", "verify", "state", "total")


def load_backend(config: GroundingConfig) -> GroundingBackend:
    """Build the backend ``config.backend`` names ("lite" or "hf"); heavy imports happen here."""
    if config.backend == "lite":
        from grounding_service.lite.backend import LiteBackend

        return LiteBackend(config)
    if config.backend == "hf":
        from grounding_service.backends.hf import HFBackend

        return HFBackend(config.hf)
    raise ConfigError(f"backend {config.backend!r} is unknown: use 'lite' or 'hf'")


def prepare_image(image: object, max_pixels: int) -> np.ndarray:
    """Validate an image and convert it to contiguous HxWx3 uint8 RGB.

    Grayscale (HxW or HxWx1) is replicated, RGBA drops alpha, uint16 is scaled by 1/257, float
    images in [0, 1] are scaled by 255.

    Raises:
        InputError: not an array, empty, wrong shape or dtype, non-finite, or more than ``max_pixels``.
    """
    if not isinstance(image, np.ndarray):
        raise InputError(f"image must be a numpy array (HxWx3 uint8 RGB), got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise InputError(f"image shape {image.shape} is not HxW, HxWx1, HxWx3 or HxWx4")
    height, width = image.shape[:2]
    if height == 0 or width == 0:
        raise InputError(f"image is empty ({width}x{height} pixels)")
    if height * width > max_pixels:
        raise InputError(
            f"image is {width}x{height} = {width * height / 1e6:.1f} MP; "
            f"the limit is {max_pixels / 1e6:.1f} MP"
        )
    if image.dtype == np.uint8:
        pixels = image
    elif image.dtype == np.uint16:
        pixels = (image.astype(np.uint32) // 257).astype(np.uint8)
    elif image.dtype in (np.float32, np.float64, np.float16):
        if not np.isfinite(image).all():
            raise InputError("image has NaN or infinite values")
        scale = 255.0 if float(image.max(initial=0.0)) <= 1.0 else 1.0
        pixels = np.clip(image.astype(np.float32) * scale, 0, 255).round().astype(np.uint8)
    else:
        raise InputError(f"image dtype {image.dtype} is not supported: use uint8, uint16 or float in [0, 1]")
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[:, :, None], 3, axis=2)
    elif pixels.shape[2] == 4:
        pixels = pixels[:, :, :3]
    return np.ascontiguousarray(pixels)


def _effective_thresholds(config: Thresholds, backend: GroundingBackend) -> Thresholds:
    """Config thresholds, with the backend's calibrated defaults for the ones not set explicitly."""
    defaults = dict(getattr(backend, "threshold_defaults", None) or {})
    unknown = set(defaults) - set(Thresholds.model_fields)
    if unknown:
        raise ConfigError(f"backend threshold_defaults has unknown keys {sorted(unknown)}")
    update = {k: v for k, v in defaults.items() if k not in config.model_fields_set}
    return Thresholds.model_validate({**config.model_dump(), **update}) if update else config


def _horizon(image: np.ndarray, detections: list) -> float | None:
    """The horizon row: the backend's own estimate (``extras["horizon_y"]``) if it made one."""
    for det in detections:
        value = det.extras.get("horizon_y") if isinstance(det.extras, dict) else None
        if value is not None and np.isfinite(value):
            return float(value)
    return estimate_horizon(image)


@dataclass
class _Session:
    cache: TargetStateCache
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_used: float = field(default_factory=time.monotonic)


def _box_norm(box: Box, width: int, height: int) -> list[float]:
    return list(normalise_box(box, width, height))


class Grounder:
    """Grounds descriptions in frames. Create one per process and reuse it (models load once).

    Args:
        config: Pipeline configuration (defaults if None).
        backend: A ready backend; None builds ``config.backend`` with :func:`load_backend`.

    ``ground`` is thread-safe: calls of one session run one at a time (its cache stays ordered),
    calls of different sessions and stateless calls run concurrently.
    """

    def __init__(
        self, config: GroundingConfig | None = None, backend: GroundingBackend | None = None
    ) -> None:
        self.config = config or GroundingConfig()
        self.backend = backend if backend is not None else load_backend(self.config)
        self.thresholds = _effective_thresholds(self.config.thresholds, self.backend)
        self.prompts = PromptBuilder(self.backend, self.thresholds.tau_excl, self.config.prompt_cache_size)
        self._sessions: dict[str, _Session] = {}
        self._sessions_lock = threading.Lock()

    @property
    def backend_name(self) -> str:
        """The backend's name ("lite", "hf", ...)."""
        return str(getattr(self.backend, "name", type(self.backend).__name__))

    def warmup(self) -> None:
        """Load the backend's weights and run one pass on a blank frame."""
        self.backend.warmup()

    # ------------------------------------------------------------------ sessions
    def _session(self, session: str) -> _Session:
        with self._sessions_lock:
            entry = self._sessions.get(session)
            if entry is None:
                entry = _Session(TargetStateCache(self.config.max_age_steps, self.config.steps_per_refresh))
                self._sessions[session] = entry
            entry.last_used = time.monotonic()
            return entry

    def reset_session(self, session: str) -> None:
        """Forget a session's cached target (new episode or new description)."""
        with self._sessions_lock:
            entry = self._sessions.pop(session, None)
        if entry is not None:
            entry.cache.reset()

    def expire_sessions(self, now: float | None = None) -> int:
        """Drop sessions idle for longer than ``session_ttl_s``; returns how many were dropped.

        Args:
            now: ``time.monotonic()`` reading to compare against (default: now).
        """
        now = time.monotonic() if now is None else now
        with self._sessions_lock:
            stale = [k for k, v in self._sessions.items() if now - v.last_used > self.config.session_ttl_s]
            for key in stale:
                del self._sessions[key]
        return len(stale)

    @property
    def session_count(self) -> int:
        with self._sessions_lock:
            return len(self._sessions)

    # ------------------------------------------------------------------ grounding
    def ground(self, image: np.ndarray, description: str, session: str | None = None) -> GroundingResult:
        """Ground ``description`` in one frame.

        Args:
            image: HxWx3 uint8 RGB (grayscale, RGBA, uint16 and float images are converted).
            description: The operator's target description.
            session: Keys the z_t cache (a vehicle id); None makes a stateless call.

        Returns:
            The contract's GroundingResult: boxes in pixels (and normalised), z_t, per-stage timings (ms).

        Raises:
            InputError: bad image or description.
        """
        start = time.perf_counter()
        pixels = prepare_image(image, self.config.max_image_pixels)
        spec = parse_description(description)
        if session is not None and not session.strip():
            raise InputError("session must be a non-empty id or None")
        self.expire_sessions()
        prompt_set = self.prompts.build(spec)
        t_prompts = time.perf_counter()

        height, width = pixels.shape[:2]
        if prompt_set.positive:
            positives, negatives = self.backend.detect(
                pixels, list(prompt_set.positive), list(prompt_set.negative)
            )
        else:
            positives, negatives = [], []
        t_detect = time.perf_counter()

        horizon = _horizon(pixels, positives) if positives else None
        if self.config.filtering:
            candidates = filter_candidates(
                pixels, spec, list(positives), list(negatives), self.thresholds, horizon
            )
        else:
            candidates = [Candidate.from_detection(d) for d in positives]
        t_filter = time.perf_counter()

        chosen = select_target(
            pixels,
            candidates,
            prompt_set.verification,
            self.backend,
            spec,
            self.thresholds,
            semantic=self.config.semantic_verification,
            horizon=horizon,
            camera=self.config.camera,
        )
        t_verify = time.perf_counter()

        z_obs = None
        if chosen is not None:
            similarity = chosen.similarity if chosen.similarity is not None else 0.0
            z_obs = build_target_state(
                chosen.box,
                (width, height),
                similarity,
                chosen.det_score,
                self.thresholds.alpha,
                self.thresholds.beta,
            )
        if session is None:
            z = z_obs if z_obs is not None else TargetState.null()
        else:
            entry = self._session(session)
            with entry.lock:
                z = entry.cache.observe(z_obs)
        t_state = time.perf_counter()

        timings = {
            "prompts": t_prompts - start,
            "detect": t_detect - t_prompts,
            "filter": t_filter - t_detect,
            "verify": t_verify - t_filter,
            "state": t_state - t_verify,
            "total": t_state - start,
        }
        target = None
        if chosen is not None and z_obs is not None:
            target = TargetOut(
                box=list(chosen.box),
                box_norm=_box_norm(chosen.box, width, height),
                score=z_obs.q,
                phrase=chosen.phrase,
            )
        return GroundingResult(
            description=description,
            target=target,
            z_t=z.to_vector().tolist(),
            candidates=[
                CandidateOut(
                    box=list(c.box),
                    box_norm=_box_norm(c.box, width, height),
                    phrase=c.phrase,
                    det_score=c.det_score,
                    similarity=c.similarity,
                    rejected_by=c.rejected_by,
                )
                for c in candidates
            ],
            prompts=PromptsOut(positive=list(prompt_set.positive), negative=list(prompt_set.negative)),
            timings_ms={k: round(v * 1000.0, 4) for k, v in timings.items()},
            image=ImageSize(width=width, height=height),
            session=session,
            backend=self.backend_name,
        )
