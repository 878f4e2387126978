"""A range-based speed governor beneath the policy (``env.governor``, off by default).

ASV autonomy stacks keep a guard zone ahead of the bow: whatever speed the planner asks for, forward
speed is capped so the boat can still turn or stop short of what its range sensor sees ahead. At full
speed this hull needs several metres to turn clear of a buoy (a 7 m turn radius at 20 deg/s and a
0.7 s yaw lag), more than a policy that turns at the last moment leaves itself.

The cap rises linearly with the nearest range among the bow beams (those within ``sector_deg / 2`` of
the heading): ``min_speed_mps`` at ``stop_range_m`` and nearer, then ``1 / headway_s`` m/s more for
every metre beyond, up to the top speed. Only forward commands are reduced; steering and astern
commands pass unchanged. It reads the beams (the vehicle's own sensor), never the ground truth, and
the instructed target counts as an obstacle like any other, so ``stop_range_m`` must lie inside every
stand-off region (3 m and more) for the approach to end.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class GovernorConfig(BaseModel):
    """Guard-zone speed cap from the bow beams."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = False
    sector_deg: float = Field(40.0, gt=0, le=360, description="Beams within +- half this of the bow count")
    stop_range_m: float = Field(
        2.0, ge=0, description="Bow-beam range (from the hull centre) at and below which the cap is min_speed"
    )
    headway_s: float = Field(2.0, gt=0, description="Each metre beyond stop_range adds 1/headway m/s")
    min_speed_mps: float = Field(0.3, ge=0, description="Forward speed always allowed (m/s)")


def bow_beams(angles_rad: np.ndarray, config: GovernorConfig) -> np.ndarray:
    """Indices of the beams whose direction lies within ``sector_deg / 2`` of the bow."""
    half = math.radians(config.sector_deg) / 2.0
    return np.flatnonzero(np.abs(angles_rad) <= half + 1e-9)


def speed_cap_mps(bow_ranges_m: np.ndarray, config: GovernorConfig, max_speed_mps: float) -> float:
    """The forward speed allowed with the bow beams at ``bow_ranges_m`` (m/s)."""
    if bow_ranges_m.size == 0:
        return max_speed_mps
    nearest = float(bow_ranges_m.min())
    cap = config.min_speed_mps + max(0.0, nearest - config.stop_range_m) / config.headway_s
    return min(max_speed_mps, cap)


def govern_v_cmd(
    v_cmd: float, bow_ranges_m: np.ndarray, config: GovernorConfig, max_speed_mps: float
) -> float:
    """``v_cmd`` with its forward part limited to the cap (astern and slower commands unchanged)."""
    if v_cmd <= 0.0:
        return v_cmd
    return min(v_cmd, speed_cap_mps(bow_ranges_m, config, max_speed_mps) / max_speed_mps)
