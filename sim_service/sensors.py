"""The ASV's own sensing: motion state and a short-range obstacle sensor (``o_env``).

``o_env`` layout (float32, ``O_ENV_DIM`` = 5 + ``N_BEAMS`` = 20 values)::

    0  surge / max_speed                   [-1, 1]
    1  sway / SWAY_SCALE_MPS               [-1, 1] (clipped)
    2  yaw rate / max_yaw_rate             [-1, 1]
    3  previous delta                      [-1, 1]
    4  previous v_cmd                      [-1, 1]
    5.. range of beam i / max_range        [0, 1], 1 = nothing within range

The beams are spread evenly over the forward sector (``sector_deg``, default 180 deg, from
starboard to port, beam ``N_BEAMS // 2`` straight ahead) and hit every obstacle footprint,
structure and the water boundary alike, so they never tell which object is the instructed target.
A beam may cast ``rays_per_beam`` rays over its share of the sector and report the nearest hit, as
a laser scan is min-pooled into sectors: with single rays 12.9 deg apart, a 1.2 m buoy 20 m off can
lie between two beams and go unseen until close.

Geometry is held as one array of line segments (east-north metres) per episode; moving traffic
is re-sampled each step. Distances and ray hits are numpy-vectorised over all segments.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry.base import BaseGeometry

#: Number of range beams (fixed: it sets the policy's input size).
N_BEAMS = 15
#: Motion part of o_env: surge, sway, yaw rate, previous delta, previous v_cmd.
O_ENV_MOTION_FIELDS: tuple[str, ...] = ("surge", "sway", "yaw_rate", "prev_delta", "prev_v_cmd")
O_ENV_DIM = len(O_ENV_MOTION_FIELDS) + N_BEAMS
#: Sway speed that maps to 1.0 in o_env (m/s).
SWAY_SCALE_MPS = 1.0
#: Static footprints are simplified to this tolerance (m) before sensing: beams need no finer detail.
SIMPLIFY_TOLERANCE_M = 0.02

OwnerKind = Literal["object", "structure", "water"]


class SensorConfig(BaseModel):
    """Range-beam geometry."""

    model_config = ConfigDict(extra="forbid")

    sector_deg: float = Field(180.0, gt=0, le=360, description="Angular span of the beams (deg)")
    max_range_m: float = Field(40.0, gt=0, le=500, description="Beam range; 1.0 in o_env (m)")
    rays_per_beam: int = Field(
        1,
        ge=1,
        le=16,
        description="Rays cast across each beam's share of the sector; the beam reports the nearest hit",
    )


def beam_angles(config: SensorConfig) -> np.ndarray:
    """Beam directions relative to the heading (radians, positive to port), starboard first."""
    half = math.radians(config.sector_deg) / 2.0
    if config.sector_deg >= 360.0:
        return np.linspace(-math.pi, math.pi, N_BEAMS, endpoint=False)
    return np.linspace(-half, half, N_BEAMS)


def ray_angles(config: SensorConfig) -> np.ndarray:
    """Directions of every ray cast (radians, positive to port), ``rays_per_beam`` per beam, beam-major.

    One ray a beam is the beam itself. With more, a beam's rays spread evenly over its share of the
    sector (the beam spacing, centred on the beam), so an object narrower than the gap between two
    beams still shows in the beam whose share it lies in. An odd count keeps a ray along the beam, so
    a beam never reports farther than its single ray would.
    """
    beams = beam_angles(config)
    rays = config.rays_per_beam
    if rays == 1:
        return beams
    spacing = float(beams[1] - beams[0])
    offsets = spacing * ((np.arange(rays) + 0.5) / rays - 0.5)
    return (beams[:, None] + offsets[None, :]).ravel()


def geometry_segments(geometry: BaseGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (M x 2 each, metres) of every edge of a polygon or line geometry."""
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    for part in getattr(geometry, "geoms", [geometry]):
        if part.geom_type == "Polygon":
            lines = [part.exterior, *part.interiors]
        else:
            lines = [part]
        for line in lines:
            coords = np.asarray(line.coords, dtype=np.float64)[:, :2]
            if len(coords) >= 2:
                starts.append(coords[:-1])
                ends.append(coords[1:])
    if not starts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(starts), np.concatenate(ends)


