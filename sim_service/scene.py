"""The scene model: objects, structures, conditions and one episode's ``Scene``, with the seeded
helpers every scene protocol builds from (``sim_service.world`` builds the ``paper`` protocol and
dispatches, ``sim_service.randomised`` builds the ``randomised`` one; both re-use these).

Conventions (used by every simulator module):
    * Positions are ``(east, north)`` in metres in the harbour frame.
    * Headings are radians counter-clockwise from east (ENU yaw): 0 = east, pi/2 = north.
    * A pose is ``(east_m, north_m, heading_rad)``.
"""

from __future__ import annotations

import math
import zlib
from functools import cached_property
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from services.errors import ConfigError
from sim_service.dynamics import DisturbanceConfig
from sim_service.world_data import (
    ROUND_CATEGORIES,
    DistractorSpec,
    LayoutFile,
    ObjectSpec,
    WorldFiles,
)

Pose = tuple[float, float, float]
Point = tuple[float, float]
#: Vertices of the circle approximating a round object's footprint.
ROUND_FOOTPRINT_VERTICES = 16


# --------------------------------------------------------------------------- geometry helpers
def hull_outline(category: str, length_m: float, beam_m: float) -> np.ndarray:
    """Waterline outline of a vessel in its body frame (x forward, y left), metres, shape (N, 2).

    Patrol boats have a long fine bow, tugs a blunt rounded bow, ships a short bow taper and a
    square stern. The renderer extrudes the same outline, so footprint and pixels agree.
    """
    half_l, half_b = length_m / 2, beam_m / 2
    taper = {"patrol_boat": 0.32, "tugboat": 0.22}.get(category, 0.16)  # bow length / length
    tip = {"tugboat": 0.45}.get(category, 0.0)  # bow tip half-width / half-beam
    shoulder = half_l - taper * length_m
    mid = shoulder + 0.55 * taper * length_m
    stern = -half_l
    pts = [
        (half_l, tip * half_b),
        (mid, 0.78 * half_b),
        (shoulder, half_b),
        (stern + 0.04 * length_m, half_b),
        (stern, 0.85 * half_b),
    ]
    right = [(x, -y) for x, y in reversed(pts)]
    outline = pts + right
    if tip == 0.0:
        outline = outline[:-1]  # one bow vertex, not two coincident ones
    return np.asarray(outline, dtype=float)


