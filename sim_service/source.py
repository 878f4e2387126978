"""The pluggable target-state source the environment consults (paper section 3.2.5).

The environment never builds z_t itself. Each control step it asks its source for z_t:
on refresh steps (every ``refresh_interval`` steps, step 0 included) it calls ``refresh`` with
the rendered frame, otherwise ``tick`` so the source can age its cache. Only a source with
``privileged = True`` (the Oracle baseline) ever receives the frame's ground truth, and of it the
instructed target's entry alone unless the env also puts the truth in ``info`` (``truth_in_info``);
every other source gets ``truth=None``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from sim_service.truth import FrameTruth


@runtime_checkable
class TargetStateSource(Protocol):
    """Produces the 8-dim z_t for the policy (see ``services.contract.Z_FIELDS``)."""

    #: True only for the Oracle: it receives ground truth on refresh steps.
    privileged: bool
    #: (width, height) of the frame the source needs on refresh steps; None: no frame rendered.
    frame_size: tuple[int, int] | None

    def reset(self, description: str, seed: int) -> None:
        """Start an episode whose instructed target is ``description``; clear any cache."""

    def refresh(self, frame: np.ndarray | None, truth: FrameTruth | None) -> np.ndarray:
        """A refresh step: ground ``frame`` (HxWx3 uint8 RGB) and return z_t (float32, shape (8,))."""

    def tick(self) -> np.ndarray:
        """A step between refreshes: return the cached z_t, aged by one control step."""