def _next_vertices(ring: np.ndarray) -> np.ndarray:
    """Each vertex's successor on a closed ring (``np.roll(ring, -1, axis=0)``, without its overhead)."""
    return np.concatenate((ring[1:], ring[:1]))


@dataclass(frozen=True)
class Owner:
    """One thing the sensor can hit: a scene object, a structure or the water boundary."""

    id: str
    kind: OwnerKind


@dataclass
class Probe:
    """What the sensor sees from one pose."""

    #: Range of each beam (metres, ``max_range`` when nothing is hit).
    ranges_m: np.ndarray
    #: Distance from the hull centre to each owner's outline (metres), in ``ObstacleField.owners`` order.
    clearance_m: np.ndarray
    #: Whether the hull centre lies inside the water bounds.
    in_water: bool


class ObstacleField:
    """All obstacle outlines of one episode as segments, with moving traffic re-sampled per step.

    Args:
        static: ``(owner, geometry)`` pairs that do not move (footprints, structures).
        water: the water-bounds polygon; its outline is seen by the beams, leaving it is out of bounds.
        moving: ``(owner, footprint_at)`` pairs, ``footprint_at(t)`` giving the footprint at time t (s),
            as a geometry or as its vertices (N x 2 array, implicitly closed).
        config: beam geometry.
    """

    def __init__(
        self,
        static: Sequence[tuple[Owner, BaseGeometry]],
        water: BaseGeometry,
        moving: Sequence[tuple[Owner, Callable[[float], BaseGeometry | np.ndarray]]] = (),
        config: SensorConfig | None = None,
    ) -> None:
        self.config = config or SensorConfig()
        self.water = water
        shapely.prepare(self.water)
        self._moving = list(moving)
        self.owners: list[Owner] = [owner for owner, _ in static] + [Owner("water", "water")]
        self.owners += [owner for owner, _ in self._moving]
        self._index = {owner.id: i for i, owner in enumerate(self.owners)}
        parts = [geometry_segments(geom.simplify(SIMPLIFY_TOLERANCE_M)) for _, geom in static]
        parts.append(geometry_segments(water.exterior if water.geom_type == "Polygon" else water))
        static_a = np.concatenate([a for a, _ in parts])
        self._static_a = static_a
        self._static_ab = np.concatenate([b for _, b in parts]) - static_a
        self._static_owner = np.concatenate(
            [np.full(len(a), i, dtype=np.intp) for i, (a, _) in enumerate(parts)]
        )
        self._angles = ray_angles(self.config)
        self._obstacle_mask = np.array([o.kind != "water" for o in self.owners])
        self._time: float | None = None
        self.update(0.0)

    def index(self, owner_id: str) -> int:
        """Position of ``owner_id`` in :attr:`owners` (KeyError if unknown)."""
        return self._index[owner_id]

    @property
    def obstacle_mask(self) -> np.ndarray:
        """Boolean mask over :attr:`owners`: True for objects and structures, False for water."""
        return self._obstacle_mask

    def update(self, t: float) -> None:
        """Move the traffic footprints to time ``t`` (seconds)."""
        if self._time == t:
            return
        self._time = t
        shapes = [footprint_at(t) for _, footprint_at in self._moving]
        if hasattr(self, "_ax") and self._write_moving(shapes):
            return
        # Moving owners come last in ``owners``, so appending keeps segments grouped by owner.
        a_parts, ab_parts, o_parts = [self._static_a], [self._static_ab], [self._static_owner]
        first = len(self.owners) - len(self._moving)
        for k, shape in enumerate(shapes):
            if isinstance(shape, np.ndarray):  # closed ring of vertices (N x 2), no shapely needed
                a, b = shape, _next_vertices(shape)
            else:
                a, b = geometry_segments(shape)
            a_parts.append(a)
            ab_parts.append(b - a)
            o_parts.append(np.full(len(a), first + k, dtype=np.intp))
        a, ab = np.concatenate(a_parts), np.concatenate(ab_parts)
        self._owner = owner = np.concatenate(o_parts)
        self._ax, self._ay = a[:, 0].copy(), a[:, 1].copy()
        self._ex, self._ey = ab[:, 0].copy(), ab[:, 1].copy()
        self._inv_len2 = 1.0 / np.maximum(self._ex * self._ex + self._ey * self._ey, 1e-12)
        self._moving_start = len(self._static_a)
        self._moving_counts = [len(a) for a in a_parts[1:]]
        starts = np.searchsorted(self._owner, np.arange(len(self.owners)))
        counts = np.diff(np.append(starts, len(owner)))
        # reduceat needs valid indices; owners without segments get an infinite clearance below.
        self._starts = np.minimum(starts, max(len(owner) - 1, 0))
        self._empty = counts == 0

    def _write_moving(self, shapes: list[BaseGeometry | np.ndarray]) -> bool:
        """Overwrite the traffic segments in place when every footprint is a vertex ring of the same
        length as before (the usual case: a rigid hull moving along its route). False: rebuild."""
        if not all(
            isinstance(shape, np.ndarray) and len(shape) == count
            for shape, count in zip(shapes, self._moving_counts, strict=True)
        ):
            return False
        if not shapes:
            return True
        start = self._moving_start
        ring = np.concatenate(shapes)
        # The segment after each vertex ends at the next vertex of its own ring (np.roll per ring).
        following = np.concatenate([_next_vertices(shape) for shape in shapes])
        edge = following - ring
        self._ax[start:], self._ay[start:] = ring[:, 0], ring[:, 1]
        self._ex[start:], self._ey[start:] = edge[:, 0], edge[:, 1]
        ex, ey = self._ex[start:], self._ey[start:]
        self._inv_len2[start:] = 1.0 / np.maximum(ex * ex + ey * ey, 1e-12)
        return True

    def probe(self, east: float, north: float, heading: float) -> Probe:
        """Beam ranges and per-owner clearances from the hull centre at ``(east, north)``, ``heading`` rad."""
        max_range = self.config.max_range_m
        # Segment starts relative to the hull; 1-D x/y arrays are faster than M x 2 ones.
        ax, ay = self._ax - east, self._ay - north
        ex, ey = self._ex, self._ey
        t = -(ax * ex + ay * ey) * self._inv_len2
        np.clip(t, 0.0, 1.0, out=t)
        cx, cy = ax + t * ex, ay + t * ey
        dist2 = cx * cx + cy * cy
        if len(dist2):
            clearance = np.sqrt(np.minimum.reduceat(dist2, self._starts))
        else:
            clearance = np.full(len(self.owners), np.inf)
        clearance[self._empty] = np.inf
        near = np.flatnonzero(dist2 < max_range * max_range)
        ranges = np.full(N_BEAMS, max_range)
        if len(near):
            ax, ay, ex, ey = ax[near], ay[near], ex[near], ey[near]
            angles = heading + self._angles
            dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]  # B x 1
            # Ray s*d meets segment a + w*e where s = (a x e)/(d x e), w = (a x d)/(d x e).
            denom = dx * ey - dy * ex  # B x m
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / denom
                s = (ax * ey - ay * ex) * inv
                w = (ax * dy - ay * dx) * inv
            hit = (s >= 0.0) & (w >= 0.0) & (w <= 1.0) & np.isfinite(inv)
            ranges = np.where(hit, s, max_range).min(axis=1)
            ranges = np.minimum(ranges.reshape(N_BEAMS, -1).min(axis=1), max_range)
        in_water = bool(shapely.contains_xy(self.water, east, north))
        return Probe(ranges_m=ranges, clearance_m=clearance, in_water=in_water)


def build_o_env(
    surge_mps: float,
    sway_mps: float,
    yaw_rate_rps: float,
    previous_action: Sequence[float],
    ranges_m: np.ndarray,
    max_speed_mps: float,
    max_yaw_rate_rps: float,
    max_range_m: float,
) -> np.ndarray:
    """The normalised o_env vector (float32, ``O_ENV_DIM``) in the layout of the module docstring."""
    out = np.empty(O_ENV_DIM, dtype=np.float32)
    out[0] = surge_mps / max_speed_mps
    out[1] = sway_mps / SWAY_SCALE_MPS
    out[2] = yaw_rate_rps / max_yaw_rate_rps
    out[3] = previous_action[0]
    out[4] = previous_action[1]
    out[5:] = ranges_m / max_range_m
    np.clip(out[:5], -1.0, 1.0, out=out[:5])
    np.clip(out[5:], 0.0, 1.0, out=out[5:])
    return out


def o_env_bounds() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of o_env (float32), for the observation space."""
    low = np.concatenate([-np.ones(len(O_ENV_MOTION_FIELDS)), np.zeros(N_BEAMS)]).astype(np.float32)
    return low, np.ones(O_ENV_DIM, dtype=np.float32)
