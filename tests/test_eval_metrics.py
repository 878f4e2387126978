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
    grounded_ids,
    identify,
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


#: The three visibility cases of the STA rule, by the target's ground truth alone.
OUT_OF_VIEW = dict(target=None, visible=0.0)
MARGINAL_FRACTION = dict(visible=0.1)  # a true box, but below VISIBLE_MIN_FRACTION
MARGINAL_SIZE = dict(target=(0.0, 0.0, 2.0, 9.0))  # 2 px wide: below VISIBLE_MIN_SIDE_PX


def test_target_visibility_from_the_ground_truth_alone():
    assert metrics.target_visibility(refresh()) == "visible"
    assert metrics.target_visibility(refresh(**OUT_OF_VIEW)) == "out_of_view"
    assert metrics.target_visibility(refresh(target=TARGET, visible=0.0)) == "out_of_view"
    assert metrics.target_visibility(refresh(**MARGINAL_FRACTION)) == "marginal"
    assert metrics.target_visibility(refresh(**MARGINAL_SIZE)) == "marginal"
    # exactly at the thresholds: visible
    at = refresh(target=(0.0, 0.0, metrics.VISIBLE_MIN_SIDE_PX, 9.0), visible=metrics.VISIBLE_MIN_FRACTION)
    assert metrics.target_visibility(at) == "visible"
    # what was grounded never changes the case
    for grounded in (None, TARGET, ELSEWHERE):
        assert metrics.target_visibility(refresh(grounded=grounded, **MARGINAL_FRACTION)) == "marginal"


def test_semantic_target_accuracy_rules():
    r = [
        refresh(),  # visible, grounded on the target: correct
        refresh(grounded=ELSEWHERE, matched="D"),  # visible, another box: wrong
        refresh(grounded=None),  # visible, nothing grounded: wrong
        refresh(grounded=(100.0, 100.0, 140.0, 200.0), matched=None),  # IoU 0.4 < 0.5: wrong
        refresh(grounded=None, **OUT_OF_VIEW),  # out of view, nothing grounded: correct
        refresh(grounded=ELSEWHERE, matched="D", **OUT_OF_VIEW),  # out of view, a box: wrong
        refresh(grounded=None, **MARGINAL_FRACTION),  # marginal: not counted
        refresh(grounded=None, **MARGINAL_SIZE),  # marginal: not counted
    ]
    assert [metrics.refresh_correct(x) for x in r] == [True, False, False, False, True, False, None, None]
    # pooled over episodes: 2 correct of 6 counted here, plus 3 of 3 in the second episode
    value = metrics.semantic_target_accuracy([episode(refreshes=r), episode(refreshes=[refresh()] * 3)])
    assert value == metrics.MetricValue(100.0 * 5 / 9, 9)


def test_sta_treats_a_hard_refresh_alike_whatever_was_grounded():
    """The asymmetry of the old rule: a hard-to-see refresh entered K only when it was grounded
    correctly. Now K follows from the truth: grounded right, wrong or not at all, a marginal refresh
    is left out, and a visible one is counted either way."""
    easy = [refresh()] * 3
    for hard in (MARGINAL_FRACTION, MARGINAL_SIZE):
        box = TARGET if "target" not in hard else hard["target"]
        grounded_right = refresh(grounded=box, **hard)
        grounded_wrong = refresh(grounded=ELSEWHERE, matched="D", **hard)
        not_grounded = refresh(grounded=None, **hard)
        values = {
            metrics.semantic_target_accuracy([episode(refreshes=[*easy, r])])
            for r in (grounded_right, grounded_wrong, not_grounded)
        }
        assert values == {metrics.MetricValue(100.0, 3)}
    # a visible refresh is in K whether it was grounded correctly or not at all
    hit = metrics.semantic_target_accuracy([episode(refreshes=[*easy, refresh()])])
    miss = metrics.semantic_target_accuracy([episode(refreshes=[*easy, refresh(grounded=None)])])
    assert (hit.n, miss.n) == (4, 4) and (hit.value, miss.value) == (100.0, 75.0)