def circle_outline(diameter_m: float, vertices: int = ROUND_FOOTPRINT_VERTICES) -> np.ndarray:
    """Circle of ``diameter_m`` about the origin, shape (vertices, 2)."""
    angles = np.linspace(0.0, 2 * math.pi, vertices, endpoint=False)
    return 0.5 * diameter_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def wrap_heading(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- scene content
class SceneObject(BaseModel):
    """One object on the water (navigation aid or vessel).

    ``standoff_m``: the object's stand-off (success) region is every point whose horizontal
    distance to the object's footprint polygon is at most ``standoff_m`` metres; the ASV has
    entered it when its reference point (centre, east-north) is inside.
    """

    model_config = ConfigDict(frozen=True)

    id: str
    category: str
    colour: str
    size_m: float = Field(gt=0, description="largest horizontal extent (diameter / length), m")
    width_m: float = Field(gt=0, description="horizontal extent across the heading (beam), m")
    height_m: float = Field(gt=0, description="top of the highest part above the water, m")
    east_m: float
    north_m: float
    heading_rad: float = 0.0
    standoff_m: float = Field(gt=0)
    role: Literal["target_candidate", "distractor", "clutter", "traffic"]
    route: list[Point] | None = None
    speed_mps: float = 0.0
    #: Distance (m) along the closed route loop at t = 0.
    route_phase_m: float = 0.0

    @property
    def moving(self) -> bool:
        return bool(self.route) and self.speed_mps > 0

    @cached_property
    def _outline(self) -> np.ndarray:
        if self.category in ROUND_CATEGORIES:
            return circle_outline(self.size_m)
        return hull_outline(self.category, self.size_m, self.width_m)

    @cached_property
    def _route(self) -> tuple[np.ndarray, np.ndarray, float]:
        pts = np.asarray(list(self.route or []) + [self.route[0]], dtype=float)  # closed loop
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return pts, np.concatenate([[0.0], np.cumsum(seg)]), float(seg.sum())

    def pose(self, t: float = 0.0) -> Pose:
        """(east_m, north_m, heading_rad) at time ``t`` seconds; traffic runs its closed route."""
        if not self.moving:
            return (self.east_m, self.north_m, self.heading_rad)
        pts, cum, total = self._route
        s = (self.route_phase_m + self.speed_mps * t) % total
        i = int(np.searchsorted(cum, s, side="right") - 1)
        i = min(max(i, 0), len(pts) - 2)
        a, b = pts[i], pts[i + 1]
        frac = (s - cum[i]) / max(cum[i + 1] - cum[i], 1e-9)
        e, n = a + frac * (b - a)
        return (float(e), float(n), math.atan2(b[1] - a[1], b[0] - a[0]))

    def position(self, t: float = 0.0) -> Point:
        """(east_m, north_m) at time ``t`` seconds."""
        e, n, _ = self.pose(t)
        return (e, n)

    def outline_world(self, t: float = 0.0) -> np.ndarray:
        """Footprint vertices in east-north metres at time ``t``, shape (N, 2)."""
        e, n, psi = self.pose(t)
        c, s = math.cos(psi), math.sin(psi)
        local = self._outline
        return np.stack([e + c * local[:, 0] - s * local[:, 1], n + s * local[:, 0] + c * local[:, 1]], 1)

    def footprint(self, t: float = 0.0) -> Polygon:
        """Waterline footprint polygon (east-north metres) at time ``t`` seconds."""
        if not self.moving:
            return self._static_footprint
        return Polygon(self.outline_world(t))

    @cached_property
    def _static_footprint(self) -> Polygon:
        return Polygon(self.outline_world(0.0))

    def standoff_region(self, t: float = 0.0) -> BaseGeometry:
        """The success region: the footprint grown by ``standoff_m``."""
        return self.footprint(t).buffer(self.standoff_m)


class Structure(BaseModel):
    """A static port structure: a vertical-walled prism of ``height_m`` over ``polygon``."""

    model_config = ConfigDict(frozen=True)

    id: str
    kind: Literal["land", "quay", "dock", "pier", "berth", "breakwater"]
    polygon: list[Point]
    height_m: float
    colour: str

    @cached_property
    def geometry(self) -> Polygon:
        return Polygon(self.polygon)


class Appearance(BaseModel):
    """Per-episode visual conditions (drawn from the seed)."""

    model_config = ConfigDict(frozen=True)

    sun_azimuth_rad: float = Field(description="CCW from east")
    sun_elevation_rad: float
    wave_amplitude_m: float
    wave_direction_rad: float = Field(description="direction the waves travel, CCW from east")
    haze_density_per_m: float = Field(description="extinction coefficient of the haze, 1/m")
    wave_seed: int = Field(description="seeds the wave spectrum's phases")


class Scene(BaseModel):
    """One episode's harbour: every object, structure and condition, and the instructed target."""

    model_config = ConfigDict(frozen=True)

    task: int
    layout: str
    distractors: str
    seed: int
    objects: list[SceneObject]
    structures: list[Structure]
    water_bounds: list[Point]
    start_pose: Pose
    target_id: str
    #: Objects whose stand-off entry ends an episode as wrong_target (other task targets and
    #: the Exp-3 distractors).
    candidate_ids: list[str]
    appearance: Appearance
    #: Instruction wordings of the scene's task, by type (seen, synonym, attribute, context, long).
    descriptions: dict[str, str]
    #: Colour name -> (r, g, b) 0..255.
    palette: dict[str, tuple[int, int, int]]
    corridor_clearance_m: float
    #: ``paper``: the layout file's sample route to the Task-1 target; ``randomised``: the
    #: feasibility check's reference path from the start to the instructed target's stand-off region.
    reference_route: list[Point]
    protocol: Literal["paper", "randomised"] = "paper"
    #: This episode's current and wind ranges (drawn by the dynamics from the episode seed);
    #: None: the environment's own ``DynamicsConfig.disturbance`` (off by default).
    disturbance: DisturbanceConfig | None = None
    #: Randomised: how many infeasible draws of this seed were discarded before this scene.
    resamples: int = 0

    def get(self, object_id: str) -> SceneObject:
        """The object with ``object_id``.

        Raises:
            KeyError: no such object.
        """
        return self.objects[self.index_of(object_id)]

    def index_of(self, object_id: str) -> int:
        """Position of ``object_id`` in :attr:`objects` (KeyError: no such object)."""
        for i, obj in enumerate(self.objects):
            if obj.id == object_id:
                return i
        raise KeyError(object_id)

    def target(self) -> SceneObject:
        """The instructed target."""
        return self.get(self.target_id)

    @cached_property
    def water_polygon(self) -> Polygon:
        """``water_bounds`` as a polygon; outside it is out of bounds."""
        return Polygon(self.water_bounds)

    def obstacle_items(self, t: float = 0.0) -> list[tuple[str, BaseGeometry]]:
        """(id, footprint) of every object and structure at time ``t`` (east-north metres)."""
        items = [(s.id, s.geometry) for s in self.structures]
        items += [(o.id, o.footprint(t)) for o in self.objects]
        return items

    def obstacles(self, t: float = 0.0) -> list[BaseGeometry]:
        """Footprints of every object (targets included) and structure at time ``t``."""
        return [geometry for _, geometry in self.obstacle_items(t)]

    def placements(self, digits: int = 3) -> dict[str, list[float]]:
        """Object id -> ``[east_m, north_m, heading_rad]`` at t = 0, rounded to ``digits``."""
        return {o.id: [round(float(v), digits) for v in o.pose(0.0)] for o in self.objects}


# --------------------------------------------------------------------------- building
def seeded_rng(seed: int, *stream: str) -> np.random.Generator:
    """An independent generator per named purpose, so one change does not shift the others."""
    keys = [zlib.crc32(s.encode()) for s in stream]
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *keys])


