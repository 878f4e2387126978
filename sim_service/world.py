"""The harbour world: a metric east-north water plane with 3-D objects and port structures.

Conventions (used by every simulator module):
    * Positions are ``(east, north)`` in metres in the harbour frame.
    * Headings are radians counter-clockwise from east (ENU yaw): 0 = east, pi/2 = north.
    * A pose is ``(east_m, north_m, heading_rad)``.

``build_scene(task, layout, distractors, seed)`` turns the scene files (``sim_service/data``,
schemas in ``sim_service.world_data``) into a ``Scene``: one harbour holding all three task
targets plus clutter and traffic; the task only chooses which object is instructed. Every
random choice comes from ``seed`` through named sub-streams, so the same arguments always give
the identical scene, and the same seed gives the same start pose and placements whatever the
task or distractor set.
"""

from __future__ import annotations

import math
import zlib
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry import LineString, Polygon
from shapely.geometry import Point as ShapelyPoint
from shapely.geometry.base import BaseGeometry

from services.errors import ConfigError
from sim_service.world_data import (
    DATA_DIR,
    ROUND_CATEGORIES,
    SINGLE_DISTRACTOR_SETS,
    TASK_IDS,
    DistractorSpec,
    LayoutFile,
    ObjectSpec,
    WorldFiles,
    available_layouts,
    load_world,
)

Pose = tuple[float, float, float]
Point = tuple[float, float]
DISTRACTOR_SETS: tuple[str, ...] = ("none", *SINGLE_DISTRACTOR_SETS, "all")
#: Vertices of the circle approximating a round object's footprint.
ROUND_FOOTPRINT_VERTICES = 16
#: Clearance (m), beyond the start zone's jitter, between the direct approach (start to the target's
#: stand-off region) and any Exp-3 distractor's stand-off region. Entering a distractor's region ends
#: an episode as wrong_target, so a distractor on the approach would fail even a perfect grounding.
APPROACH_CLEARANCE_M = 1.5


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


def _wrap(angle: float) -> float:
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
    reference_route: list[Point]

    def get(self, object_id: str) -> SceneObject:
        """The object with ``object_id``.

        Raises:
            KeyError: no such object.
        """
        for obj in self.objects:
            if obj.id == object_id:
                return obj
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


# --------------------------------------------------------------------------- building
def seeded_rng(seed: int, *stream: str) -> np.random.Generator:
    """An independent generator per named purpose, so one change does not shift the others."""
    keys = [zlib.crc32(s.encode()) for s in stream]
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *keys])


