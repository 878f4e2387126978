"""3-DOF surge-sway-yaw dynamics of a small ASV as a first-order command-response model.

Frames and units: the world is east-north (metres); the heading ``psi`` is measured
counter-clockwise from east (radians, ENU yaw), so ``psi = pi/2`` faces north. The body frame is
x forward, y to port (left); surge ``u`` and sway ``v`` are m/s in that frame, yaw rate ``r`` is
rad/s, positive counter-clockwise (a turn to port).

The model stands in for Fossen's Otter USV (L 2.0 m, B 1.08 m, ~80 kg; see the project notes) under
an inner speed/yaw-rate autopilot, which is what a ``[yaw-rate, speed]`` command addresses:

* surge follows the speed command with a first-order lag (``speed_time_constant_s`` ~1.2 s);
* yaw rate follows its command with a lag (``yaw_rate_time_constant_s`` ~0.7 s), limited to
  ``|r| <= max_yaw_rate`` and ``|r| <= (|u| + pivot_speed) / min_turn_radius`` (a hull cannot turn
  tighter than its minimum radius; two propellers still let it pivot slowly at rest);
* sway is the side-slip of a turn, ``v -> -sway_slip_gain * u * r`` with its own lag;
* optional, seeded disturbances add to the ground velocity: a constant current and a wind drift
  with Ornstein-Uhlenbeck gusts.

Action scaling (``u_t = [delta, v_cmd]`` in [-1, 1]^2): ``r_cmd = delta * max_yaw_rate`` (positive
turns to port); ``u_cmd = v_cmd * max_speed`` for ``v_cmd >= 0`` and ``v_cmd * max_reverse_speed``
below zero (slow reverse, as the Otter's propellers give about half thrust astern). ``v_cmd = 0``
therefore means "stop", which is also what a stale command falls back to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.errors import InputError

#: The control step of the whole simulator (seconds): 10 Hz.
CONTROL_DT_S = 0.1
#: Actions may exceed [-1, 1] by this much (float32 round-off) before they are rejected.
ACTION_TOLERANCE = 1e-5


class VesselParams(BaseModel):
    """Physical limits and response of the ASV (Otter-like figures)."""

    model_config = ConfigDict(extra="forbid")

    length_m: float = Field(2.0, gt=0, description="Hull length (m)")
    beam_m: float = Field(1.08, gt=0, description="Hull beam (m)")
    collision_radius_m: float = Field(
        0.8, gt=0, description="Radius of the circle around the hull centre used for contact (m)"
    )
    max_speed_mps: float = Field(2.5, gt=0, description="Forward speed at v_cmd = +1 (m/s)")
    max_reverse_speed_mps: float = Field(
        0.5, ge=0, description="Astern speed at v_cmd = -1 (m/s); 0 gives a 0 floor"
    )
    max_yaw_rate_rps: float = Field(math.radians(20.0), gt=0, description="|r| limit (rad/s)")
    min_turn_radius_m: float = Field(3.0, gt=0, description="Tightest turn radius under way (m)")
    pivot_speed_mps: float = Field(
        0.3, ge=0, description="Speed equivalent that still allows a slow pivot at rest (m/s)"
    )
    speed_time_constant_s: float = Field(1.2, gt=0, description="Surge response lag (s)")
    yaw_rate_time_constant_s: float = Field(0.7, gt=0, description="Yaw-rate response lag (s)")
    sway_time_constant_s: float = Field(1.0, gt=0, description="Sway (side-slip) response lag (s)")
    sway_slip_gain: float = Field(
        0.3, ge=0, description="Steady side-slip per unit u*r (s): v_ss = -gain * u * r"
    )


class DisturbanceConfig(BaseModel):
    """Seeded environmental disturbance; all zero (off) by default."""

    model_config = ConfigDict(extra="forbid")

    current_max_mps: float = Field(0.0, ge=0, le=2.0, description="Current speed drawn in [min, max] (m/s)")
    wind_max_mps: float = Field(0.0, ge=0, le=30.0, description="Mean wind speed drawn in [min, max] (m/s)")
    current_min_mps: float = Field(0.0, ge=0, le=2.0, description="Least current speed (m/s)")
    wind_min_mps: float = Field(0.0, ge=0, le=30.0, description="Least mean wind speed (m/s)")
    wind_drift_coeff: float = Field(
        0.03, ge=0, le=0.2, description="Leeway drift speed per unit wind speed (dimensionless)"
    )
    gust_std_mps: float = Field(
        0.05, ge=0, description="Std of the OU gust drift at 10 m/s wind (m/s); scales with wind speed"
    )
    gust_time_constant_s: float = Field(5.0, gt=0, description="Correlation time of gusts (s)")

    @model_validator(mode="after")
    def _ordered(self) -> DisturbanceConfig:
        for name in ("current", "wind"):
            low, high = getattr(self, f"{name}_min_mps"), getattr(self, f"{name}_max_mps")
            if low > high:
                raise ValueError(f"{name}_min_mps {low} is above {name}_max_mps {high}")
        return self


class DynamicsConfig(BaseModel):
    """Vessel parameters, disturbance and the integration step."""

    model_config = ConfigDict(extra="forbid")

    vessel: VesselParams = Field(default_factory=VesselParams)
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    dt_s: float = Field(CONTROL_DT_S, gt=0, le=1.0, description="Control step (s)")


@dataclass
class ASVState:
    """Pose (east, north in metres; heading in radians, ENU) and body velocities."""

    east_m: float = 0.0
    north_m: float = 0.0
    heading_rad: float = 0.0
    surge_mps: float = 0.0
    sway_mps: float = 0.0
    yaw_rate_rps: float = 0.0
    time_s: float = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.east_m, self.north_m, self.heading_rad)


def validate_action(action: object) -> tuple[float, float]:
    """``[delta, v_cmd]`` as two floats, or ``InputError`` naming the bad value.

    NaN, inf and values outside [-1, 1] are rejected, never clipped: a controller that emits them is
    broken and must be told.
    """
    try:
        values = np.asarray(action, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"action {action!r} is not numeric: expected [delta, v_cmd] in [-1, 1]") from None
    if values.shape != (2,):
        raise InputError(f"action has {values.size} values {values.tolist()}: expected [delta, v_cmd]")
    for name, value in zip(("delta", "v_cmd"), values, strict=True):
        if not math.isfinite(value):
            raise InputError(f"action {name} = {value}: must be a finite number in [-1, 1]")
        if abs(value) > 1.0 + ACTION_TOLERANCE:
            raise InputError(f"action {name} = {value}: out of range [-1, 1]")
    delta, v_cmd = float(values[0]), float(values[1])
    return max(-1.0, min(1.0, delta)), max(-1.0, min(1.0, v_cmd))


def wrap_angle(angle: float) -> float:
    """Angle wrapped to [-pi, pi) (radians)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class ASVDynamics:
    """Integrates the ASV one control step at a time (exact first-order discretisation)."""

    def __init__(self, config: DynamicsConfig | None = None) -> None:
        self.config = config or DynamicsConfig()
        p = self.config.vessel
        dt = self.config.dt_s
        self._a_u = 1.0 - math.exp(-dt / p.speed_time_constant_s)
        self._a_r = 1.0 - math.exp(-dt / p.yaw_rate_time_constant_s)
        self._a_v = 1.0 - math.exp(-dt / p.sway_time_constant_s)
        self.state = ASVState()
        self._current = (0.0, 0.0)
        self._wind_drift = (0.0, 0.0)
        self._wind_speed = 0.0
        self._gust = np.zeros(2)
        self._rng = np.random.default_rng(0)
        self._disturbance = self.config.disturbance

    def reset(
        self, pose: tuple[float, float, float], seed: int = 0, disturbance: DisturbanceConfig | None = None
    ) -> ASVState:
        """Place the ASV at rest at ``pose`` (east m, north m, heading rad) and draw the disturbance.

        ``disturbance`` replaces the configured one for this episode (the randomised protocol's
        scenes carry their own); either is drawn from ``seed``.
        """
        self.state = ASVState(float(pose[0]), float(pose[1]), wrap_angle(float(pose[2])))
        self._rng = np.random.default_rng(seed)
        self._disturbance = d = disturbance or self.config.disturbance
        self._current = self._draw_vector(d.current_min_mps, d.current_max_mps)
        wind = self._draw_vector(d.wind_min_mps, d.wind_max_mps)
        self._wind_speed = math.hypot(*wind)
        self._wind_drift = (wind[0] * d.wind_drift_coeff, wind[1] * d.wind_drift_coeff)
        self._gust = np.zeros(2)
        return self.state

    def _draw_vector(self, min_speed: float, max_speed: float) -> tuple[float, float]:
        # Always consume the same draws, so enabling one disturbance never shifts another's stream.
        speed, direction = self._rng.uniform(0.0, 1.0), self._rng.uniform(-math.pi, math.pi)
        if min_speed > 0.0:
            magnitude = min_speed + (max_speed - min_speed) * speed
            return (magnitude * math.cos(direction), magnitude * math.sin(direction))
        return (max_speed * speed * math.cos(direction), max_speed * speed * math.sin(direction))

    def commands(self, delta: float, v_cmd: float) -> tuple[float, float]:
        """Scaled commands (yaw rate rad/s, surge m/s) for a validated normalised action."""
        p = self.config.vessel
        u_cmd = v_cmd * (p.max_speed_mps if v_cmd >= 0.0 else p.max_reverse_speed_mps)
        return delta * p.max_yaw_rate_rps, u_cmd

    def step(self, action: object, dt: float | None = None) -> ASVState:
        """Advance one step with ``action = [delta, v_cmd]``; raises ``InputError`` on a bad action.

        ``dt`` defaults to the configured control step; the lag gains are recomputed only when a
        different step is asked for.
        """
        delta, v_cmd = validate_action(action)
        return self.step_validated(delta, v_cmd, dt)

    def step_validated(self, delta: float, v_cmd: float, dt: float | None = None) -> ASVState:
        """:meth:`step` for an action already checked by :func:`validate_action`."""
        p = self.config.vessel
        step_dt = self.config.dt_s if dt is None else float(dt)
        if step_dt == self.config.dt_s:
            a_u, a_r, a_v = self._a_u, self._a_r, self._a_v
        else:
            if not (math.isfinite(step_dt) and step_dt > 0):
                raise InputError(f"dt = {dt}: must be a positive number of seconds")
            a_u = 1.0 - math.exp(-step_dt / p.speed_time_constant_s)
            a_r = 1.0 - math.exp(-step_dt / p.yaw_rate_time_constant_s)
            a_v = 1.0 - math.exp(-step_dt / p.sway_time_constant_s)
        r_cmd, u_cmd = self.commands(delta, v_cmd)
        s = self.state
        u = s.surge_mps + (u_cmd - s.surge_mps) * a_u
        r_cap = min(p.max_yaw_rate_rps, (abs(u) + p.pivot_speed_mps) / p.min_turn_radius_m)
        r_target = max(-r_cap, min(r_cap, r_cmd))
        r = s.yaw_rate_rps + (r_target - s.yaw_rate_rps) * a_r
        r = max(-r_cap, min(r_cap, r))
        v = s.sway_mps + (-p.sway_slip_gain * u * r - s.sway_mps) * a_v
        # Kinematics at the mid-step heading (second order in dt).
        psi_mid = s.heading_rad + 0.5 * r * step_dt
        c, sn = math.cos(psi_mid), math.sin(psi_mid)
        ve = u * c - v * sn + self._current[0] + self._wind_drift[0]
        vn = u * sn + v * c + self._current[1] + self._wind_drift[1]
        d = self._disturbance
        if d.wind_max_mps > 0.0 and d.gust_std_mps > 0.0:
            # Ornstein-Uhlenbeck gust drift, exact discretisation.
            k = math.exp(-step_dt / d.gust_time_constant_s)
            scale = d.gust_std_mps * self._wind_speed / 10.0
            self._gust = self._gust * k + self._rng.normal(0.0, scale * math.sqrt(1 - k * k), 2)
            ve += float(self._gust[0])
            vn += float(self._gust[1])
        self.state = ASVState(
            east_m=s.east_m + ve * step_dt,
            north_m=s.north_m + vn * step_dt,
            heading_rad=wrap_angle(s.heading_rad + r * step_dt),
            surge_mps=u,
            sway_mps=v,
            yaw_rate_rps=r,
            time_s=s.time_s + step_dt,
        )
        return self.state

    @property
    def current_mps(self) -> tuple[float, float]:
        """This episode's current over ground (east, north m/s)."""
        return self._current

    @property
    def wind_drift_mps(self) -> tuple[float, float]:
        """This episode's mean wind drift over ground (east, north m/s), gusts excluded."""
        return self._wind_drift

    @property
    def disturbance_velocity(self) -> tuple[float, float]:
        """Mean current plus wind drift over ground (east, north m/s), gusts excluded."""
        return (self._current[0] + self._wind_drift[0], self._current[1] + self._wind_drift[1])
