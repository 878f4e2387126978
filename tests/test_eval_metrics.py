"""Each metric of paper section 4.3 on hand-made episode logs with known answers."""

from __future__ import annotations

import math

import pytest

from services.geometry import iou
from sgnav.evaluation import metrics
from sgnav.evaluation.episodes import (
    DistractorRef,
    EpisodeRecord,
    RefreshRecord,
    box_from_z,
    identify,
    selected_object,
)

TARGET = (100.0, 100.0, 140.0, 140.0)
ELSEWHERE = (10.0, 10.0, 30.0, 30.0)


def refresh(grounded=TARGET, target=TARGET, visible=1.0, matched="T", step=0) -> RefreshRecord:
    return RefreshRecord(
        step=step,
        grounded_box=grounded,
        target_box=target,
        target_visible_fraction=visible,
        matched_id=matched if grounded is not None else None,
    )


def episode(outcome="success", refreshes=(), time_s=30.0, path=50.0, ref=40.0, **kw) -> EpisodeRecord:
    fields = dict(
        key="k",
        experiment_cell="c",
        method="sgnav",
        task=1,
        description="Go to the magenta target point.",
        policy_seed=0,
        episode_index=0,
        episode_seed=0,
        target_id="T",
        outcome=outcome,
        steps=int(time_s * 10),
        completion_time_s=time_s,
        path_length_m=path,
        shortest_path_m=ref,
        refreshes=list(refreshes),
    )
    fields.update(kw)
    return EpisodeRecord(**fields)


def test_iou_and_identify():
    assert iou(TARGET, TARGET) == 1.0
    assert iou(TARGET, ELSEWHERE) == 0.0
    # half-overlapping 40x40 boxes: inter 800, union 2400
    assert iou((0, 0, 40, 40), (20, 0, 60, 40)) == pytest.approx(1 / 3)
    boxes = {"T": TARGET, "D": (102.0, 100.0, 142.0, 140.0), "far": ELSEWHERE}
    # the instructed target wins when it matches, even if a distractor overlaps as much
    assert identify((101.0, 100.0, 141.0, 140.0), boxes, "T") == "T"
    assert identify((10.0, 10.0, 31.0, 30.0), boxes, "T") == "far"
    assert identify((300.0, 300.0, 310.0, 310.0), boxes, "T") is None
    assert identify(None, boxes, "T") is None


def test_box_from_z_only_fresh_valid_states():
    z = [1.0, 0.5, 0.5, 0.25, 0.5, 0.125, 0.9, 0.0]
    assert box_from_z(z, 320, 240) == pytest.approx((120.0, 60.0, 200.0, 180.0))
    assert box_from_z([*z[:7], 0.2], 320, 240) is None  # cached (aged) state: nothing grounded now
    assert box_from_z([0.0] * 7 + [1.0], 320, 240) is None


def test_success_rate():
    eps = [episode("success"), episode("timeout"), episode("collision"), episode("success")]
    assert metrics.success_rate(eps) == metrics.MetricValue(50.0, 4)
    assert metrics.success_rate([]).value is None


def test_semantic_target_accuracy_rules():
    r = [
        refresh(),  # correct
        refresh(grounded=ELSEWHERE, matched="D"),  # wrong box
        refresh(grounded=None),  # target visible, nothing grounded: wrong
        refresh(grounded=None, target=None, visible=0.0),  # not visible, nothing grounded: not counted
        refresh(grounded=ELSEWHERE, target=None, visible=0.0, matched=None),  # box while invisible: wrong
        refresh(grounded=None, visible=0.1),  # barely visible (below fraction): not counted
        refresh(grounded=None, target=(0.0, 0.0, 2.0, 9.0)),  # 2 px wide: not visible, not counted
        refresh(grounded=(101.0, 101.0, 141.0, 141.0), visible=0.1),  # partial target, good box: correct
    ]
    assert [metrics.refresh_correct(x) for x in r] == [True, False, False, None, False, None, None, True]
    # pooled over episodes: 2 correct of 5 evaluated here, plus 3 of 3 in the second episode
    value = metrics.semantic_target_accuracy([episode(refreshes=r), episode(refreshes=[refresh()] * 3)])
    assert value == metrics.MetricValue(100.0 * 5 / 8, 8)


def test_grounding_accuracy_uses_first_evaluated_refresh():
    invisible = refresh(grounded=None, target=None, visible=0.0)
    eps = [
        episode(refreshes=[refresh(), refresh(grounded=ELSEWHERE)]),  # first correct
        episode(refreshes=[invisible, refresh(grounded=ELSEWHERE), refresh()]),  # first evaluated wrong
        episode(refreshes=[invisible, invisible]),  # never evaluable: left out
        episode(refreshes=[invisible, refresh()]),  # correct
    ]
    assert metrics.grounding_accuracy(eps) == metrics.MetricValue(100.0 * 2 / 3, 3)


