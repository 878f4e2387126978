"""The metrics of paper section 4.3, computed from episode records and decided by the ground truth.

Every function takes the episodes of one method, setting and policy seed and returns a
:class:`MetricValue`: the value (rates in percent, CT in simulated seconds, PE a ratio) and its
denominator ``n``. :func:`aggregate` turns the per-seed values into mean and sample standard
deviation over seeds, the paper's "mean +- std over three seeds".

What the grounder did never decides which refreshes or episodes are counted; only the ground truth
does (the target's true box and visibility at each refresh, the scene objects' true boxes, the
episode's outcome). A grounded box *corresponds* to an object when its IoU with the object's true
box is at least 0.5 (the instructed target preferred: ``RefreshRecord.matched_id``).

* SR: share of episodes with outcome ``success`` (stand-off region of the instructed target reached
  without collision within the step limit).
* STA: share of correct counted refreshes, pooled over all episodes. Which refreshes are counted
  (K) follows from the target's ground truth alone (:func:`target_visibility`):

  - *visible* (true box with visible fraction >= :data:`VISIBLE_MIN_FRACTION` and both sides >=
    :data:`VISIBLE_MIN_SIDE_PX` px in the grounding frame): counted; correct iff the grounded box has
    IoU >= 0.5 with the target's true box (nothing grounded, or another box, is wrong);
  - *out of view* (no pixel of the target in the frame): counted; correct iff nothing is grounded;
  - *marginal* (some pixels, below either threshold): not counted, whatever was grounded: a hard
    refresh grounded correctly and the same refresh left un-grounded are treated alike.
* GA: per episode, whether its first *visible* refresh is correct; episodes without one are left
  out of N.
* WTR (the paper's): share of episodes in which a wrong target is selected or reached:
  ``WTR_selected``: some refresh grounded another scene object (its box corresponds to that
  object's true box); ``WTR_reached``: the episode ended as ``wrong_target`` (another candidate's
  stand-off region entered). Both parts are reported separately as well.
* CTR: share of episodes in which the instructed target was reached or grounded at some refresh and
  no wrong target was selected or reached (so CTR + WTR <= 100).
* DRR: share of rejected distractors, pooled over the distractors of all episodes; a distractor is
  rejected iff no refresh of its episode grounded it and it was not reached. Exp 3 (``DRR``, and
  per type) counts the Exp-3 distractors and the other task targets; Exp 5 (``DRR_lookalike``,
  shown as DRR) the other task targets and the target's look-alikes in the scene.
* ColR: share of episodes ending in a collision.
* CT: mean simulated completion time of successful episodes (N/A without a success).
* PE: mean of L_ref / L over successful episodes (N/A without a success).

A method without a grounder (the blind baselines) grounds nothing: its WTR is its WTR_reached,
its CTR its SR and a distractor is rejected iff not reached. STA, GA and WTR_selected say how a
grounder did and are N/A for every method but SGNav, as in the paper's tables.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from services.geometry import iou
from sgnav.evaluation.episodes import IOU_MATCH, EpisodeRecord, RefreshRecord, grounded_ids

#: The target counts as visible at a refresh step when at least this share of it is unoccluded ...
VISIBLE_MIN_FRACTION = 0.25
#: ... and its ground-truth box is at least this many pixels on both sides.
VISIBLE_MIN_SIDE_PX = 3.0
#: Distractor kinds pooled by Exp 3's DRR (paper Table 9) and by Exp 5's (paper Table 12).
EXP3_DRR_KINDS: frozenset[str] = frozenset({"colour", "shape", "semantic", "other_target"})
LOOKALIKE_DRR_KINDS: frozenset[str] = frozenset({"other_target", "lookalike"})

Visibility = Literal["visible", "out_of_view", "marginal"]
#: A travelled path shorter than this (metres) gives no meaningful PE.
MIN_PATH_M = 1e-6


@dataclass(frozen=True)
class MetricValue:
    """One metric for one seed: ``value`` (None: N/A) and the denominator it was computed over."""

    value: float | None
    n: int


@dataclass(frozen=True)
class Aggregate:
    """A metric over seeds: mean and sample std (ddof=1) of the seeds with a value; ``n`` is the
    pooled denominator; ``seeds`` the number of seeds that had a value."""

    mean: float | None
    std: float | None
    n: int
    seeds: int


def rate(hits: int, total: int) -> MetricValue:
    """``hits`` as a percentage of ``total`` (N/A when there is nothing to count)."""
    return MetricValue(100.0 * hits / total if total else None, total)


def target_visibility(refresh: RefreshRecord) -> Visibility:
    """The instructed target's visibility at a refresh, from its ground truth alone (module doc)."""
    box = refresh.target_box
    if box is None or refresh.target_visible_fraction <= 0.0:
        return "out_of_view"
    wide = (box[2] - box[0]) >= VISIBLE_MIN_SIDE_PX and (box[3] - box[1]) >= VISIBLE_MIN_SIDE_PX
    if wide and refresh.target_visible_fraction >= VISIBLE_MIN_FRACTION:
        return "visible"
    return "marginal"


