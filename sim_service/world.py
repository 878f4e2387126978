"""The harbour world: a metric east-north water plane with 3-D objects and port structures.

The scene model (``Scene``, ``SceneObject``, ...) and the frame conventions live in
``sim_service.scene`` and are re-exported here.

``build_scene(task, layout, distractors, seed, protocol=...)`` turns the scene files
(``sim_service/data``, schemas in ``sim_service.world_data``) into a ``Scene``: one harbour holding
all three task targets plus clutter and traffic; the task only chooses which object is
instructed. Every random choice comes from ``seed`` through named sub-streams, so the same
arguments always give the identical scene.

Protocols:
    * ``paper`` (default): the layout files' placements (paper Tables 6 and 7) with small seeded
      jitter (start 1 m / 4 deg, objects 0.5 m, traffic speed +-15 %), no disturbance; the same
      seed gives the same start pose and placements whatever the task or distractor set.
    * ``randomised``: every target, look-alike, clutter object and Exp-3 distractor at a random
      feasible spot, the start anywhere in a start region with its heading within +-90 deg of the
      basin axis, traffic on random lanes and speeds, current and wind on; each episode is
      checked feasible and otherwise drawn again from the seed (``sim_service.randomised``,
      ranges in ``sim_service/data/randomised.yaml``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon
from shapely.geometry import Point as ShapelyPoint

from services.errors import ConfigError
from sim_service.scene import (
    ROUND_FOOTPRINT_VERTICES,
    Appearance,
    Point,
    Pose,
    Scene,
    SceneObject,
    Structure,
    circle_outline,
    draw_appearance,
    hull_outline,
    make_object,
    overlap_of,
    place_layout_objects,
    seeded_rng,
    wrap_heading,
)
from sim_service.world_data import (
    DATA_DIR,
    PROTOCOLS,
    SINGLE_DISTRACTOR_SETS,
    TASK_IDS,
    LayoutFile,
    WorldFiles,
    available_layouts,
    load_world,
)

#: Re-exported from ``sim_service.scene`` (where the scene model lives).
__all__ = [
    "APPROACH_CLEARANCE_M",
    "DISTRACTOR_SETS",
    "ROUND_FOOTPRINT_VERTICES",
    "TASK_DESCRIPTIONS",
    "Appearance",
    "Point",
    "Pose",
    "Scene",
    "SceneObject",
    "Structure",
    "build_scene",
    "circle_outline",
    "corridor_clearance",
    "hull_outline",
    "seeded_rng",
]

DISTRACTOR_SETS: tuple[str, ...] = ("none", *SINGLE_DISTRACTOR_SETS, "all")
#: Clearance (m), beyond the start zone's jitter, between the direct approach (start to the target's
#: stand-off region) and any Exp-3 distractor's stand-off region. Entering a distractor's region ends
#: an episode as wrong_target, so a distractor on the approach would fail even a perfect grounding.
APPROACH_CLEARANCE_M = 1.5


# --------------------------------------------------------------------------- building (paper)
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
    return (float(east), float(north), wrap_heading(heading))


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
        found = overlap_of(obj, taken, water)
        if found is None and approach.distance(obj.standoff_region()) < approach_clearance:
            return "the direct approach to the target"
        return found

    out: list[SceneObject] = []
    for name in names:
        spec = world.distractors.tasks[task][name]  # type: ignore[index]
        de, dn = seeded_rng(seed, "distractor", str(task), name).uniform(-0.5, 0.5, size=2)
        base = np.array([target.east_m, target.north_m]) + spec.lateral_m * right + spec.depth_m * fwd
        object_id = f"distractor_{name}_{spec.colour}_{spec.category}"
        heading = wrap_heading(sight + math.radians(spec.heading_rel_deg))
        obj = make_object(world, spec, object_id, base[0] + de, base[1] + dn, "distractor", heading)
        if blocker(obj):
            obj = make_object(world, spec, object_id, float(base[0]), float(base[1]), "distractor", heading)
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
    protocol: str = "paper",
) -> Scene:
    """Build one episode's harbour scene from the scene files.

    Args:
        task: 1 (magenta floating marker), 2 (large green buoy) or 3 (yellow patrol boat).
        layout: a layout file name in ``world_dir/layouts`` ("A" training; "B".."D" held out).
        distractors: Exp-3 distractor set: none, colour, shape, semantic or all.
        seed: episode seed; jitters (paper) or draws (randomised) start pose, placement, traffic,
            sun, waves and haze, and under randomised the current and wind.
        world_dir: folder of scene files to use instead of the packaged ``sim_service/data``.
        protocol: ``paper`` (the layout files' placements) or ``randomised`` (see the module doc).

    Returns:
        The scene. Same arguments -> identical scene.

    Raises:
        ConfigError: unknown task/layout/distractor set/protocol, an invalid scene file, or (randomised)
            no feasible episode within the file's attempts.
    """
    if task not in TASK_IDS:
        raise ConfigError(f"task {task!r} is unknown: use one of {list(TASK_IDS)}")
    if distractors not in DISTRACTOR_SETS:
        raise ConfigError(f"distractors {distractors!r} is unknown: use one of {list(DISTRACTOR_SETS)}")
    if protocol not in PROTOCOLS:
        raise ConfigError(f"protocol {protocol!r} is unknown: use one of {list(PROTOCOLS)}")
    world = load_world(world_dir)
    if layout not in world.layouts:
        raise ConfigError(f"layout {layout!r} is unknown: use one of {available_layouts(world_dir)}")
    spec = world.layouts[layout]
    if protocol == "randomised":
        from sim_service.randomised import randomised_scene

        return randomised_scene(world, spec, task, distractors, seed, world_dir)
    placed = place_layout_objects(world, spec, seed)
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
        appearance=draw_appearance(world, seed),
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
