"""The breakdowns of Exp 1 and 4: the blocked / clear straight-route split (on records of real
rebuilt scenes) and how the failed episodes end."""

from __future__ import annotations

import pytest

from services.errors import ConfigError
from sgnav.evaluation.endings import ending_rows
from sgnav.evaluation.episodes import EpisodeRecord, RefreshRecord
from sgnav.evaluation.experiments import EXPERIMENTS
from sgnav.evaluation.groundings import grounding_rows
from sgnav.evaluation.report import _route_section
from sgnav.evaluation.routes import BLOCKED_SHARE, RouteSplit, route_rows
from sgnav.evaluation.tables import endings, groundings
from sim_service.world import build_scene

#: Training-range Task-1 scenes: the straight route of the first crosses the yellow patrol boat's
#: stand-off region (tests/test_sim_env.py pursues it), the others' are clear.
BLOCKED_SEED = 100_000_009
CLEAR_SEEDS = (100_000_010, 100_000_011, 100_000_012)
SGNAV_TASK1 = next(c for c in EXPERIMENTS["exp1"].cells if c.method == "sgnav" and c.task == 1)


def record(seed: int, outcome: str, index: int, policy_seed: int = 0, **changes) -> EpisodeRecord:
    scene = build_scene(1, "A", "none", seed, protocol="randomised")
    fields = dict(
        key=f"k/{index}",
        experiment_cell=SGNAV_TASK1.label(),
        method="sgnav",
        task=1,
        description=scene.descriptions["seen"],
        policy_seed=policy_seed,
        episode_index=index,
        episode_seed=seed,
        target_id=scene.target_id,
        outcome=outcome,
        wrong_target_id="yellow_patrol_boat" if outcome == "wrong_target" else None,
        steps=100,
        completion_time_s=10.0,
        path_length_m=40.0,
        protocol="randomised",
        start_pose=tuple(round(float(v), 3) for v in scene.start_pose),
        placements={k: tuple(v) for k, v in scene.placements().items()},
    )
    fields.update(changes)
    return EpisodeRecord(**fields)


def by_cell(records_by_seed: dict[int, list[EpisodeRecord]]):
    def episodes(cell, seed):
        return records_by_seed.get(seed, []) if cell == SGNAV_TASK1 else []

    return episodes


def test_the_split_counts_each_episode_by_its_rebuilt_scene_not_its_outcome() -> None:
    seed0 = [
        record(BLOCKED_SEED, "wrong_target", 0),
        record(CLEAR_SEEDS[0], "success", 1),
        record(CLEAR_SEEDS[1], "success", 2),
        record(CLEAR_SEEDS[2], "collision", 3),
    ]
    seed1 = [record(BLOCKED_SEED, "success", 0, 1), record(CLEAR_SEEDS[0], "timeout", 1, 1)]
    rows = {(r.setting, r.metric): r for r in route_rows(by_cell({0: seed0, 1: seed1}), (0, 1))}
    assert {r.method for r in route_rows(by_cell({0: seed0, 1: seed1}), (0, 1))} == {"sgnav"}
    share = rows[("layoutA", BLOCKED_SHARE)]
    assert (share.mean, share.n) == (pytest.approx((25.0 + 50.0) / 2), 6)
    assert rows[("layoutA|blocked", "SR")].mean == pytest.approx(50.0)  # 0 % and 100 % over two seeds
    assert rows[("layoutA|blocked", "WTR_reached")].mean == pytest.approx(50.0)
    assert rows[("layoutA|blocked", "SR")].n == 2
    clear_sr = rows[("layoutA|clear", "SR")]
    assert (clear_sr.mean, clear_sr.n) == (pytest.approx((200 / 3 + 0.0) / 2), 4)
    assert rows[("layoutA|clear", "ColR")].mean == pytest.approx((100 / 3 + 0.0) / 2)
    assert rows[("layoutA|clear", "timeout")].mean == pytest.approx((0.0 + 100.0) / 2)
    page = "\n".join(_route_section(list(rows.values())))
    assert "| Task 1, Layout A | SGNav | 37.5 ± 17.7 | 50.0 ± 70.7 |" in page


