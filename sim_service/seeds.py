"""Which episode seeds each use draws from: disjoint ranges, so nothing trained meets an evaluation scene.

A scene is a pure function of (task, layout, distractors, protocol, seed). Evaluation, validation
(training's quick evaluation), the blind ``tape`` baseline's construction and training (PPO
episodes and the lite model's renders) each own one range below; no seed lies in two. Training
never picks a seed itself outside :data:`TRAINING`: the env's own draw on ``reset()`` without a
seed comes from it, and so do the lite model's scenes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy only for the hint: light configs import this module
    import numpy as np

#: Evaluation episodes (``sgnav eval``): policy seed ``s``, episode ``i`` -> ``start + stride * s + i``.
EVALUATION = range(1_000_000, 2_000_000)
#: Validation episodes: training's quick evaluation (``training.ppo.quick_eval``).
VALIDATION = range(5_000_000, 6_000_000)
#: The nominal ``paper`` scenes the ``tape`` baseline is recorded and selected on.
TAPE = range(7_000_000, 7_100_000)
#: Everything trained: PPO training episodes and the lite model's rendered scenes.
TRAINING = range(100_000_000, 2**31 - 1)
#: Training run ``seed``'s first episodes start at ``TRAINING.start + TRAINING_RUN_STRIDE * seed``.
TRAINING_RUN_STRIDE = 1_000_000
#: Evaluation episodes per policy seed: seed ``s`` owns ``EVALUATION.start + EVALUATION_STRIDE * s`` on.
EVALUATION_STRIDE = 10_000
#: The largest policy seed whose evaluation episodes stay inside :data:`EVALUATION`.
MAX_EVALUATION_POLICY_SEED = len(EVALUATION) // EVALUATION_STRIDE - 1

RANGES: dict[str, range] = {
    "evaluation": EVALUATION,
    "validation": VALIDATION,
    "tape": TAPE,
    "training": TRAINING,
}


def draw_training_seed(rng: np.random.Generator) -> int:
    """A scene seed for training, uniform over :data:`TRAINING`."""
    return int(rng.integers(TRAINING.start, TRAINING.stop))


def training_run_start(run_seed: int) -> int:
    """The first episode seed of training run ``run_seed`` (its envs count up from here)."""
    start = TRAINING.start + TRAINING_RUN_STRIDE * int(run_seed)
    if not TRAINING.start <= start < TRAINING.stop - TRAINING_RUN_STRIDE:
        raise ValueError(f"training seed {run_seed} puts its episodes outside the training seed range")
    return start


def use_of(seed: int) -> str | None:
    """The use whose range holds ``seed`` (None: no range; such seeds are for ad-hoc runs)."""
    return next((name for name, span in RANGES.items() if seed in span), None)