def target_visible(refresh: RefreshRecord) -> bool:
    """Whether the target is visible at the refresh (the first of :func:`target_visibility`'s cases)."""
    return target_visibility(refresh) == "visible"


def grounded_target(refresh: RefreshRecord) -> bool:
    """The grounded box has IoU >= 0.5 with the instructed target's true box."""
    if refresh.grounded_box is None or refresh.target_box is None:
        return False
    return iou(refresh.grounded_box, refresh.target_box) >= IOU_MATCH


def refresh_correct(refresh: RefreshRecord) -> bool | None:
    """G_k of one refresh: True/False where STA counts it, None where it does not (module doc)."""
    visibility = target_visibility(refresh)
    if visibility == "visible":
        return grounded_target(refresh)
    if visibility == "out_of_view":
        return refresh.grounded_box is None
    return None


def success_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """SR (%)."""
    return rate(sum(e.success for e in episodes), len(episodes))


def semantic_target_accuracy(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """STA (%), pooled over the counted refreshes of all episodes."""
    graded = [g for e in episodes for g in map(refresh_correct, e.refreshes) if g is not None]
    return rate(sum(graded), len(graded))


def grounding_accuracy(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """GA (%): the first refresh of each episode at which the target is visible is correct."""
    firsts = [
        grounded_target(first)
        for first in (next((r for r in e.refreshes if target_visible(r)), None) for e in episodes)
        if first is not None
    ]
    return rate(sum(firsts), len(firsts))


def wrong_target_selected(episode: EpisodeRecord) -> bool:
    """Some refresh grounded a scene object other than the instructed target."""
    return bool(grounded_ids(episode) - {episode.target_id})


def wrong_target_reached(episode: EpisodeRecord) -> bool:
    """The episode ended in another candidate's stand-off region."""
    return episode.outcome == "wrong_target"


def wrong_target(episode: EpisodeRecord) -> bool:
    """W_i: a wrong target was selected or reached."""
    return wrong_target_selected(episode) or wrong_target_reached(episode)


def wrong_target_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """WTR (%)."""
    return rate(sum(map(wrong_target, episodes)), len(episodes))


def wrong_target_selected_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """WTR_selected (%)."""
    return rate(sum(map(wrong_target_selected, episodes)), len(episodes))


def wrong_target_reached_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """WTR_reached (%)."""
    return rate(sum(map(wrong_target_reached, episodes)), len(episodes))


def correct_target(episode: EpisodeRecord) -> bool:
    """The instructed target was reached or grounded, and no wrong target selected or reached."""
    found = episode.success or episode.target_id in grounded_ids(episode)
    return found and not wrong_target(episode)


def correct_target_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """CTR (%)."""
    return rate(sum(map(correct_target, episodes)), len(episodes))


def distractor_rejection_rate(
    episodes: Sequence[EpisodeRecord], kinds: frozenset[str] | str | None = None
) -> MetricValue:
    """DRR (%) over the distractors of all episodes whose kind is in ``kinds`` (one kind, a set, or
    None: every kind). A distractor is rejected iff no refresh grounded it and it was not reached."""
    if isinstance(kinds, str):
        kinds = frozenset({kinds})
    rejected = total = 0
    for episode in episodes:
        grounded = grounded_ids(episode)
        reached = episode.wrong_target_id if episode.outcome == "wrong_target" else None
        for ref in episode.distractor_refs:
            if kinds is not None and ref.kind not in kinds:
                continue
            total += 1
            rejected += ref.id not in grounded and ref.id != reached
    return rate(rejected, total)


def collision_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """ColR (%)."""
    return rate(sum(e.outcome == "collision" for e in episodes), len(episodes))


def timeout_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """Share (%) of episodes that ran out of steps."""
    return rate(sum(e.outcome == "timeout" for e in episodes), len(episodes))


def completion_time(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """CT (simulated seconds) over successful episodes; N/A without a success."""
    times = [e.completion_time_s for e in episodes if e.success]
    return MetricValue(sum(times) / len(times) if times else None, len(times))


def path_efficiency(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """PE = mean of L_ref / L over successful episodes with a known reference path; N/A without."""
    ratios = [
        e.shortest_path_m / e.path_length_m
        for e in episodes
        if e.success and e.shortest_path_m is not None and e.path_length_m > MIN_PATH_M
    ]
    return MetricValue(sum(ratios) / len(ratios) if ratios else None, len(ratios))


def _drr_of(kinds: frozenset[str] | str | None) -> Callable[[Sequence[EpisodeRecord]], MetricValue]:
    return lambda episodes: distractor_rejection_rate(episodes, kinds)


#: Metric name (as in paper_results.csv) -> function of one seed's episodes.
METRICS: dict[str, Callable[[Sequence[EpisodeRecord]], MetricValue]] = {
    "SR": success_rate,
    "STA": semantic_target_accuracy,
    "GA": grounding_accuracy,
    "WTR": wrong_target_rate,
    "WTR_selected": wrong_target_selected_rate,
    "WTR_reached": wrong_target_reached_rate,
    "CTR": correct_target_rate,
    "DRR": _drr_of(EXP3_DRR_KINDS),
    "DRR_lookalike": _drr_of(LOOKALIKE_DRR_KINDS),
    "DRR_colour": _drr_of("colour"),
    "DRR_shape": _drr_of("shape"),
    "DRR_semantic": _drr_of("semantic"),
    "ColR": collision_rate,
    "CT": completion_time,
    "PE": path_efficiency,
}

#: Metrics that say how a grounder did (N/A for every method without the grounder, as in the
#: paper's tables); the others are decided by outcomes as well and are reported for every method.
GROUNDING_METRICS: frozenset[str] = frozenset({"STA", "GA", "WTR_selected"})


def aggregate(values: Sequence[MetricValue]) -> Aggregate:
    """Mean and sample std (ddof=1; None for fewer than two seeds) over the seeds with a value."""
    present = [v.value for v in values if v.value is not None]
    n = sum(v.n for v in values)
    if not present:
        return Aggregate(None, None, n, 0)
    mean = sum(present) / len(present)
    std = None
    if len(present) > 1:
        std = math.sqrt(sum((x - mean) ** 2 for x in present) / (len(present) - 1))
    return Aggregate(mean, std, n, len(present))


def compute(metric: str, episodes_by_seed: Sequence[Sequence[EpisodeRecord]]) -> Aggregate:
    """``metric`` for each seed's episodes, aggregated over seeds."""
    return aggregate([METRICS[metric](episodes) for episodes in episodes_by_seed])