def test_grounding_accuracy_uses_the_first_visible_refresh():
    out_of_view = refresh(grounded=None, **OUT_OF_VIEW)
    marginal_hit = refresh(**MARGINAL_FRACTION)
    eps = [
        episode(refreshes=[refresh(), refresh(grounded=ELSEWHERE)]),  # first visible correct
        episode(refreshes=[out_of_view, refresh(grounded=ELSEWHERE), refresh()]),  # first visible wrong
        episode(refreshes=[out_of_view, marginal_hit]),  # never visible: left out
        episode(refreshes=[marginal_hit, out_of_view, refresh()]),  # correct
        episode(refreshes=[refresh(grounded=None), refresh()]),  # visible, nothing grounded: wrong
    ]
    assert metrics.grounding_accuracy(eps) == metrics.MetricValue(100.0 * 2 / 4, 4)


def test_grounded_ids_by_the_truth():
    ep = episode(
        refreshes=[
            refresh(matched="D"),
            refresh(matched="T"),
            refresh(grounded=ELSEWHERE, matched=None),  # a box on no object
            refresh(grounded=None),
        ]
    )
    assert grounded_ids(ep) == {"D", "T"}
    assert grounded_ids(episode(refreshes=[refresh(grounded=None)])) == set()


def test_wrong_target_rate_is_selected_or_reached():
    eps = [
        episode("success", refreshes=[refresh()] * 4),  # right all along
        episode("wrong_target", wrong_target_id="D", refreshes=[refresh()]),  # reached D
        # one refresh of twenty on another object is a wrong selection (no majority vote)
        episode("success", refreshes=[refresh()] * 19 + [refresh(grounded=ELSEWHERE, matched="D")]),
        episode("wrong_target", wrong_target_id="D", refreshes=[refresh(matched="D")]),  # both
        episode("timeout", refreshes=[refresh(grounded=None)]),  # nothing grounded: neither
        episode("timeout", refreshes=[refresh(grounded=ELSEWHERE, matched=None)]),  # background box
        # out of view, another object grounded: selected whatever the target's visibility
        episode("collision", refreshes=[refresh(grounded=ELSEWHERE, matched="D", **OUT_OF_VIEW)]),
        episode("success", refreshes=[refresh(matched="D", **MARGINAL_FRACTION)]),  # marginal, on D
    ]
    assert [metrics.wrong_target_selected(e) for e in eps] == [0, 0, 1, 1, 0, 0, 1, 1]
    assert [metrics.wrong_target_reached(e) for e in eps] == [0, 1, 0, 1, 0, 0, 0, 0]
    assert metrics.wrong_target_rate(eps) == metrics.MetricValue(100.0 * 5 / 8, 8)
    assert metrics.wrong_target_selected_rate(eps) == metrics.MetricValue(50.0, 8)
    assert metrics.wrong_target_reached_rate(eps) == metrics.MetricValue(25.0, 8)
    assert metrics.compute("WTR_selected", [eps]).mean == 50.0
    assert metrics.compute("WTR_reached", [eps]).mean == 25.0


def test_correct_target_rate():
    eps = [
        episode("success", refreshes=[refresh()]),  # reached and grounded: correct
        episode("success"),  # reached, nothing grounded (a blind method): correct
        episode("collision", refreshes=[refresh()] * 3),  # grounded, not reached, no wrong: correct
        episode("wrong_target", wrong_target_id="D", refreshes=[refresh()]),  # reached D: not
        episode("success", refreshes=[refresh(), refresh(matched="D")]),  # also selected D: not
        episode("timeout", refreshes=[refresh(grounded=None)]),  # neither found nor wrong: not
    ]
    assert metrics.correct_target_rate(eps) == metrics.MetricValue(50.0, 6)
    # CTR + WTR <= 100, equal when every episode found something
    assert metrics.correct_target_rate(eps).value + metrics.wrong_target_rate(eps).value <= 100.0


