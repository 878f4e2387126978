"""The ``randomised`` scene protocol: every episode's placements, start, traffic and weather from its seed.

``build_scene(..., protocol="randomised")`` calls :func:`randomised_scene`. Ranges and per-layout
regions come from ``randomised.yaml`` (schema ``sim_service.world_data.RandomisedFile``); the
layout's structures, water and fixed objects (channel gates, moored ships) stay the layout file's
own. One attempt draws, each from its own named sub-stream of ``(seed, attempt)``:

1. the start position, uniform in the layout's start region at least ``structure_clearance_m``
   from structures and the water edge and ``start_clearance_m`` from every fixed footprint; the
   heading uniform within +-``heading_range_deg`` of the layout's basin axis;
2. a lane for each traffic vessel (centre uniform in its lane region, across the basin axis
   +-``tilt_deg``, random length, loop width, direction, speed and phase); its swept area must lie
   in the water, clear of structures, fixed objects and the start;
3. a spot and heading for each task target, uniform in the placement region at
   ``target_distance_m`` from the start: footprint inside the water less
   ``structure_clearance_m`` and away from structures by as much, at least ``min_spacing_m`` from
   every placed footprint and swept area, stand-off regions of two candidates (task targets,
   distractors) at least ``candidate_gap_m`` apart, and ``start_clearance_m`` between the start
   and any footprint or candidate's stand-off region;
4. the Exp-3 distractors (when the scene has them), each with a random heading and its stand-off
   region ``distractor_gap_m`` from the instructed target's, in a random direction, with the same
   spacing rules and nothing keeping them off the approach;
5. a spot and heading for every other object of the layout (look-alikes, clutter), uniform in
   the placement region with the same rules;
6. the feasibility check (``FeasibilitySpec``): a reference path to the instructed target's
   stand-off region exists (:func:`sim_service.paths.reference_path`, the path-efficiency
   planner in a window ``path_window_m`` around start and target, at ``path_clearance_m`` and
   around the other candidates' stand-off regions), is at most
   ``max_path_m`` long, and the target is in view from some point of it (a cheap geometric test:
   distance, field of view about the path's direction, 2-D line of sight past structures and
   static footprints; see :func:`target_in_view`).

Sub-streams are named by layout and attempt (layouts do not share draws). A failure in steps 4-6
draws steps 4-6 again on the same world (up to ``rest_attempts`` times), a failure in steps 1-3
or too many of those draws the world again, each from the next sub-stream, so the same seed
always gives the same scene. Steps 1-3 do not depend on the task or the distractor set: a seed's
start, traffic and target spots are the same for every task and distractor set unless one of
them needed a new world (look-alikes and clutter move with the distractors). Wind and current
ranges go into ``Scene.disturbance``; the dynamics draws the episode's values from the seed.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from services.errors import ConfigError
from sim_service.dynamics import DisturbanceConfig
from sim_service.paths import reference_path
from sim_service.scene import (
    Pose,
    Scene,
    SceneObject,
    Structure,
    circle_outline,
    draw_appearance,
    hull_outline,
    make_object,
    place_layout_objects,
    seeded_rng,
    wrap_heading,
)
from sim_service.world_data import (
    RANDOMISED_FILE,
    ROUND_CATEGORIES,
    SINGLE_DISTRACTOR_SETS,
    DistractorSpec,
    LaneSpec,
    LayoutFile,
    ObjectSpec,
    RandomisedFile,
    RandomisedLayout,
    WorldFiles,
)

_GEOMETRY_CACHE: dict[tuple[int, str], tuple[WorldFiles, _LayoutGeometry]] = {}


class _LayoutGeometry:
    """A layout's regions for placement, prepared once per loaded world."""

    def __init__(self, layout: LayoutFile, spec: RandomisedLayout, cfg: RandomisedFile) -> None:
        clear = cfg.structure_clearance_m
        water = Polygon(layout.water_bounds)
        structures = shapely.union_all([Polygon(s.polygon) for s in layout.structures])
        blocked = structures.buffer(clear) if not structures.is_empty else structures
        #: Where a whole footprint may lie.
        self.inner = water.buffer(-clear).difference(blocked)
        self.start_region = Polygon(spec.start_region).intersection(self.inner)
        self.placement_region = Polygon(spec.placement_region).intersection(self.inner)
        self.structures = [Polygon(s.polygon) for s in layout.structures]
        for geometry in (self.inner, self.start_region, self.placement_region):
            shapely.prepare(geometry)
        if self.start_region.is_empty or self.placement_region.is_empty:
            which = "start_region" if self.start_region.is_empty else "placement_region"
            raise ConfigError(
                f"{RANDOMISED_FILE}: layouts.{layout.name}.{which} has no water "
                f"{clear:g} m clear of the structures and the water edge"
            )
        self.lane_regions = {
            object_id: Polygon(lane.centre_region) for object_id, lane in spec.traffic.items()
        }


