"""Scene protocols: ``paper`` unchanged, ``randomised`` drawn per episode, feasible, seeded (issue 11)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Point

from services.config import validate
from services.errors import ConfigError
from sgnav.cli import main
from sim_service.camera import CameraConfig
from sim_service.env import EnvConfig, HarbourEnv
from sim_service.paths import scene_free_space
from sim_service.randomised import target_in_view
from sim_service.service import SimService, SimServiceConfig
from sim_service.service_cli import build_config
from sim_service.snapshot import SnapshotConfig, snapshot
from sim_service.world import build_scene
from sim_service.world_data import DATA_DIR, RANDOMISED_FILE, load_world, scene_files

LAYOUTS = ("A", "B", "C", "D")
SMALL = CameraConfig(width=320, height=240)
#: Fields the protocols added to Scene; the fingerprints below were taken before they existed.
NEW_SCENE_FIELDS = {"protocol", "disturbance", "resamples"}
#: sha256[:16] of paper scenes' JSON and of a fixed-action episode's poses, taken at 825a20a
#: before the protocols existed (``paper`` must stay bit-identical).
PAPER_FINGERPRINTS = {
    (1, "A", "none", 0): "f2452092af9f8ae5",
    (2, "B", "all", 7): "d093502ca20d2a4e",
    (3, "C", "colour", 11): "a90b607341831f7c",
    (1, "D", "semantic", 123): "dcdaa2bd0a1e11f4",
    (3, "A", "all", 5): "385a92c3dc5314ee",
    (2, "D", "shape", 42): "fe88b38a03dba5bd",
}
PAPER_POSE_FINGERPRINTS = {"A": "f55eee00874b241e", "C": "cb29f1d9d93da575"}


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def _randomised(task: int, layout: str, distractors: str, seed: int):  # noqa: ANN202
    return build_scene(task, layout, distractors, seed, protocol="randomised")


# ----------------------------------------------------------------------------- paper: unchanged
@pytest.mark.parametrize(("task", "layout", "distractors", "seed"), sorted(PAPER_FINGERPRINTS))
def test_paper_scene_matches_its_fingerprint_from_before_the_protocols(
    task: int, layout: str, distractors: str, seed: int
) -> None:
    scene = build_scene(task, layout, distractors, seed)
    assert scene.protocol == "paper" and scene.disturbance is None and scene.resamples == 0
    assert build_scene(task, layout, distractors, seed, protocol="paper").model_dump() == scene.model_dump()
    document = scene.model_dump_json(exclude=NEW_SCENE_FIELDS).encode()
    assert _sha(document) == PAPER_FINGERPRINTS[(task, layout, distractors, seed)]


@pytest.mark.parametrize("layout", sorted(PAPER_POSE_FINGERPRINTS))
def test_paper_episode_poses_match_their_fingerprint(layout: str) -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (150, 2)).astype(np.float32)
    env = HarbourEnv(EnvConfig(layout=layout, compute_shortest_path=False))
    assert env.config.protocol == "paper"
    _, info = env.reset(seed=42, options={"task": 2})
    poses = [info["pose"]]
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        poses.append(info["pose"])
        if terminated or truncated:
            break
    assert _sha(np.asarray(poses, dtype=np.float64).tobytes()) == PAPER_POSE_FINGERPRINTS[layout]
    assert env.dynamics.disturbance_velocity == (0.0, 0.0)


# ----------------------------------------------------------------------------- randomised: spread
def test_twenty_randomised_snapshots_spread_the_target_and_the_start_heading() -> None:
    positions, headings = [], []
    for seed in range(20):
        config = SnapshotConfig(task=1, seed=seed, protocol="randomised", out=Path("."), camera=SMALL)
        _, truth, pose = snapshot(config)
        document = truth.to_json()
        target = next(o for o in document["objects"] if o["id"] == document["target_id"])
        positions.append(target["position_m"])
        headings.append(document["ego"]["heading_rad"])
        assert document["ego"]["heading_rad"] == pytest.approx(pose[2], abs=1e-4)
    spread = max(math.dist(a, b) for a, b in itertools.combinations(positions, 2))
    assert spread >= 10.0, positions
    # relative to the basin axis (north), within +-90 deg, spanning at least 90 deg
    relative = [math.degrees(math.remainder(h - math.pi / 2, 2 * math.pi)) for h in headings]
    assert all(abs(r) <= 90.0 + 1e-6 for r in relative)
    assert max(relative) - min(relative) >= 90.0, relative


def test_cli_snapshot_protocol_writes_positions_and_the_start_pose(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "snap"
    args = ["sim", "snapshot", "--task", "2", "--layout", "C", "--distractors", "all", "--seed", "4"]
    main([*args, "--protocol", "randomised", "--width", "320", "--height", "240", "--out", str(out)])
    truth = json.loads((out / "truth.json").read_text())
    scene = _randomised(2, "C", "all", 4)
    assert truth["ego"] == pytest.approx(
        dict(zip(("east", "north", "heading_rad"), scene.start_pose, strict=True)), abs=1e-4
    )
    for entry in truth["objects"]:
        assert entry["position_m"] == pytest.approx(list(scene.get(entry["id"]).position(0.0)), abs=1e-3)
    assert "large_green_buoy" in capsys.readouterr().out


# ----------------------------------------------------------------------------- randomised: feasible
def _static_items(scene) -> list[tuple[str, object]]:  # noqa: ANN001
    return [(o.id, o.footprint()) for o in scene.objects if not o.moving]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_randomised_episode_is_feasible_spaced_and_overlap_free(layout: str) -> None:
    cfg = load_world().randomised
    assert cfg is not None
    spec = cfg.layouts[layout]
    fixed = set(spec.fixed)
    for seed in range(30):
        task, distractors = 1 + seed % 3, ("none", "all", "colour", "semantic", "shape")[seed % 5]
        scene = _randomised(task, layout, distractors, seed)
        assert scene.protocol == "randomised" and scene.layout == layout
        where = (layout, seed, task, distractors)
        water = scene.water_polygon
        structures = [s.geometry for s in scene.structures]
        static = _static_items(scene)
        # nothing overlaps: footprints inside the water, off the structures and off each other
        for object_id, footprint in static:
            assert (
                water.buffer(-cfg.structure_clearance_m + 1e-6).contains(footprint) or object_id in fixed
            ), where
            assert all(not footprint.intersects(g) for g in structures), (where, object_id)
        candidates = set(scene.candidate_ids) | {scene.target_id}
        for (id_a, a), (id_b, b) in itertools.combinations(static, 2):
            if id_a in fixed and id_b in fixed:
                continue  # the layout file's own placements
            gap = a.distance(b)
            assert gap >= cfg.min_spacing_m - 1e-6, (where, id_a, id_b, gap)
            if id_a in candidates and id_b in candidates:
                regions = gap - scene.get(id_a).standoff_m - scene.get(id_b).standoff_m
                assert regions >= cfg.candidate_gap_m - 1e-6, (where, id_a, id_b, regions)
        for mover in (o for o in scene.objects if o.moving):
            assert cfg.traffic_speed_mps[0] <= mover.speed_mps <= cfg.traffic_speed_mps[1]
            period = (
                sum(
                    math.dist(p, q)
                    for p, q in zip(mover.route, mover.route[1:] + mover.route[:1], strict=True)
                )
                / mover.speed_mps
            )
            for t in np.linspace(0.0, period, 40):
                footprint = mover.footprint(float(t))
                assert water.contains(footprint), (where, mover.id, t)
                assert all(not footprint.intersects(g) for _, g in static), (where, mover.id, t)
                assert all(not footprint.intersects(g) for g in structures), (where, mover.id, t)
        # the start: clear, heading within +-90 deg of the basin axis
        east, north, heading = scene.start_pose
        start = Point(east, north)
        assert all(start.distance(g) >= cfg.start_clearance_m - 1e-6 for _, g in static if _ not in fixed)
        axis = math.radians(spec.basin_axis_deg)
        assert abs(math.remainder(heading - axis, 2 * math.pi)) <= math.radians(cfg.heading_range_deg) + 1e-9
        for obj in scene.objects:
            if obj.role == "target_candidate":
                reach = math.dist((east, north), obj.position())
                assert cfg.target_distance_m[0] <= reach <= cfg.target_distance_m[1], (where, obj.id)
        # a reference path exists: free at the hull's radius, from the start into the target's region
        route = scene.reference_route
        free, goal = scene_free_space(scene, 0.8)
        assert math.dist(route[0], (east, north)) < 1e-6, where
        assert goal.buffer(0.05).contains(Point(route[-1])), where
        assert free.buffer(1e-6).covers(LineString(route)), where
        assert LineString(route).length <= cfg.feasibility.max_path_m
        assert target_in_view(scene, route, cfg), where
        # and the environment accepts the episode
        env = HarbourEnv(EnvConfig(layout=layout, protocol="randomised", compute_shortest_path=False))
        env.reset(seed=seed, options={"task": task, "distractors": distractors})
        assert env.scene.model_dump() == scene.model_dump()


def test_distractors_may_stand_on_the_approach() -> None:
    # Unlike `paper`, nothing keeps Exp-3 distractors off the direct approach: the policy must
    # steer round them. Some seeds put one within 1.5 m of the straight line to the target.
    on_the_way = 0
    for seed in range(40):
        scene = _randomised(1 + seed % 3, "A", "all", seed)
        target = scene.target()
        approach = LineString([scene.start_pose[:2], target.position()]).difference(target.standoff_region())
        distractors = [o for o in scene.objects if o.role == "distractor"]
        assert len(distractors) == 3
        on_the_way += any(approach.distance(o.standoff_region()) < 1.5 for o in distractors)
    assert on_the_way >= 2


# ----------------------------------------------------------------------------- randomised: seeded
def test_same_seed_same_randomised_scene_and_seeds_differ() -> None:
    a = _randomised(2, "B", "all", 11)
    assert a.model_dump() == _randomised(2, "B", "all", 11).model_dump()
    b = _randomised(2, "B", "all", 12)
    assert a.start_pose != b.start_pose
    assert a.get("large_green_buoy").position() != b.get("large_green_buoy").position()
    traffic_a = next(o for o in a.objects if o.moving)
    traffic_b = next(o for o in b.objects if o.moving)
    assert (traffic_a.route, traffic_a.speed_mps) != (traffic_b.route, traffic_b.speed_mps)
    # another layout draws its own placements for the same seed
    c = _randomised(2, "C", "all", 11)
    assert a.get("large_green_buoy").position() != c.get("large_green_buoy").position()


def test_a_seeds_start_and_targets_do_not_depend_on_the_task_or_distractors() -> None:
    compared = 0
    for seed in range(8):
        scenes = [_randomised(task, "A", d, seed) for task, d in ((1, "none"), (2, "colour"), (3, "all"))]
        if any(s.resamples for s in scenes):
            continue  # a resample of one of them draws another world
        compared += 1
        for other in scenes[1:]:
            assert other.start_pose == scenes[0].start_pose
            for object_id in ("magenta_floating_marker", "large_green_buoy", "yellow_patrol_boat"):
                assert other.get(object_id).model_dump() == scenes[0].get(object_id).model_dump()
    assert compared >= 4


def test_targets_move_between_episodes_far_more_than_paper_jitter() -> None:
    for layout in LAYOUTS:
        spots = [_randomised(3, layout, "none", seed).target().position() for seed in range(10)]
        assert max(math.dist(a, b) for a, b in itertools.combinations(spots, 2)) > 20.0, layout
        paper = [build_scene(3, layout, "none", seed).target().position() for seed in range(10)]
        assert max(math.dist(a, b) for a, b in itertools.combinations(paper, 2)) < 1.5, layout


# ----------------------------------------------------------------------------- env, disturbances
def test_check_env_passes_with_the_randomised_protocol() -> None:
    from gymnasium.utils.env_checker import check_env

    config = EnvConfig(protocol="randomised", layout="C", max_episode_steps=60, compute_shortest_path=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        check_env(HarbourEnv(config), skip_render_check=True)


def test_randomised_episodes_turn_wind_and_current_on_and_report_the_scene() -> None:
    cfg = load_world().randomised
    assert cfg is not None
    env = HarbourEnv(EnvConfig(protocol="randomised", max_episode_steps=15))
    drifts = []
    for seed in (3, 4):
        env.reset(seed=seed, options={"task": 1})
        current = math.hypot(*env.dynamics.current_mps)
        assert cfg.disturbance.current_mps[0] - 1e-9 <= current <= cfg.disturbance.current_mps[1] + 1e-9
        wind = math.hypot(*env.dynamics.wind_drift_mps) / cfg.disturbance.wind_drift_coeff
        assert cfg.disturbance.wind_mps[0] - 1e-6 <= wind <= cfg.disturbance.wind_mps[1] + 1e-6
        drifts.append(env.dynamics.disturbance_velocity)
        info: dict = {}
        for _ in range(15):
            _, _, terminated, truncated, info = env.step(np.array([0.0, 0.0], np.float32))
            if terminated or truncated:
                break
        assert info["outcome"] == "timeout"
        scene = env.scene
        assert info["protocol"] == "randomised"
        assert info["start_pose"] == pytest.approx(list(scene.start_pose), abs=1e-3)
        assert set(info["placements"]) == {o.id for o in scene.objects}
        for obj in scene.objects:
            assert info["placements"][obj.id] == pytest.approx(list(obj.pose(0.0)), abs=1e-3)
        assert info["current_mps"] == pytest.approx(list(env.dynamics.current_mps), abs=1e-4)
        # at rest the ASV drifts with the current and the wind
        east, north, _ = env.dynamics.state.pose
        assert math.dist((east, north), scene.start_pose[:2]) > 0.05
    assert drifts[0] != drifts[1]
    json.dumps(info)  # the record is plain JSON


def test_paper_episode_end_info_carries_the_placements_too() -> None:
    env = HarbourEnv(EnvConfig(max_episode_steps=3, compute_shortest_path=False))
    env.reset(seed=0, options={"task": 2})
    info: dict = {}
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([0.0, 0.2], np.float32))
    assert info["protocol"] == "paper" and info["current_mps"] == [0.0, 0.0]
    assert info["placements"]["large_green_buoy"][:2] == pytest.approx(
        list(env.scene.get("large_green_buoy").position()), abs=1e-3
    )


# ----------------------------------------------------------------------------- configuration
def test_bad_protocol_is_a_config_error_naming_it(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="protocol 'harbour' is unknown"):
        build_scene(1, "A", protocol="harbour")
    with pytest.raises(ConfigError, match="protocol"):
        validate(EnvConfig, {"protocol": "harbour"}, "env")
    with pytest.raises(ConfigError, match="protocol"):
        validate(SnapshotConfig, {"task": 1, "out": ".", "protocol": "harbour"}, "snapshot")
    with pytest.raises(ConfigError, match="protocol"):
        build_config(None, {"protocol": "harbour"})
    with pytest.raises(SystemExit) as info:
        main(["sim", "snapshot", "--protocol", "harbour", "--out", str(tmp_path / "x")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "protocol" in err and "harbour" in err and len(err.splitlines()) == 1


def test_service_runs_the_configured_protocol() -> None:
    config = build_config(None, {"protocol": "randomised", "layout": "B"})
    assert config.protocol == "randomised"
    service = SimService(SimServiceConfig(protocol="randomised", layout="B", seed=3))
    assert service.env.config.protocol == "randomised"
    service.env.reset(seed=3, options={"task": 1})
    assert service.env.scene.model_dump() == _randomised(1, "B", "none", 3).model_dump()


def _copy_world(tmp_path: Path) -> Path:
    world = tmp_path / "world"
    shutil.copytree(DATA_DIR, world)
    return world


def test_world_without_the_randomised_file_builds_paper_only(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    (world / RANDOMISED_FILE).unlink()
    assert build_scene(1, "A", world_dir=world).model_dump() == build_scene(1, "A").model_dump()
    with pytest.raises(ConfigError, match=f"no {RANDOMISED_FILE}"):
        build_scene(1, "A", world_dir=world, protocol="randomised")


def test_layout_without_an_entry_or_an_impossible_range_is_a_config_error(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    shutil.copy(world / "layouts" / "A.yaml", world / "layouts" / "E.yaml")
    path = world / "layouts" / "E.yaml"
    path.write_text(path.read_text().replace("name: A", "name: E"))
    build_scene(1, "E", world_dir=world)  # paper needs no entry
    with pytest.raises(ConfigError, match="no entry for layout 'E'"):
        build_scene(1, "E", world_dir=world, protocol="randomised")
    path = world / RANDOMISED_FILE
    path.write_text(
        path.read_text().replace("target_distance_m: [15.0, 75.0]", "target_distance_m: [400.0, 500.0]")
    )
    with pytest.raises(ConfigError, match="layout A: no feasible randomised episode for task 1") as info:
        build_scene(1, "A", world_dir=world, protocol="randomised")
    assert "magenta_floating_marker" in str(info.value) and "\n" not in str(info.value)


def test_bad_randomised_file_names_file_and_field(tmp_path: Path) -> None:
    world = _copy_world(tmp_path)
    path = world / RANDOMISED_FILE
    text = path.read_text()
    path.write_text(text.replace("current_mps: [0.05, 0.25]", "current_mps: [0.3, 0.1]"))
    with pytest.raises(ConfigError, match="randomised.yaml.*current_mps"):
        build_scene(1, "A", world_dir=world)
    path.write_text(
        text.replace("fixed: [gate_red_buoy, gate_green_buoy,", "fixed: [gate_red_buoyy, gate_green_buoy,")
    )
    with pytest.raises(ConfigError, match="layouts.A.fixed names 'gate_red_buoyy'"):
        build_scene(1, "A", world_dir=world)


def test_scene_files_include_the_randomised_file_only_under_that_protocol() -> None:
    paper = scene_files("B", "none")
    assert DATA_DIR / "layouts" / "B.yaml" in paper and DATA_DIR / RANDOMISED_FILE not in paper
    assert DATA_DIR / RANDOMISED_FILE in scene_files("B", "all", "randomised")
    assert DATA_DIR / "distractors.yaml" in scene_files("B", "all", "randomised")
