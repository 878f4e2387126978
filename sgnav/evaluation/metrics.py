"""The metrics of paper section 4.3, computed from episode records.

Every function takes the episodes of one method, setting and policy seed and returns a
:class:`MetricValue`: the value (rates in percent, CT in simulated seconds, PE a ratio) and its
denominator ``n``. :func:`aggregate` turns the per-seed values into mean and sample standard
deviation over seeds, the paper's "mean +- std over three seeds".

Definitions (paper section 4.3, with the choices the paper leaves open):

* SR: share of episodes with outcome ``success`` (stand-off region of the instructed target reached
  without collision within the step limit).
* STA: share of correct semantic refresh steps, pooled over all refresh steps of all episodes.
  A refresh step is correct when its grounded box has IoU >= 0.5 with the instructed target's
  ground-truth box. A step that grounds nothing while the target is visible is wrong; a step that
  grounds a box while the target is not visible is wrong (the box is on something else). A step
  where the target is not visible and nothing is grounded has no target region to correspond to
  and is left out of K. "Visible" means a ground-truth box with visible fraction >=
  :data:`VISIBLE_MIN_FRACTION` and both sides >= :data:`VISIBLE_MIN_SIDE_PX` pixels.
* GA: per episode, whether the first evaluable refresh step (first one STA counts) is correct;
  episodes with no evaluable refresh step are left out of N.
* WTR: share of episodes that end as ``wrong_target`` or whose final grounded target
  (:func:`sgnav.evaluation.episodes.selected_object`: the object most refreshes grounded) is an
  object other than the instructed target.
* CTR: share of episodes that reach the instructed target, or reach no other target and whose
  final grounded target is the instructed one.
* DRR: share of rejected distractors pooled over all predefined distractors of all episodes; a
  distractor is rejected when it is not the final grounded target and not reached.
* ColR: share of episodes ending in a collision.
* CT: mean simulated completion time of successful episodes (N/A without a success).
* PE: mean of L_ref / L over successful episodes (N/A without a success).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from services.geometry import iou
from sgnav.evaluation.episodes import IOU_MATCH, EpisodeRecord, RefreshRecord, selected_object

#: The target counts as visible at a refresh step when at least this share of it is unoccluded ...
VISIBLE_MIN_FRACTION = 0.25
#: ... and its ground-truth box is at least this many pixels on both sides.
VISIBLE_MIN_SIDE_PX = 3.0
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


def _rate(hits: int, total: int) -> MetricValue:
    return MetricValue(100.0 * hits / total if total else None, total)


def target_visible(refresh: RefreshRecord) -> bool:
    """Whether the instructed target is visible enough that grounding nothing is an error."""
    box = refresh.target_box
    if box is None or refresh.target_visible_fraction < VISIBLE_MIN_FRACTION:
        return False
    return (box[2] - box[0]) >= VISIBLE_MIN_SIDE_PX and (box[3] - box[1]) >= VISIBLE_MIN_SIDE_PX


def refresh_correct(refresh: RefreshRecord) -> bool | None:
    """G_k of one refresh step: True/False, or None when it is not evaluated (see module doc)."""
    if refresh.grounded_box is None:
        return False if target_visible(refresh) else None
    if refresh.target_box is None:
        return False
    return iou(refresh.grounded_box, refresh.target_box) >= IOU_MATCH


def success_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """SR (%)."""
    return _rate(sum(e.success for e in episodes), len(episodes))


def semantic_target_accuracy(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """STA (%), pooled over the evaluated refresh steps of all episodes."""
    graded = [g for e in episodes for g in map(refresh_correct, e.refreshes) if g is not None]
    return _rate(sum(graded), len(graded))


def grounding_accuracy(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """GA (%): the first evaluated refresh step of each episode is correct."""
    firsts: list[bool] = []
    for episode in episodes:
        first = next((g for g in map(refresh_correct, episode.refreshes) if g is not None), None)
        if first is not None:
            firsts.append(first)
    return _rate(sum(firsts), len(firsts))


def wrong_target(episode: EpisodeRecord) -> bool:
    """W_i: the episode reached a non-instructed target or finally grounded one."""
    if episode.outcome == "wrong_target":
        return True
    selected = selected_object(episode)
    return selected is not None and selected != episode.target_id


def wrong_target_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """WTR (%)."""
    return _rate(sum(map(wrong_target, episodes)), len(episodes))


def correct_target_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """CTR (%): the instructed target was reached, or no other target was reached and the
    instructed target is the final grounded target."""
    hits = sum(
        e.success or (e.outcome != "wrong_target" and selected_object(e) == e.target_id) for e in episodes
    )
    return _rate(hits, len(episodes))


def distractor_rejection_rate(episodes: Sequence[EpisodeRecord], kind: str | None = None) -> MetricValue:
    """DRR (%) over all predefined distractors (of ``kind`` only, if given) of all episodes."""
    rejected = total = 0
    for episode in episodes:
        selected = selected_object(episode)
        for ref in episode.distractor_refs:
            if kind is not None and ref.kind != kind:
                continue
            total += 1
            reached = episode.outcome == "wrong_target" and episode.wrong_target_id == ref.id
            rejected += not reached and selected != ref.id
    return _rate(rejected, total)


def collision_rate(episodes: Sequence[EpisodeRecord]) -> MetricValue:
    """ColR (%)."""
    return _rate(sum(e.outcome == "collision" for e in episodes), len(episodes))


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


def _drr_of(kind: str | None) -> Callable[[Sequence[EpisodeRecord]], MetricValue]:
    return lambda episodes: distractor_rejection_rate(episodes, kind)


#: Metric name (as in paper_results.csv) -> function of one seed's episodes.
METRICS: dict[str, Callable[[Sequence[EpisodeRecord]], MetricValue]] = {
    "SR": success_rate,
    "STA": semantic_target_accuracy,
    "GA": grounding_accuracy,
    "WTR": wrong_target_rate,
    "CTR": correct_target_rate,
    "DRR": _drr_of(None),
    "DRR_colour": _drr_of("colour"),
    "DRR_shape": _drr_of("shape"),
    "DRR_semantic": _drr_of("semantic"),
    "ColR": collision_rate,
    "CT": completion_time,
    "PE": path_efficiency,
}

#: Metrics that need a grounding source (N/A for the baselines, as in the paper's tables).
GROUNDING_METRICS: frozenset[str] = frozenset(
    {"STA", "GA", "WTR", "CTR", "DRR", "DRR_colour", "DRR_shape", "DRR_semantic"}
)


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