def _geometry(
    world: WorldFiles, layout: LayoutFile, spec: RandomisedLayout, cfg: RandomisedFile
) -> _LayoutGeometry:
    key = (id(world), layout.name)
    cached = _GEOMETRY_CACHE.get(key)
    if cached is None or cached[0] is not world:
        if len(_GEOMETRY_CACHE) > 32:
            _GEOMETRY_CACHE.clear()
        cached = (world, _LayoutGeometry(layout, spec, cfg))
        _GEOMETRY_CACHE[key] = cached
    return cached[1]


def _uniform_in(rng: np.random.Generator, region: BaseGeometry, tries: int) -> tuple[float, float] | None:
    """A point uniform in ``region`` by rejection from its bounds (None after ``tries`` misses)."""
    x0, y0, x1, y1 = region.bounds
    for _ in range(tries):
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if shapely.contains_xy(region, x, y):
            return float(x), float(y)
    return None


class _Placed:
    """Footprints placed so far, with bounding circles for a quick spacing test."""

    def __init__(self) -> None:
        self.ids: list[str] = []
        self.footprints: list[BaseGeometry] = []
        self.centres: list[tuple[float, float]] = []
        self.radii: list[float] = []
        self.standoffs: list[float] = []  # > 0 for candidates only

    def copy(self) -> _Placed:
        out = _Placed()
        out.ids, out.footprints = list(self.ids), list(self.footprints)
        out.centres, out.radii, out.standoffs = list(self.centres), list(self.radii), list(self.standoffs)
        return out

    def add(
        self,
        object_id: str,
        footprint: BaseGeometry,
        centre: tuple[float, float],
        radius: float,
        standoff: float,
    ) -> None:
        self.ids.append(object_id)
        self.footprints.append(footprint)
        self.centres.append(centre)
        self.radii.append(radius)
        self.standoffs.append(standoff)

    def clear_of(
        self,
        footprint: BaseGeometry,
        centre: tuple[float, float],
        radius: float,
        standoff: float,
        cfg: RandomisedFile,
    ) -> str | None:
        """The id of a placed object too close to this footprint, or None."""
        if not self.ids:
            return None
        centres = np.asarray(self.centres)
        gaps = np.full(len(self.ids), cfg.min_spacing_m)
        if standoff > 0:  # two candidates: their stand-off regions must not meet
            others = np.asarray(self.standoffs)
            gaps = np.where(others > 0, np.maximum(gaps, standoff + others + cfg.candidate_gap_m), gaps)
        reach = np.hypot(centres[:, 0] - centre[0], centres[:, 1] - centre[1])
        near = np.flatnonzero(reach < radius + np.asarray(self.radii) + gaps)
        for i in near:  # bounding circles too close: measure the footprints
            if footprint.distance(self.footprints[i]) < gaps[i]:
                return self.ids[i]
        return None


def _outline(world: WorldFiles, spec: ObjectSpec | DistractorSpec) -> tuple[np.ndarray, float, float]:
    """Body-frame outline, bounding radius and stand-off of ``spec`` (defaults from appearance)."""
    defaults = world.appearance.categories[spec.category]
    size = spec.size_m or defaults.size_m
    width = spec.width_m or defaults.width_m or size
    local = (
        circle_outline(size)
        if spec.category in ROUND_CATEGORIES
        else hull_outline(spec.category, size, width)
    )
    return local, float(np.hypot(local[:, 0], local[:, 1]).max()), spec.standoff_m or defaults.standoff_m