def test_selected_object_majority_and_tie_break():
    ep = episode(refreshes=[refresh(matched="D"), refresh(matched="T"), refresh(matched="D")])
    assert selected_object(ep) == "D"
    tie = episode(refreshes=[refresh(matched="D"), refresh(matched="T")])
    assert selected_object(tie) == "T"  # the later one
    none_grounded = episode(refreshes=[refresh(grounded=None)])
    assert selected_object(none_grounded) is None
    background = episode(refreshes=[refresh(grounded=ELSEWHERE, matched=None)] * 2 + [refresh()])
    assert selected_object(background) is None


def test_wrong_target_and_correct_target_rates():
    eps = [
        episode("success", refreshes=[refresh()]),  # correct target
        episode("wrong_target", wrong_target_id="D", refreshes=[refresh()]),  # reached D: wrong
        episode("timeout", refreshes=[refresh(matched="D")] * 2),  # selected D: wrong
        episode("timeout", refreshes=[refresh(grounded=None)]),  # nothing selected: neither
        episode("collision", refreshes=[refresh()] * 3),  # selected T, not reached: correct
    ]
    assert metrics.wrong_target_rate(eps) == metrics.MetricValue(40.0, 5)
    assert metrics.correct_target_rate(eps) == metrics.MetricValue(40.0, 5)


def test_distractor_rejection_rate_pooled_and_per_kind():
    refs = [DistractorRef(id="C", kind="colour"), DistractorRef(id="S", kind="shape")]
    eps = [
        episode("success", refreshes=[refresh()], distractor_refs=refs),  # both rejected
        episode("wrong_target", wrong_target_id="C", distractor_refs=refs),  # C reached
        episode("timeout", refreshes=[refresh(matched="S")], distractor_refs=refs),  # S selected
        episode("success", refreshes=[refresh()], distractor_refs=refs[:1]),  # C rejected
    ]
    assert metrics.distractor_rejection_rate(eps) == metrics.MetricValue(100.0 * 5 / 7, 7)
    assert metrics.distractor_rejection_rate(eps, "colour") == metrics.MetricValue(75.0, 4)
    assert metrics.distractor_rejection_rate(eps, "shape") == metrics.MetricValue(100.0 * 2 / 3, 3)
    assert metrics.distractor_rejection_rate(eps, "semantic").value is None


def test_collision_rate():
    eps = [episode("collision"), episode("success"), episode("out_of_bounds"), episode("timeout")]
    assert metrics.collision_rate(eps) == metrics.MetricValue(25.0, 4)


def test_completion_time_over_successes_only():
    eps = [episode("success", time_s=20.0), episode("success", time_s=40.0), episode("timeout", time_s=60.0)]
    assert metrics.completion_time(eps) == metrics.MetricValue(30.0, 2)
    assert metrics.completion_time([episode("timeout")]) == metrics.MetricValue(None, 0)


def test_path_efficiency_over_successes_only():
    eps = [
        episode("success", path=50.0, ref=40.0),  # 0.8
        episode("success", path=40.0, ref=40.0),  # 1.0
        episode("collision", path=10.0, ref=40.0),  # not a success
        episode("success", path=30.0, ref=None),  # no reference path: not counted
    ]
    value = metrics.path_efficiency(eps)
    assert value.value == pytest.approx(0.9) and value.n == 2
    assert metrics.path_efficiency([episode("timeout")]).value is None


def test_aggregate_is_mean_and_sample_std_over_seeds():
    # the paper's "0.3 +- 0.6" for one collision in 300 episodes over three seeds
    agg = metrics.aggregate(
        [metrics.MetricValue(0.0, 100), metrics.MetricValue(0.0, 100), metrics.MetricValue(1.0, 100)]
    )
    assert agg.mean == pytest.approx(1 / 3) and agg.std == pytest.approx(math.sqrt(1 / 3))
    assert agg.n == 300 and agg.seeds == 3
    # N/A seeds (no success) are left out of mean and std; a single seed has no std
    one = metrics.aggregate([metrics.MetricValue(None, 0), metrics.MetricValue(150.0, 3)])
    assert (one.mean, one.std, one.n, one.seeds) == (150.0, None, 3, 1)
    assert metrics.aggregate([metrics.MetricValue(None, 0)]).mean is None


def test_compute_by_name_covers_every_paper_metric():
    by_seed = [[episode("success")], [episode("timeout")]]
    assert metrics.compute("SR", by_seed).mean == 50.0
    assert set(metrics.METRICS) >= {
        "SR",
        "STA",
        "GA",
        "WTR",
        "CTR",
        "DRR",
        "ColR",
        "CT",
        "PE",
        "DRR_colour",
        "DRR_shape",
        "DRR_semantic",
    }


def test_path_efficiency_is_the_mean_of_the_rollouts_per_episode_figure():
    """PE has one definition: the metric averages sim_service.rollout.path_efficiency over episodes
    (the figure the demo prints for its episode)."""
    from sim_service.rollout import path_efficiency

    cases = [
        ("success", 50.0, 40.0),
        ("success", 1e-9, 0.0),  # no travelled path
        ("collision", 10.0, 40.0),
        ("success", 3.0, None),  # no reference path
    ]
    for outcome, path, ref in cases:
        one = metrics.path_efficiency([episode(outcome, path=path, ref=ref)]).value
        assert one == path_efficiency(outcome, path, ref)