def make_object(
    world: WorldFiles,
    spec: ObjectSpec | DistractorSpec,
    object_id: str,
    east: float,
    north: float,
    role: str,
    heading_rad: float | None = None,
    **extra: object,
) -> SceneObject:
    defaults = world.appearance.categories[spec.category]
    size = spec.size_m or defaults.size_m
    return SceneObject(
        id=object_id,
        category=spec.category,
        colour=spec.colour,
        size_m=size,
        width_m=spec.width_m or defaults.width_m or size,
        height_m=spec.height_m or defaults.height_m,
        east_m=east,
        north_m=north,
        heading_rad=math.radians(spec.heading_deg) if heading_rad is None else heading_rad,
        standoff_m=spec.standoff_m or defaults.standoff_m,
        role=role,
        **extra,  # type: ignore[arg-type]
    )


def overlap_of(obj: SceneObject, taken: dict[str, BaseGeometry], water: Polygon) -> str | None:
    """What ``obj`` overlaps: the id of a placed object/structure, "water_bounds", or None."""
    footprint = obj.footprint()
    if not water.contains(footprint):
        return "water_bounds"
    return next((key for key, geometry in taken.items() if footprint.intersects(geometry)), None)


def place_layout_objects(
    world: WorldFiles, layout: LayoutFile, seed: int, only: frozenset[str] | None = None
) -> list[SceneObject]:
    """The layout file's objects at their jittered positions (``only``: just those ids)."""
    water = Polygon(layout.water_bounds)
    taken: dict[str, BaseGeometry] = {s.id: Polygon(s.polygon) for s in layout.structures}
    placed: list[SceneObject] = []
    for spec in layout.objects:
        if only is not None and spec.id not in only:
            continue
        rng = seeded_rng(seed, "placement", spec.id)
        radius = layout.placement_jitter_m if spec.jitter_m is None else spec.jitter_m
        de, dn = rng.uniform(-radius, radius, size=2)
        role = spec.role
        extra: dict[str, object] = {}
        if role == "traffic":
            assert spec.route is not None
            jitter = world.appearance.randomisation.traffic_speed_jitter
            speed = spec.speed_mps * (1 + rng.uniform(-jitter, jitter))
            loop = np.asarray(list(spec.route) + [spec.route[0]])
            total = float(np.linalg.norm(np.diff(loop, axis=0), axis=1).sum())
            extra = {"route": spec.route, "speed_mps": speed, "route_phase_m": rng.uniform(0, total)}
            de = dn = 0.0
        obj = make_object(world, spec, spec.id, spec.east + de, spec.north + dn, role, **extra)
        if role != "traffic" and overlap_of(obj, taken, water):
            # Jitter pushed it onto a neighbour: keep the authored position (checked below).
            obj = make_object(world, spec, spec.id, spec.east, spec.north, role)
        if role != "traffic":
            blocker = overlap_of(obj, taken, water)
            if blocker:
                raise ConfigError(
                    f"layout {layout.name}: object '{spec.id}' at east={spec.east}, "
                    f"north={spec.north} overlaps '{blocker}': move it"
                )
            taken[spec.id] = obj.footprint()
        placed.append(obj)
    return placed


def draw_appearance(world: WorldFiles, seed: int) -> Appearance:
    r = world.appearance.randomisation
    rng = seeded_rng(seed, "appearance")
    return Appearance(
        sun_azimuth_rad=wrap_heading(math.radians(rng.uniform(*r.sun_azimuth_deg))),
        sun_elevation_rad=math.radians(rng.uniform(*r.sun_elevation_deg)),
        wave_amplitude_m=float(rng.uniform(*r.wave_amplitude_m)),
        wave_direction_rad=wrap_heading(math.radians(rng.uniform(*r.wave_direction_deg))),
        haze_density_per_m=float(rng.uniform(*r.haze_density_per_m)),
        wave_seed=int(rng.integers(0, 2**31 - 1)),
    )