def _footprint(local: np.ndarray, east: float, north: float, heading: float) -> Polygon:
    c, s = math.cos(heading), math.sin(heading)
    return Polygon(
        np.stack([east + c * local[:, 0] - s * local[:, 1], north + s * local[:, 0] + c * local[:, 1]], 1)
    )


class _Failed(Exception):
    """One attempt failed; the message says at what (counted in the final error)."""


def _draw_start(
    rng: np.random.Generator,
    geo: _LayoutGeometry,
    fixed: list[SceneObject],
    spec: RandomisedLayout,
    cfg: RandomisedFile,
) -> Pose:
    for _ in range(cfg.tries_per_object):
        point = _uniform_in(rng, geo.start_region, cfg.tries_per_object)
        if point is None:
            break
        if all(shapely.distance(o.footprint(), shapely.Point(point)) >= cfg.start_clearance_m for o in fixed):
            heading = math.radians(
                spec.basin_axis_deg + rng.uniform(-cfg.heading_range_deg, cfg.heading_range_deg)
            )
            return (point[0], point[1], wrap_heading(heading))
    raise _Failed("start pose")


def _swept_area(route: list[tuple[float, float]], length: float, beam: float) -> BaseGeometry:
    """Everything a vessel of ``length`` x ``beam`` covers running the closed ``route``."""
    pts = np.asarray(route + [route[0]], dtype=float)
    parts = []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        d = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
        parts.append(LineString([a - d * length / 2, b + d * length / 2]).buffer(beam / 2, cap_style="flat"))
    return shapely.union_all(parts)


def _draw_lane(
    world: WorldFiles,
    spec: ObjectSpec,
    lane: LaneSpec,
    region: Polygon,
    rng: np.random.Generator,
    geo: _LayoutGeometry,
    fixed: list[SceneObject],
    start: Pose,
    axis_deg: float,
    cfg: RandomisedFile,
) -> tuple[SceneObject, BaseGeometry]:
    defaults = world.appearance.categories[spec.category]
    length = spec.size_m or defaults.size_m
    beam = spec.width_m or defaults.width_m or length
    start_point = shapely.Point(start[:2])
    for _ in range(cfg.tries_per_object):
        centre = _uniform_in(rng, region, cfg.tries_per_object)
        if centre is None:
            break
        direction = math.radians(axis_deg + 90.0 + rng.uniform(-lane.tilt_deg, lane.tilt_deg))
        if rng.uniform() < 0.5:
            direction += math.pi
        leg = rng.uniform(*lane.length_m)
        width = rng.uniform(*lane.width_m)
        d = np.array([math.cos(direction), math.sin(direction)])
        left = np.array([-d[1], d[0]])
        a = np.asarray(centre) - d * leg / 2 - left * width / 2
        b = a + d * leg
        corners = [a, b] if width < 0.5 else [a, b, b + left * width, a + left * width]
        route = [(float(p[0]), float(p[1])) for p in corners]
        swept = _swept_area(route, length, beam)
        if not geo.inner.contains(swept) or swept.distance(start_point) < cfg.start_clearance_m:
            continue
        if any(swept.distance(o.footprint()) < cfg.min_spacing_m for o in fixed):
            continue
        loop = np.asarray(route + [route[0]])
        total = float(np.linalg.norm(np.diff(loop, axis=0), axis=1).sum())
        extra = {
            "route": route,
            "speed_mps": float(rng.uniform(*cfg.traffic_speed_mps)),
            "route_phase_m": float(rng.uniform(0, total)),
        }
        probe = make_object(world, spec, spec.id, route[0][0], route[0][1], "traffic", 0.0, **extra)
        east, north, heading = probe.pose(0.0)
        return make_object(world, spec, spec.id, east, north, "traffic", heading, **extra), swept
    raise _Failed(f"lane of '{spec.id}'")


