"""A hand-written steering policy with the PPO policies' ``predict`` interface.

It turns toward the grounded box centre in z_t and slows as the box grows; with no target it turns
slowly to search. It is not one of the paper's methods: it exercises the evaluation pipeline (real
environment, real grounding) where trained checkpoints are not at hand, e.g. in tests.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from services.target_state import Z_DIM, TargetState

#: Yaw command per unit of horizontal image offset of the box centre (offset in [-0.5, 0.5]).
STEER_GAIN = 2.5
#: Forward command while the target is seen, and while searching.
CRUISE = 0.7
SEARCH_SPEED = 0.3
#: Yaw command while searching (positive: to port).
SEARCH_TURN = 0.35


class ScriptedPolicy:
    """Deterministic steering on z_t; ``predict`` returns ``(action [delta, v_cmd], None)``."""

    def __init__(self, method: str = "sgnav", seed: int = 0) -> None:
        self.method = method
        self.seed = seed

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        if isinstance(observation, dict):  # image observation: no z_t, search only
            state = TargetState.null()
        else:
            state = TargetState.from_vector(np.asarray(observation, dtype=np.float32)[-Z_DIM:])
        if state.is_valid:
            # box right of centre: turn starboard
            delta = float(np.clip(-STEER_GAIN * (state.x - 0.5), -1.0, 1.0))
            speed = CRUISE * (1.0 - min(0.6, 4.0 * state.rho))
            return np.array([delta, speed], dtype=np.float32), None
        return np.array([SEARCH_TURN, SEARCH_SPEED], dtype=np.float32), None


def load(method: str, seed: int, checkpoint_dir: Path | None = None) -> ScriptedPolicy:
    """Policy factory with the signature of ``control_client.policies.load_policy``."""
    return ScriptedPolicy(method, seed)