def test_a_record_whose_scene_the_simulator_no_longer_builds_is_refused() -> None:
    moved = record(CLEAR_SEEDS[0], "success", 0)
    placements = dict(moved.placements)
    east, north, heading = placements[moved.target_id]
    placements[moved.target_id] = (east + 1.0, north, heading)
    with pytest.raises(ConfigError, match=f"{moved.target_id} was placed at"):
        RouteSplit().blocked(moved.model_copy(update={"placements": placements}))
    with pytest.raises(ConfigError, match="its start"):
        RouteSplit().blocked(moved.model_copy(update={"start_pose": (0.0, 0.0, 0.0)}))


def test_a_run_without_blocked_scenes_says_so_instead_of_an_empty_split() -> None:
    rows = route_rows(by_cell({0: [record(CLEAR_SEEDS[0], "success", 0)]}), (0,))
    section = "\n".join(_route_section(rows))
    assert "No Exp-1 or Exp-4 scene of this run has its straight route blocked" in section
    assert "|" not in section


def test_endings_count_each_failure_by_the_object_the_simulator_named() -> None:
    clear = CLEAR_SEEDS[0]
    seed0 = [
        record(clear, "collision", 0, collision_id="gate_green_buoy"),
        record(clear, "collision", 1, collision_id="quay_west"),
        record(clear, "success", 2),
        record(clear, "timeout", 3),
    ]
    seed1 = [
        record(clear, "collision", 0, 1, collision_id="gate_green_buoy"),
        record(BLOCKED_SEED, "wrong_target", 1, 1),
        record(clear, "out_of_bounds", 2, 1),
    ]
    rows = ending_rows(by_cell({0: seed0, 1: seed1}), (0, 1))
    assert [(r.metric, r.mean, r.n) for r in rows] == [
        ("collision:gate_green_buoy", 2, 7),
        ("collision:quay_west", 1, 7),
        ("out_of_bounds", 1, 7),
        ("timeout", 1, 7),
        ("timeout:never_in_view", 1, 7),  # its record has no refresh at all
        ("wrong_target:yellow_patrol_boat", 1, 7),
    ]
    table = endings(rows)
    assert (
        "| Task 1, Layout A | SGNav | 6 / 7 | 3: gate_green_buoy 2, quay_west 1 "
        "| 1: yellow_patrol_boat 1 | 1 | 1 (1) |" in table
    )


def test_groundings_class_each_refresh_by_the_targets_truth_and_what_was_grounded() -> None:
    target = (100.0, 100.0, 140.0, 130.0)
    elsewhere = (10.0, 10.0, 30.0, 40.0)
    refreshes = [
        RefreshRecord(step=0, grounded_box=target, target_box=target, target_visible_fraction=0.9),  # right
        RefreshRecord(
            step=5,
            grounded_box=elsewhere,
            target_box=target,
            target_visible_fraction=0.9,
            matched_id="gate_green_buoy",
        ),  # another object with the target in view
        RefreshRecord(step=10, target_box=target, target_visible_fraction=0.1),  # marginal, nothing
        RefreshRecord(step=15, grounded_box=elsewhere, matched_id="gate_green_buoy"),  # out of view
        RefreshRecord(step=20, grounded_box=elsewhere),  # out of view, a box of no object
        RefreshRecord(step=25),  # out of view, nothing: right
    ]
    rows = grounding_rows(by_cell({0: [record(CLEAR_SEEDS[0], "success", 0, refreshes=refreshes)]}), (0,))
    count = {r.metric: r.mean for r in rows}
    assert {r.n for r in rows} == {6}
    assert (count["visible:target"], count["visible:other"], count["marginal:nothing"]) == (1, 1, 1)
    assert (count["out_of_view:other"], count["out_of_view:unmatched"], count["out_of_view:nothing"]) == (
        1,
        1,
        1,
    )
    assert count["other:gate_green_buoy"] == 2
    assert (
        "| Exp 1, Task 1, Layout A | 6 | 1 / 1 / 0 / 0 | 0 / 0 / 0 / 1 | 1 / 1 / 1 | 2: gate_green_buoy 2 |"
        in (groundings(rows))
    )