def _draw_spot(
    world: WorldFiles,
    spec: ObjectSpec | DistractorSpec,
    object_id: str,
    role: str,
    rng: np.random.Generator,
    geo: _LayoutGeometry,
    placed: _Placed,
    swept: BaseGeometry | None,
    start: Pose,
    cfg: RandomisedFile,
    candidate: bool,
    distance_from_start: tuple[float, float] | None = None,
    near: SceneObject | None = None,
) -> SceneObject:
    """A random feasible spot and heading for one object.

    Without ``near``: uniform in the placement region. With ``near`` (a distractor's target): a
    direction, a stand-off-region gap in ``distractor_gap_m`` and a heading are drawn, and the
    object is put that far out along the direction (separating the two footprints' supports, so
    the footprints are at least the gap plus both stand-off radii apart).
    """
    local, radius, standoff = _outline(world, spec)
    start_point = shapely.Point(start[:2])
    start_gap = cfg.start_clearance_m + (standoff if candidate else 0.0)
    if near is not None:
        near_centre = np.array([near.east_m, near.north_m])
        near_outline = near.outline_world() - near_centre
        near_footprint = near.footprint()
    for _ in range(cfg.tries_per_object):
        heading = float(rng.uniform(-math.pi, math.pi))
        if near is None:
            point = _uniform_in(rng, geo.placement_region, 4)
            if point is None:
                continue
            east, north = point
        else:
            angle = rng.uniform(-math.pi, math.pi)
            gap = rng.uniform(*cfg.distractor_gap_m) + near.standoff_m + standoff
            u = np.array([math.cos(angle), math.sin(angle)])
            c, s = math.cos(heading), math.sin(heading)
            body_u = np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1]])  # u in the body frame
            reach = float((near_outline @ u).max()) + gap + float((local @ -body_u).max())
            east, north = (float(v) for v in near_centre + reach * u)
            point = (east, north)
        if distance_from_start is not None:
            to_start = math.hypot(east - start[0], north - start[1])
            if not distance_from_start[0] <= to_start <= distance_from_start[1]:
                continue
        footprint = _footprint(local, east, north, heading)
        if not geo.inner.contains(footprint) or footprint.distance(start_point) < start_gap:
            continue
        if near is not None:
            region_gap = footprint.distance(near_footprint) - near.standoff_m - standoff
            if region_gap > cfg.distractor_gap_m[1] + 1e-6:
                continue
        if swept is not None and footprint.distance(swept) < cfg.min_spacing_m:
            continue
        if placed.clear_of(footprint, point, radius, standoff if candidate else 0.0, cfg) is not None:
            continue
        placed.add(object_id, footprint, point, radius, standoff if candidate else 0.0)
        return make_object(world, spec, object_id, east, north, role, heading)
    raise _Failed(f"spot for '{object_id}'")


