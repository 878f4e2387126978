"""Target-state sources the environment consults for z_t (``sim_service.source.TargetStateSource``).

* :class:`GroundedSource` (SGNav): z_t from the real grounding pipeline on the rendered frame, with the
  grounder's own per-session cache, exactly as at deployment. It never sees ground truth.
* :class:`OracleSource` (Oracle PPO): the instructed target's ground-truth box in the same z_t slots,
  built by the same ``build_target_state`` and aged by the same ``TargetStateCache``.
* No-Target and Vision-Only have no source: the environment fills the null z_t.
"""

from __future__ import annotations

import itertools
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from control_client.methods import GROUNDING_FRAME_SIZE, spec_for
from services.target_state import TargetState, TargetStateCache, age_state, build_target_state

if TYPE_CHECKING:
    from grounding_service.config import GroundingConfig
    from grounding_service.pipeline import Grounder
    from services.contract import GroundingResult
    from sim_service.truth import FrameTruth

#: The Oracle treats the target as unseen when less than this fraction of it is visible (0..1):
#: a sliver at the image edge or behind a hull gives no usable box, as for the real detector.
ORACLE_MIN_VISIBLE_FRACTION = 0.05

_session_ids = itertools.count()


def _unique_session() -> str:
    """A grounder session id unique within this machine (process id + counter)."""
    return f"train-{os.getpid()}-{next(_session_ids)}"


class GroundedSource:
    """SGNav's source: ground each refresh frame with the real :class:`Grounder`.

    The grounder keeps the cache (``TargetStateCache``) per ``session``, as the grounding server does
    for a vehicle; between refreshes this source ages the last z_t by one control step.

    Args:
        grounder: The process's one grounder (lite backend in training).
        frame_size: (width, height) in pixels of the frame the environment renders on refresh steps.
        session: Grounder session id; ``None`` picks one unique to this source.
    """

    privileged = False

    def __init__(
        self,
        grounder: Grounder,
        frame_size: tuple[int, int] = GROUNDING_FRAME_SIZE,
        session: str | None = None,
    ) -> None:
        self.grounder = grounder
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.session = session or _unique_session()
        self.max_age_steps = int(grounder.config.max_age_steps)
        self.description = ""
        self.last_result: GroundingResult | None = None
        self._state = TargetState.null()

    def reset(self, description: str, seed: int) -> None:
        """New episode: remember the description and clear the grounder's cache for this session."""
        self.description = description
        self.grounder.reset_session(self.session)
        self.last_result = None
        self._state = TargetState.null()

    def refresh(self, frame: np.ndarray | None, truth: FrameTruth | None = None) -> np.ndarray:
        """Ground ``frame`` (HxWx3 uint8 RGB); ``truth`` is ignored by design (always None here)."""
        if frame is None:
            return self.tick()
        result = self.grounder.ground(frame, self.description, session=self.session)
        self.last_result = result
        self._state = TargetState.from_vector(result.z_t)
        return self._state.to_vector()

    def tick(self) -> np.ndarray:
        """Between refreshes: the cached z_t aged by one control step (null once too old)."""
        self._state = age_state(self._state, 1, self.max_age_steps)
        return self._state.to_vector()


class OracleSource:
    """Oracle PPO's privileged source: z_t from the instructed target's ground-truth box.

    The confidence slot comes from the same ``build_target_state`` with the visible fraction standing in
    for both the detector score and the similarity; the cache ages exactly as the grounder's does.

    ``frame_size`` is None: the environment renders no pixels for it and hands over the camera's
    ``truth_only`` projection (boxes are normalised by the image size, so the resolution drops out).

    Args:
        grounding: Supplies alpha, beta, ``max_age_steps`` and ``steps_per_refresh`` (defaults if None).
    """

    privileged = True
    frame_size: tuple[int, int] | None = None

    def __init__(self, grounding: GroundingConfig | None = None) -> None:
        from grounding_service.config import GroundingConfig

        self.config = grounding or GroundingConfig()
        self.max_age_steps = int(self.config.max_age_steps)
        self._cache = TargetStateCache(self.max_age_steps, int(self.config.steps_per_refresh))
        self._state = TargetState.null()

    def reset(self, description: str, seed: int) -> None:
        """New episode: clear the cache (the description is not needed: truth names the target)."""
        self._cache.reset()
        self._state = TargetState.null()

    def observe(self, truth: FrameTruth | None) -> TargetState | None:
        """The fresh z_t observation of the target in ``truth``, or None when it is not (enough) visible."""
        if truth is None:
            return None
        target = truth.get(truth.target_id)
        if target is None or target.box is None or target.visible_fraction < ORACLE_MIN_VISIBLE_FRACTION:
            return None
        visible = float(target.visible_fraction)
        thresholds = self.config.thresholds
        return build_target_state(
            target.box, (truth.width, truth.height), visible, visible, thresholds.alpha, thresholds.beta
        )

    def refresh(self, frame: np.ndarray | None, truth: FrameTruth | None) -> np.ndarray:
        """A refresh step: observe the target in ``truth`` and update the cache."""
        self._state = self._cache.observe(self.observe(truth))
        return self._state.to_vector()

    def tick(self) -> np.ndarray:
        """Between refreshes: the cached z_t aged by one control step."""
        self._state = age_state(self._state, 1, self.max_age_steps)
        return self._state.to_vector()


def make_source(
    method: str, grounding: GroundingConfig | None = None, grounder: Grounder | Any = None
) -> GroundedSource | OracleSource | None:
    """The target-state source of ``method`` (None for No-Target and Vision-Only).

    Args:
        method: One of ``control_client.methods.METHODS``.
        grounding: Grounding configuration (lite backend by default) used to build a grounder for SGNav
            when ``grounder`` is None, and the Oracle's cache and confidence constants.
        grounder: An existing grounder to share (models load once per process).
    """
    spec = spec_for(method)
    if spec.source == "grounded":
        if grounder is None:
            from grounding_service.pipeline import Grounder

            grounder = Grounder(grounding)
        return GroundedSource(grounder)
    if spec.source == "oracle":
        return OracleSource(grounding)
    return None
