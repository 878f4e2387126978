"""Reward of the harbour environment (paper section 3.3.2).

Target progress and image-plane alignment are rewarded; collision, unsafe proximity, excessive
approach and time are penalised; reaching the instructed target's stand-off region earns a bonus,
reaching another candidate's costs a penalty. The reward is the simulator's and may use ground
truth (distances, bearings); the policy's observation never does.

Per step ``t`` with ``d_t`` the distance (m) from the hull centre to the instructed target's
stand-off region (0 inside it)::

    r_t = progress_per_m * (d_{t-1} - d_t)                          potential-based, gamma = 1
        + alignment_weight * (cos(bearing error) - 1) / 2           in [-w, 0]
        - proximity_weight * max(0, 1 - clearance / proximity_margin_m)
        - approach_weight * max(0, surge - allowed(d_t)) / max_speed
        - time_penalty
        + terminal term (success_bonus, -collision_penalty, -wrong_target_penalty,
                         -out_of_bounds_penalty; 0 on timeout)

``clearance`` is the true distance from the hull centre to the nearest obstacle outline other
than the instructed target (objects, structures, water edge), so the mandatory approach to the
target is never penalised as unsafe. With ``proximity_to_standoff`` another candidate's clearance is
measured to the edge of its stand-off region instead of its outline: entering that region ends the
episode as ``wrong_target``, so the penalty warns before it as it warns before a collision (a 4 m
patrol-boat region lies beyond the default 3 m margin, which then never warns).

``allowed(d)`` rises linearly from ``approach_min_speed_mps`` at the stand-off boundary to the full
speed at ``approach_zone_m``. The alignment term is never
positive, so loitering while facing the target earns nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from pydantic import BaseModel, ConfigDict, Field

#: Episode outcomes, shared by the environment, the service and evaluation.
OUTCOMES: tuple[str, ...] = ("success", "collision", "wrong_target", "out_of_bounds", "timeout")


class RewardConfig(BaseModel):
    """Reward weights; see the module docstring for the formula.

    Attributes:
        progress_per_m: Reward per metre of approach to the stand-off region.
        alignment_weight: Largest per-step penalty for facing away from the target (target behind).
        proximity_margin_m: Clearance from the hull centre below which proximity is penalised (m).
        proximity_weight: Per-step penalty at zero clearance (linear in the margin's shortfall).
        proximity_to_standoff: Measure another candidate's clearance to its stand-off region's edge.
        approach_zone_m: Distance to the stand-off region within which speed is limited (m).
        approach_min_speed_mps: Speed still allowed at the stand-off boundary (m/s).
        approach_weight: Per-step penalty per unit of excess speed / max speed.
        time_penalty: Per-step cost of time.
        success_bonus: Reward for entering the instructed target's stand-off region.
        collision_penalty: Cost of touching any footprint or structure.
        wrong_target_penalty: Cost of entering another candidate's stand-off region.
        out_of_bounds_penalty: Cost of leaving the water bounds.
    """

    model_config = ConfigDict(extra="forbid")

    progress_per_m: float = Field(1.0, ge=0)
    alignment_weight: float = Field(0.02, ge=0)
    proximity_margin_m: float = Field(3.0, gt=0)
    proximity_weight: float = Field(0.1, ge=0)
    proximity_to_standoff: bool = False
    approach_zone_m: float = Field(8.0, gt=0)
    approach_min_speed_mps: float = Field(0.8, ge=0)
    approach_weight: float = Field(0.1, ge=0)
    time_penalty: float = Field(0.01, ge=0)
    success_bonus: float = Field(10.0, ge=0)
    collision_penalty: float = Field(10.0, ge=0)
    wrong_target_penalty: float = Field(10.0, ge=0)
    out_of_bounds_penalty: float = Field(10.0, ge=0)


@dataclass
class RewardTerms:
    """The parts of one step's reward (their sum is the reward)."""

    progress: float = 0.0
    alignment: float = 0.0
    proximity: float = 0.0
    approach: float = 0.0
    time: float = 0.0
    terminal: float = 0.0

    @property
    def total(self) -> float:
        return self.progress + self.alignment + self.proximity + self.approach + self.time + self.terminal

    def as_dict(self) -> dict[str, float]:
        return {f: getattr(self, f) for f in _TERM_FIELDS}


_TERM_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(RewardTerms))


def step_reward(
    config: RewardConfig,
    *,
    previous_distance_m: float,
    distance_m: float,
    bearing_error_rad: float,
    clearance_m: float,
    surge_mps: float,
    max_speed_mps: float,
    outcome: str | None,
) -> RewardTerms:
    """The reward terms of one step.

    Args:
        config: Weights.
        previous_distance_m: Distance to the stand-off region before the step (m).
        distance_m: Distance to the stand-off region after the step (m).
        bearing_error_rad: Target bearing relative to the heading (radians, any wrap).
        clearance_m: Distance to the nearest obstacle other than the target (m).
        surge_mps: Forward speed after the step (m/s).
        max_speed_mps: The vessel's top speed (m/s), to normalise excess speed.
        outcome: The episode outcome if this step ends it (one of ``OUTCOMES``), else None.
    """
    c = config
    terms = RewardTerms(
        progress=c.progress_per_m * (previous_distance_m - distance_m),
        alignment=c.alignment_weight * (math.cos(bearing_error_rad) - 1.0) / 2.0,
        time=-c.time_penalty,
    )
    if clearance_m < c.proximity_margin_m:
        terms.proximity = -c.proximity_weight * (1.0 - max(clearance_m, 0.0) / c.proximity_margin_m)
    if distance_m < c.approach_zone_m:
        allowed = c.approach_min_speed_mps + (max_speed_mps - c.approach_min_speed_mps) * (
            distance_m / c.approach_zone_m
        )
        excess = max(0.0, surge_mps - allowed)
        terms.approach = -c.approach_weight * excess / max_speed_mps
    if outcome == "success":
        terms.terminal = c.success_bonus
    elif outcome == "collision":
        terms.terminal = -c.collision_penalty
    elif outcome == "wrong_target":
        terms.terminal = -c.wrong_target_penalty
    elif outcome == "out_of_bounds":
        terms.terminal = -c.out_of_bounds_penalty
    return terms