def _make_object(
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


def _blocker(obj: SceneObject, taken: dict[str, BaseGeometry], water: Polygon) -> str | None:
    """What ``obj`` overlaps: the id of a placed object/structure, "water_bounds", or None."""
    footprint = obj.footprint()
    if not water.contains(footprint):
        return "water_bounds"
    return next((key for key, geometry in taken.items() if footprint.intersects(geometry)), None)


def _place_objects(world: WorldFiles, layout: LayoutFile, seed: int) -> list[SceneObject]:
    water = Polygon(layout.water_bounds)
    taken: dict[str, BaseGeometry] = {s.id: Polygon(s.polygon) for s in layout.structures}
    placed: list[SceneObject] = []
    for spec in layout.objects:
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
        obj = _make_object(world, spec, spec.id, spec.east + de, spec.north + dn, role, **extra)
        if role != "traffic" and _blocker(obj, taken, water):
            # Jitter pushed it onto a neighbour: keep the authored position (checked below).
            obj = _make_object(world, spec, spec.id, spec.east, spec.north, role)
        if role != "traffic":
            blocker = _blocker(obj, taken, water)
            if blocker:
                raise ConfigError(
                    f"layout {layout.name}: object '{spec.id}' at east={spec.east}, "
                    f"north={spec.north} overlaps '{blocker}': move it"
                )
            taken[spec.id] = obj.footprint()
        placed.append(obj)
    return placed


def _start_pose(layout: LayoutFile, targets: list[SceneObject], seed: int) -> Pose:
    rng = seeded_rng(seed, "start")
    start = layout.start
    angle, radius = rng.uniform(0, 2 * math.pi), start.position_jitter_m * math.sqrt(rng.uniform())
    east, north = start.east + radius * math.cos(angle), start.north + radius * math.sin(angle)
    if start.heading_deg is None:
        ce = float(np.mean([o.east_m for o in targets]))
        cn = float(np.mean([o.north_m for o in targets]))
        heading = math.atan2(cn - north, ce - east)
    else:
        heading = math.radians(start.heading_deg)
    heading += math.radians(rng.uniform(-start.heading_jitter_deg, start.heading_jitter_deg))
    return (float(east), float(north), _wrap(heading))


def _appearance(world: WorldFiles, seed: int) -> Appearance:
    r = world.appearance.randomisation
    rng = seeded_rng(seed, "appearance")
    return Appearance(
        sun_azimuth_rad=_wrap(math.radians(rng.uniform(*r.sun_azimuth_deg))),
        sun_elevation_rad=math.radians(rng.uniform(*r.sun_elevation_deg)),
        wave_amplitude_m=float(rng.uniform(*r.wave_amplitude_m)),
        wave_direction_rad=_wrap(math.radians(rng.uniform(*r.wave_direction_deg))),
        haze_density_per_m=float(rng.uniform(*r.haze_density_per_m)),
        wave_seed=int(rng.integers(0, 2**31 - 1)),
    )


def _distractors(
    world: WorldFiles,
    layout: LayoutFile,
    task: int,
    which: str,
    target: SceneObject,
    placed: list[SceneObject],
    seed: int,
) -> list[SceneObject]:
    names = SINGLE_DISTRACTOR_SETS if which == "all" else ((which,) if which != "none" else ())
    if not names:  # every episode without distractors builds its scene here: skip the geometry
        return []
    sight = math.atan2(target.north_m - layout.start.north, target.east_m - layout.start.east)
    fwd = np.array([math.cos(sight), math.sin(sight)])
    right = np.array([math.sin(sight), -math.cos(sight)])
    water = Polygon(layout.water_bounds)
    taken = {s.id: Polygon(s.polygon) for s in layout.structures}
    taken.update({o.id: o.footprint() for o in placed if not o.moving})
    start = (layout.start.east, layout.start.north)
    approach = LineString([start, (target.east_m, target.north_m)]).difference(target.standoff_region())
    approach_clearance = APPROACH_CLEARANCE_M + layout.start.position_jitter_m

    def blocker(obj: SceneObject) -> str | None:
        found = _blocker(obj, taken, water)
        if found is None and approach.distance(obj.standoff_region()) < approach_clearance:
            return "the direct approach to the target"
        return found

    out: list[SceneObject] = []
    for name in names:
        spec = world.distractors.tasks[task][name]  # type: ignore[index]
        de, dn = seeded_rng(seed, "distractor", str(task), name).uniform(-0.5, 0.5, size=2)
        base = np.array([target.east_m, target.north_m]) + spec.lateral_m * right + spec.depth_m * fwd
        object_id = f"distractor_{name}_{spec.colour}_{spec.category}"
        heading = _wrap(sight + math.radians(spec.heading_rel_deg))
        obj = _make_object(world, spec, object_id, base[0] + de, base[1] + dn, "distractor", heading)
        if blocker(obj):
            obj = _make_object(world, spec, object_id, float(base[0]), float(base[1]), "distractor", heading)
        found = blocker(obj)
        if found:
            raise ConfigError(
                f"distractors.yaml: task {task} '{name}' distractor overlaps '{found}' in layout "
                f"{layout.name}: change its lateral_m/depth_m"
            )
        taken[object_id] = obj.footprint()
        out.append(obj)
    return out


def build_scene(
    task: int,
    layout: str = "A",
    distractors: str = "none",
    seed: int = 0,
    world_dir: Path | None = None,
) -> Scene:
    """Build one episode's harbour scene from the scene files.

    Args:
        task: 1 (magenta floating marker), 2 (large green buoy) or 3 (yellow patrol boat).
        layout: a layout file name in ``world_dir/layouts`` ("A" training; "B".."D" held out).
        distractors: Exp-3 distractor set: none, colour, shape, semantic or all.
        seed: episode seed; jitters start pose, placement, traffic, sun, waves and haze.
        world_dir: folder of scene files to use instead of the packaged ``sim_service/data``.

    Returns:
        The scene. Same arguments -> identical scene.

    Raises:
        ConfigError: unknown task/layout/distractor set, or an invalid scene file.
    """
    if task not in TASK_IDS:
        raise ConfigError(f"task {task!r} is unknown: use one of {list(TASK_IDS)}")
    if distractors not in DISTRACTOR_SETS:
        raise ConfigError(f"distractors {distractors!r} is unknown: use one of {list(DISTRACTOR_SETS)}")
    world = load_world(world_dir)
    if layout not in world.layouts:
        raise ConfigError(f"layout {layout!r} is unknown: use one of {available_layouts(world_dir)}")
    spec = world.layouts[layout]
    placed = _place_objects(world, spec, seed)
    targets = {s.target_of_task: obj for s, obj in zip(spec.objects, placed, strict=True) if s.target_of_task}
    target = targets[task]
    extra = _distractors(world, spec, task, distractors, target, placed, seed)
    return Scene(
        task=task,
        layout=layout,
        distractors=distractors,
        seed=seed,
        objects=placed + extra,
        structures=[Structure(**s.model_dump()) for s in spec.structures],
        water_bounds=spec.water_bounds,
        start_pose=_start_pose(spec, list(targets.values()), seed),
        target_id=target.id,
        candidate_ids=[o.id for t, o in sorted(targets.items()) if t != task] + [o.id for o in extra],
        appearance=_appearance(world, seed),
        descriptions=world.tasks.tasks[task].instructions.model_dump(),
        palette={k: tuple(v) for k, v in world.appearance.colours.items()},
        corridor_clearance_m=spec.corridor_clearance_m,
        reference_route=spec.reference_route,
    )


def _task_descriptions() -> dict[int, str]:
    from services.config import load_file
    from sim_service.world_data import TasksFile

    tasks = load_file(TasksFile, DATA_DIR / "tasks.yaml").tasks
    return {task: tasks[task].instructions.seen for task in TASK_IDS}


#: The canonical ("seen", paper Table 5) instruction of each task.
TASK_DESCRIPTIONS: dict[int, str] = _task_descriptions()


def corridor_clearance(
    scene: Scene, route: list[Point] | None = None, probe_m: float = 40.0, step_m: float = 0.5
) -> float:
    """Minimum usable lateral clearance (m) along ``route`` (default: the scene's reference route).

    At every ``step_m`` along the route, probes go ``probe_m`` to the left and right, square to
    the route, until they meet a static obstacle or the water boundary; the clearance there is the
    sum of both free lengths. This is how paper Table 7's corridor clearance is checked.
    """
    from shapely.geometry import LineString
    from shapely.ops import unary_union

    blocked = unary_union(
        [s.geometry for s in scene.structures]
        + [o.footprint() for o in scene.objects if not o.moving]
        + [scene.water_polygon.exterior]
    )
    pts = np.asarray(route or scene.reference_route, dtype=float)
    best = math.inf
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        length = float(np.linalg.norm(b - a))
        direction = (b - a) / length
        left = np.array([-direction[1], direction[0]])
        for s in np.arange(0.0, length + 1e-9, step_m):
            p = a + s * direction
            free = 0.0
            for side in (left, -left):
                hit = LineString([p, p + probe_m * side]).intersection(blocked)
                free += probe_m if hit.is_empty else ShapelyPoint(p).distance(hit)
            best = min(best, free)
    return best