def test_distractor_rejection_rate_pooled_and_per_kind():
    refs = [DistractorRef(id="C", kind="colour"), DistractorRef(id="S", kind="shape")]
    eps = [
        episode("success", refreshes=[refresh()], distractor_refs=refs),  # both rejected
        episode("wrong_target", wrong_target_id="C", distractor_refs=refs),  # C reached
        episode("timeout", refreshes=[refresh(matched="S")], distractor_refs=refs),  # S grounded once
        episode("success", refreshes=[refresh()], distractor_refs=refs[:1]),  # C rejected
    ]
    assert metrics.distractor_rejection_rate(eps) == metrics.MetricValue(100.0 * 5 / 7, 7)
    assert metrics.distractor_rejection_rate(eps, "colour") == metrics.MetricValue(75.0, 4)
    assert metrics.distractor_rejection_rate(eps, "shape") == metrics.MetricValue(100.0 * 2 / 3, 3)
    assert metrics.distractor_rejection_rate(eps, "semantic").value is None


def test_drr_counts_every_refresh_not_a_majority():
    """A distractor grounded at one refresh of many is not rejected (the old majority vote let it
    pass), also when the target was reached in the end."""
    refs = [DistractorRef(id="C", kind="colour")]
    once = episode("success", refreshes=[refresh()] * 9 + [refresh(matched="C")], distractor_refs=refs)
    assert metrics.distractor_rejection_rate([once]) == metrics.MetricValue(0.0, 1)
    # a box on the distractor's spot that matches no object (IoU < 0.5) does not count against it
    near = episode("success", refreshes=[refresh(grounded=ELSEWHERE, matched=None)], distractor_refs=refs)
    assert metrics.distractor_rejection_rate([near]) == metrics.MetricValue(100.0, 1)
    # reached another object: only that one is not rejected
    two = [DistractorRef(id="C", kind="colour"), DistractorRef(id="X", kind="other_target")]
    reached = episode("wrong_target", wrong_target_id="X", distractor_refs=two)
    assert metrics.distractor_rejection_rate([reached]) == metrics.MetricValue(50.0, 2)


def test_exp3_and_exp5_drr_count_their_own_distractors():
    refs = [
        DistractorRef(id="C", kind="colour"),
        DistractorRef(id="S", kind="semantic"),
        DistractorRef(id="X", kind="other_target"),
        DistractorRef(id="L1", kind="lookalike"),
        DistractorRef(id="L2", kind="lookalike"),
    ]
    # grounded a look-alike once, reached the other target
    ep = episode("wrong_target", wrong_target_id="X", refreshes=[refresh(matched="L1")], distractor_refs=refs)
    # Exp 3: C, S, X -> X reached: 2 of 3; look-alikes are not Exp 3's distractors
    assert metrics.compute("DRR", [[ep]]).mean == pytest.approx(100.0 * 2 / 3)
    assert metrics.compute("DRR", [[ep]]).n == 3
    # Exp 5: X and the look-alikes -> X reached, L1 grounded: 1 of 3
    assert metrics.compute("DRR_lookalike", [[ep]]).mean == pytest.approx(100.0 / 3)
    from sgnav.evaluation.experiments import EXPERIMENTS

    assert EXPERIMENTS["exp5"].metric_key("DRR") == "DRR_lookalike"
    assert EXPERIMENTS["exp3"].metric_key("DRR") == "DRR"


def test_blind_methods_reduce_to_outcomes():
    """A method that grounds nothing: WTR is WTR_reached, CTR is SR, a distractor is rejected iff
    not reached."""
    refs = [DistractorRef(id="X", kind="other_target")]
    eps = [
        episode("success", distractor_refs=refs),
        episode("wrong_target", wrong_target_id="X", distractor_refs=refs),
        episode("timeout", distractor_refs=refs),
        episode("collision", distractor_refs=refs),
    ]
    assert (
        metrics.wrong_target_rate(eps)
        == metrics.wrong_target_reached_rate(eps)
        == metrics.MetricValue(25.0, 4)
    )
    assert metrics.correct_target_rate(eps) == metrics.success_rate(eps) == metrics.MetricValue(25.0, 4)
    assert metrics.distractor_rejection_rate(eps) == metrics.MetricValue(75.0, 4)
    assert metrics.semantic_target_accuracy(eps).value is None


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
        "WTR_selected",
        "WTR_reached",
        "CTR",
        "DRR",
        "DRR_lookalike",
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
