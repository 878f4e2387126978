"""The harbour world: scene files, build_scene, seeded jitter, geometry."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
from shapely.geometry import LineString, Point

from services.errors import ConfigError
from sim_service.world import (
    APPROACH_CLEARANCE_M,
    DISTRACTOR_SETS,
    TASK_DESCRIPTIONS,
    build_scene,
    corridor_clearance,
)
from sim_service.world_data import DATA_DIR, available_layouts

LAYOUTS = ("A", "B", "C", "D")
TASK_TARGETS = {1: ("floating_marker", "magenta"), 2: ("buoy", "green"), 3: ("patrol_boat", "yellow")}
#: Half of the default camera's horizontal field of view (80 deg), less a margin for the object.
HALF_FOV_MARGIN_RAD = math.radians(40 - 4)


def test_packaged_layouts_are_a_to_d() -> None:
    assert available_layouts() == list(LAYOUTS)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("task", (1, 2, 3))
@pytest.mark.parametrize("distractors", DISTRACTOR_SETS)
def test_scene_holds_all_targets_and_the_chosen_distractors(task: int, layout: str, distractors: str) -> None:
    scene = build_scene(task, layout, distractors, seed=7)
    target = scene.target()
    assert (target.category, target.colour) == TASK_TARGETS[task]
    assert target.role == "target_candidate"
    others = [o for o in scene.objects if o.role == "target_candidate" and o.id != target.id]
    assert sorted((o.category, o.colour) for o in others) == sorted(
        v for k, v in TASK_TARGETS.items() if k != task
    )
    extra = [o for o in scene.objects if o.role == "distractor"]
    expected = {"none": 0, "all": 3}.get(distractors, 1)
    assert len(extra) == expected
    assert set(scene.candidate_ids) == {o.id for o in others} | {o.id for o in extra}
    for obj in extra:  # near the instructed target
        assert math.dist(obj.position(), target.position()) < 45.0
    assert scene.descriptions["seen"] == TASK_DESCRIPTIONS[task]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_targets_are_25_to_60_m_away_and_inside_the_start_view(layout: str) -> None:
    for seed in range(25):
        scene = build_scene(1, layout, "all", seed)
        e, n, heading = scene.start_pose
        bearings = []
        for obj in scene.objects:
            if obj.role != "target_candidate":
                continue
            assert 25.0 <= math.dist((e, n), obj.position()) <= 60.0, (layout, seed, obj.id)
            rel = (math.atan2(obj.north_m - n, obj.east_m - e) - heading + math.pi) % (2 * math.pi) - math.pi
            assert abs(rel) < HALF_FOV_MARGIN_RAD, (layout, seed, obj.id, math.degrees(rel))
            bearings.append(rel)
        # spread across the view: the instruction, not the bearing, tells them apart
        assert max(bearings) - min(bearings) > math.radians(30)


def test_same_arguments_same_scene_and_seeds_jitter() -> None:
    a = build_scene(2, "B", "all", seed=11)
    b = build_scene(2, "B", "all", seed=11)
    assert a.model_dump() == b.model_dump()
    c = build_scene(2, "B", "all", seed=12)
    assert c.start_pose != a.start_pose
    assert c.appearance != a.appearance
    assert c.get("red_buoy_1").position() != a.get("red_buoy_1").position()


def test_same_seed_same_world_whatever_the_task_or_distractors() -> None:
    base = build_scene(1, "A", "none", seed=5)
    for task, distractors in ((2, "colour"), (3, "all")):
        other = build_scene(task, "A", distractors, seed=5)
        assert other.start_pose == base.start_pose
        assert other.appearance == base.appearance
        for obj in base.objects:
            assert other.get(obj.id).model_dump() == obj.model_dump()


@pytest.mark.parametrize("layout", LAYOUTS)
def test_no_object_overlaps_and_traffic_stays_clear(layout: str) -> None:
    for seed in range(10):
        scene = build_scene(3, layout, "all", seed)
        static = [(i, g) for i, g in scene.obstacle_items() if not _moving(scene, i)]
        for k, (id_a, geom_a) in enumerate(static):
            for id_b, geom_b in static[k + 1 :]:
                assert not geom_a.intersects(geom_b) or _both_structures(scene, id_a, id_b), (id_a, id_b)
        for obj in scene.objects:
            assert scene.water_polygon.contains(obj.footprint()), obj.id
        for mover in (o for o in scene.objects if o.moving):
            for t in range(0, 200, 5):
                footprint = mover.footprint(float(t))
                assert scene.water_polygon.contains(footprint), (mover.id, t)
                assert all(not footprint.intersects(g) for _, g in static), (mover.id, t)


def _moving(scene, object_id: str) -> bool:  # noqa: ANN001
    try:
        return scene.get(object_id).moving
    except KeyError:
        return False


def _both_structures(scene, a: str, b: str) -> bool:  # noqa: ANN001
    ids = {s.id for s in scene.structures}
    return a in ids and b in ids  # structures may share walls (quay beside land)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_corridor_clearance_matches_table_7(layout: str) -> None:
    scene = build_scene(1, layout, "none", seed=3)
    assert corridor_clearance(scene) == pytest.approx(scene.corridor_clearance_m, abs=0.5)
    assert {"A": 12, "B": 10, "C": 7, "D": 15}[layout] == scene.corridor_clearance_m
    # the reference route reaches the Task-1 target's stand-off region
    end = scene.reference_route[-1]
    region = build_scene(1, layout, "none", seed=0).target().standoff_region()
    assert region.buffer(0.5).contains(Point(end))


def test_traffic_moves_and_static_objects_do_not() -> None:
    scene = build_scene(1, "A", "none", seed=0)
    tanker = scene.get("black_tanker")
    assert tanker.moving
    steps = [math.dist(tanker.position(t), tanker.position(t + 0.5)) for t in range(0, 60, 3)]
    assert max(steps) == pytest.approx(0.5 * tanker.speed_mps, rel=1e-6)  # straight stretches
    assert min(steps) > 0.0
    buoy = scene.get("red_buoy_1")
    assert buoy.position(0.0) == buoy.position(50.0)
    assert len(scene.obstacles(3.0)) == len(scene.objects) + len(scene.structures)


def test_standoff_region_surrounds_footprint() -> None:
    boat = build_scene(3, "A", "none", seed=0).target()
    region = boat.standoff_region()
    assert region.contains(boat.footprint())
    assert region.area > boat.footprint().buffer(boat.standoff_m - 0.2).area


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"task": 4}, "task 4"),
        ({"task": 1, "layout": "Z"}, "layout 'Z'"),
        ({"task": 1, "distractors": "sharks"}, "distractors 'sharks'"),
    ],
)
def test_unknown_arguments_raise_config_error(kwargs: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        build_scene(**kwargs)


def _copy_world(tmp_path: Path) -> Path:
    world = tmp_path / "world"
    shutil.copytree(DATA_DIR, world)
    return world


def test_bad_scene_file_names_the_field(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    path = world / "layouts" / "A.yaml"
    path.write_text(path.read_text().replace("corridor_clearance_m: 12.0", "corridor_clearance_m: -3"))
    with pytest.raises(ConfigError, match="corridor_clearance_m") as info:
        build_scene(1, "A", world_dir=world)
    assert "\n" not in str(info.value)


def test_not_yaml_and_overlapping_objects_are_config_errors(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    (world / "tasks.yaml").write_text("tasks: [unclosed")
    with pytest.raises(ConfigError, match="tasks.yaml"):
        build_scene(1, world_dir=world)
    world = _copy_world(tmp_path / "second")
    path = world / "layouts" / "A.yaml"
    path.write_text(path.read_text().replace("east: 22.0, north: 33.0", "east: 14.0, north: 38.0"))
    with pytest.raises(ConfigError, match="red_buoy_1"):
        build_scene(1, "A", world_dir=world)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("task", (1, 2, 3))
def test_distractors_leave_the_direct_approach_to_the_target_clear(task: int, layout: str) -> None:
    # Entering a distractor's stand-off region ends an episode as wrong_target: one on the way in
    # would fail an agent that grounded the right object.
    for seed in range(12):
        scene = build_scene(task, layout, "all", seed=seed)
        target = scene.target()
        east, north, _ = scene.start_pose
        approach = LineString([(east, north), (target.east_m, target.north_m)]).difference(
            target.standoff_region()
        )
        for obj in (o for o in scene.objects if o.role == "distractor"):
            assert approach.distance(obj.standoff_region()) >= APPROACH_CLEARANCE_M, (seed, obj.id)


def test_distractor_on_the_approach_is_a_config_error(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    path = world / "distractors.yaml"
    on_the_approach = path.read_text().replace("lateral_m: 12.5", "lateral_m: 7.0")
    path.write_text(on_the_approach)
    build_scene(3, "A", "shape", world_dir=world)  # the other distractors are unaffected
    with pytest.raises(ConfigError, match="task 3 'colour' distractor overlaps 'the direct approach"):
        build_scene(3, "A", "colour", world_dir=world)


def test_edited_world_dir_is_used(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    shutil.copy(world / "layouts" / "A.yaml", world / "layouts" / "E.yaml")
    path = world / "layouts" / "E.yaml"
    path.write_text(
        path.read_text()
        .replace("name: A", "name: E")
        .replace("east: 22.0, north: 33.0", "east: 24.0, north: 30.0")
    )
    scene = build_scene(1, "E", world_dir=world, seed=0)
    assert scene.layout == "E"
    assert math.dist(scene.get("red_buoy_1").position(), (24.0, 30.0)) < 1.0
    with pytest.raises(ConfigError, match="layout 'E'"):
        build_scene(1, "E")