def _path_points(
    path: list[tuple[float, float]], step_m: float, before_goal_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step_m`` along ``path`` at least ``before_goal_m`` before its end, with the
    direction of travel (rad) at each."""
    pts = np.asarray(path, dtype=float)
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    keep = lengths > 1e-9
    pts0, seg, lengths = pts[:-1][keep], seg[keep], lengths[keep]
    if not len(lengths):
        return np.zeros((0, 2)), np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.arange(0.0, cum[-1] - before_goal_m + 1e-9, step_m)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lengths) - 1)
    frac = ((s - cum[i]) / lengths[i])[:, None]
    return pts0[i] + frac * seg[i], np.arctan2(seg[i, 1], seg[i, 0])


def target_in_view(scene: Scene, path: list[tuple[float, float]], cfg: RandomisedFile) -> bool:
    """Whether the instructed target is in view from some point of ``path`` (geometric test).

    Tested at points every ``sight_step_m`` up to ``sight_before_goal_m`` before the path's end,
    with the camera along the direction of travel there: the target's footprint within
    ``sight_range_m``, its centre within +-``sight_fov_deg``/2 of that direction, and the 2-D
    segment from the point to its centre crossing no structure and no other static footprint
    (conservative: a low object counts as blocking). Moving traffic is ignored.
    """
    feas = cfg.feasibility
    points, headings = _path_points(path, feas.sight_step_m, feas.sight_before_goal_m)
    if not len(points):
        return False
    target = scene.target()
    te, tn = target.position()
    footprint = target.footprint()
    in_range = shapely.distance(footprint, shapely.points(points)) <= feas.sight_range_m
    bearing = np.arctan2(tn - points[:, 1], te - points[:, 0])
    off_axis = np.abs((bearing - headings + math.pi) % (2 * math.pi) - math.pi)
    candidates = np.flatnonzero(in_range & (off_axis <= math.radians(feas.sight_fov_deg) / 2))
    if not len(candidates):
        return False
    blockers = np.array(
        [s.geometry for s in scene.structures]
        + [o.footprint() for o in scene.objects if o.id != target.id and not o.moving],
        dtype=object,
    )
    lines = shapely.linestrings(
        np.stack([points[candidates], np.broadcast_to([te, tn], (len(candidates), 2))], axis=1)
    )
    blocked = shapely.intersects(blockers[:, None], lines[None, :]).any(axis=0)
    return bool((~blocked).any())


@dataclass
class _World:
    """Steps 1-3 of one world draw: what does not depend on the task or the distractor set."""

    fixed: list[SceneObject]
    start: Pose
    by_id: dict[str, SceneObject]
    placed: _Placed
    swept: BaseGeometry | None
    targets: dict[int, SceneObject]


def _draw_world(
    world: WorldFiles,
    layout: LayoutFile,
    spec: RandomisedLayout,
    cfg: RandomisedFile,
    geo: _LayoutGeometry,
    seed: int,
    stream: tuple[str, ...],
) -> _World:
    fixed = place_layout_objects(world, layout, seed, only=frozenset(spec.fixed))
    start = _draw_start(seeded_rng(seed, *stream, "start"), geo, fixed, spec, cfg)
    placed = _Placed()
    for obj in fixed:
        radius = float(np.max(np.hypot(*(obj.outline_world() - [obj.east_m, obj.north_m]).T)))
        placed.add(obj.id, obj.footprint(), (obj.east_m, obj.north_m), radius, 0.0)
    by_id: dict[str, SceneObject] = {o.id: o for o in fixed}
    swept_parts = []
    for obj_spec in (o for o in layout.objects if o.role == "traffic"):
        rng = seeded_rng(seed, *stream, "traffic", obj_spec.id)
        obj, swept = _draw_lane(
            world,
            obj_spec,
            spec.traffic[obj_spec.id],
            geo.lane_regions[obj_spec.id],
            rng,
            geo,
            fixed,
            start,
            spec.basin_axis_deg,
            cfg,
        )
        by_id[obj.id] = obj
        swept_parts.append(swept)
    swept_all = shapely.union_all(swept_parts) if swept_parts else None
    if swept_all is not None:
        shapely.prepare(swept_all)
    for obj_spec in sorted(
        (o for o in layout.objects if o.target_of_task), key=lambda o: o.target_of_task or 0
    ):
        rng = seeded_rng(seed, *stream, "object", obj_spec.id)
        by_id[obj_spec.id] = _draw_spot(
            world,
            obj_spec,
            obj_spec.id,
            obj_spec.role,
            rng,
            geo,
            placed,
            swept_all,
            start,
            cfg,
            candidate=True,
            distance_from_start=cfg.target_distance_m,
        )
    targets = {s.target_of_task: by_id[s.id] for s in layout.objects if s.target_of_task}
    return _World(fixed, start, by_id, placed, swept_all, targets)


def _complete(
    world: WorldFiles,
    layout: LayoutFile,
    spec: RandomisedLayout,
    cfg: RandomisedFile,
    geo: _LayoutGeometry,
    drawn_world: _World,
    task: int,
    which: str,
    seed: int,
    stream: tuple[str, ...],
    resamples: int,
) -> Scene:
    """Steps 4-6 on a drawn world: distractors, look-alikes and clutter, the feasibility check."""
    start, swept, targets = drawn_world.start, drawn_world.swept, drawn_world.targets
    placed = drawn_world.placed.copy()
    by_id = dict(drawn_world.by_id)
    target = targets[task]
    # The distractors first, largest first (Task 3's semantic one is a 42 m ship), then the rest.
    drawn: dict[str, SceneObject] = {}
    names = SINGLE_DISTRACTOR_SETS if which == "all" else ((which,) if which != "none" else ())
    specs = {name: world.distractors.tasks[task][name] for name in names}  # type: ignore[index]
    for name in sorted(names, key=lambda n: -_outline(world, specs[n])[1]):
        d_spec = specs[name]
        object_id = f"distractor_{name}_{d_spec.colour}_{d_spec.category}"
        rng = seeded_rng(seed, *stream, "distractor", str(task), name)
        drawn[name] = _draw_spot(
            world, d_spec, object_id, "distractor", rng, geo, placed, swept, start, cfg, True, near=target
        )
    extra = [drawn[name] for name in names]  # the paper's order
    for obj_spec in layout.objects:
        if obj_spec.id in by_id:
            continue
        rng = seeded_rng(seed, *stream, "object", obj_spec.id)
        by_id[obj_spec.id] = _draw_spot(
            world, obj_spec, obj_spec.id, obj_spec.role, rng, geo, placed, swept, start, cfg, False
        )
    scene = Scene(
        task=task,
        layout=layout.name,
        distractors=which,
        seed=seed,
        objects=[by_id[o.id] for o in layout.objects] + extra,  # the layout file's order
        structures=[Structure(**s.model_dump()) for s in layout.structures],
        water_bounds=layout.water_bounds,
        start_pose=start,
        target_id=target.id,
        candidate_ids=[o.id for t, o in sorted(targets.items()) if t != task] + [o.id for o in extra],
        appearance=draw_appearance(world, seed),
        descriptions=world.tasks.tasks[task].instructions.model_dump(),
        palette={k: tuple(v) for k, v in world.appearance.colours.items()},
        corridor_clearance_m=layout.corridor_clearance_m,
        reference_route=[start[:2], (target.east_m, target.north_m)],
        protocol="randomised",
        disturbance=_disturbance(cfg),
        resamples=resamples,
    )
    feas = cfg.feasibility
    length, path = reference_path(scene, feas.path_clearance_m, feas.path_window_m)
    if not math.isfinite(length):
        raise _Failed("no path to the target")
    if length > feas.max_path_m:
        raise _Failed("path too long")
    if not target_in_view(scene, path, cfg):
        raise _Failed("target never in view")
    return scene.model_copy(update={"reference_route": path})


def _disturbance(cfg: RandomisedFile) -> DisturbanceConfig:
    d = cfg.disturbance
    return DisturbanceConfig(
        current_min_mps=d.current_mps[0],
        current_max_mps=d.current_mps[1],
        wind_min_mps=d.wind_mps[0],
        wind_max_mps=d.wind_mps[1],
        wind_drift_coeff=d.wind_drift_coeff,
        gust_std_mps=d.gust_std_mps,
        gust_time_constant_s=d.gust_time_constant_s,
    )


def randomised_scene(
    world: WorldFiles, layout: LayoutFile, task: int, which: str, seed: int, world_dir: Path | None = None
) -> Scene:
    """The randomised protocol's scene of ``seed`` (see the module doc).

    Raises:
        ConfigError: the world folder has no ``randomised.yaml`` or it has no entry for the layout,
            or no attempt gave a feasible episode (the message names layout, task and seed).
    """
    cfg = world.randomised
    folder = world_dir or "sim_service/data"
    if cfg is None:
        raise ConfigError(
            f"{folder}: no {RANDOMISED_FILE}: the randomised protocol needs it (copy the packaged one)"
        )
    spec = cfg.layouts.get(layout.name)
    if spec is None:
        raise ConfigError(
            f"{folder}/{RANDOMISED_FILE}: no entry for layout {layout.name!r} under 'layouts': "
            "give it a start region, basin axis, placement region and traffic lanes"
        )
    geo = _geometry(world, layout, spec, cfg)
    failures: Counter[str] = Counter()
    for attempt in range(cfg.attempts):
        stream = ("randomised", layout.name, str(attempt))
        try:
            drawn_world = _draw_world(world, layout, spec, cfg, geo, seed, stream)
        except _Failed as failure:
            failures[str(failure)] += 1
            continue
        for rest in range(cfg.rest_attempts):
            sub = stream if rest == 0 else (*stream, "rest", str(rest))
            try:
                resamples = sum(failures.values())
                return _complete(
                    world, layout, spec, cfg, geo, drawn_world, task, which, seed, sub, resamples
                )
            except _Failed as failure:
                failures[str(failure)] += 1
    summary = ", ".join(f"{reason} x{count}" for reason, count in failures.most_common())
    raise ConfigError(
        f"layout {layout.name}: no feasible randomised episode for task {task}, distractors {which}, "
        f"seed {seed} in {cfg.attempts} attempts ({summary}); widen its regions in {RANDOMISED_FILE}"
    )
