"""Semantic verification: max over P+, tau_s, argmax, size/position words, the no-verification ablation."""

from __future__ import annotations

import numpy as np

from grounding_service.config import Thresholds
from grounding_service.filtering import Candidate
from grounding_service.parse import parse_description
from grounding_service.verification import apparent_size, select_target

TH = Thresholds(tau_s=0.2, tie_margin=0.03, peer_margin=0.15)
IMG = np.zeros((240, 320, 3), np.uint8)


class TableBackend:
    """A verifier whose similarities come from a per-box table (rows = boxes in call order)."""

    name = "table"

    def __init__(self, table: dict[tuple, list[float]]) -> None:
        self.table = table

    def verify(self, image, boxes, prompts):
        return np.array([self.table[tuple(b)][: len(prompts)] for b in boxes], np.float32)


def _cands(*boxes, scores=None):
    scores = scores or [0.5] * len(boxes)
    return [Candidate(box=b, phrase="p", det_score=s) for b, s in zip(boxes, scores, strict=True)]


A, B, C = (10, 100, 30, 140), (100, 100, 110, 130), (200, 120, 240, 180)


def test_similarity_is_max_over_prompts_and_argmax_wins() -> None:
    cands = _cands(A, B)
    backend = TableBackend({A: [0.1, 0.5], B: [0.7, 0.2]})
    chosen = select_target(IMG, cands, ["p1", "p2"], backend, parse_description("a buoy"), TH)
    assert chosen.box == B
    assert [c.similarity for c in cands] == [0.5, 0.699999988079071]


def test_below_tau_s_is_unobserved() -> None:
    cands = _cands(A, B)
    backend = TableBackend({A: [0.1], B: [0.19]})
    assert select_target(IMG, cands, ["p"], backend, parse_description("a buoy"), TH) is None
    assert [c.rejected_by for c in cands] == ["semantic", "semantic"]


def test_rejected_candidates_do_not_take_part() -> None:
    cands = _cands(A, B)
    cands[1].rejected_by = "conflict"
    chosen = select_target(IMG, cands, ["p"], TableBackend({A: [0.3]}), parse_description("a buoy"), TH)
    assert chosen.box == A


def test_size_words_choose_among_peers_by_distance_normalised_size() -> None:
    horizon = 90.0
    # near small (tall in pixels but close) vs far large: C is 60 px tall at depth 90, A 40 px at depth 50
    assert apparent_size(A, horizon, 240) > apparent_size(C, horizon, 240)
    backend = TableBackend({A: [0.6], C: [0.62]})
    big = _cands(A, C)
    assert (
        select_target(
            IMG, big, ["p"], backend, parse_description("the largest buoy"), TH, horizon=horizon
        ).box
        == A
    )
    assert big[1].rejected_by == "size"
    small = _cands(A, C)
    assert (
        select_target(
            IMG, small, ["p"], backend, parse_description("the smaller buoy"), TH, horizon=horizon
        ).box
        == C
    )


def test_size_words_ignore_poor_matches() -> None:
    backend = TableBackend({A: [0.25], C: [0.9]})  # A is much worse a match than C
    chosen = select_target(
        IMG, _cands(A, C), ["p"], backend, parse_description("the largest buoy"), TH, horizon=90.0
    )
    assert chosen.box == C


def test_position_words() -> None:
    backend = TableBackend({A: [0.6], B: [0.6], C: [0.6]})
    pick = lambda text: select_target(IMG, _cands(A, B, C), ["p"], backend, parse_description(text), TH).box  # noqa: E731
    assert pick("the leftmost buoy") == A
    assert pick("the buoy on the right") == C
    assert pick("the nearest buoy") == C
    assert pick("the farthest buoy") == B


def test_even_matches_prefer_the_most_prominent() -> None:
    backend = TableBackend({A: [0.61], C: [0.6]})
    chosen = select_target(IMG, _cands(A, C), ["p"], backend, parse_description("the buoy"), TH, horizon=90.0)
    assert chosen.box == A  # A is larger once distance is accounted for
    clear = TableBackend({A: [0.5], C: [0.6]})
    assert (
        select_target(IMG, _cands(A, C), ["p"], clear, parse_description("the buoy"), TH, horizon=90.0).box
        == C
    )


def test_ablation_picks_highest_detector_score_without_calling_verifier() -> None:
    class Exploding:
        def verify(self, *a):
            raise AssertionError("verifier must not run")

    cands = _cands(A, B, scores=[0.4, 0.8])
    chosen = select_target(IMG, cands, ["p"], Exploding(), parse_description("a buoy"), TH, semantic=False)
    assert chosen.box == B and chosen.similarity is None
    sized = select_target(
        IMG,
        _cands(A, C, scores=[0.4, 0.8]),
        ["p"],
        Exploding(),
        parse_description("the largest buoy"),
        TH,
        semantic=False,
        horizon=90.0,
    )
    assert sized.box == A


def test_no_candidates() -> None:
    assert select_target(IMG, [], ["p"], TableBackend({}), parse_description("a buoy"), TH) is None


def test_fragments_give_way_to_the_whole_object() -> None:
    whole, hull = (100, 100, 200, 140), (100, 120, 150, 140)  # the hull lies inside the whole boat box
    backend = TableBackend({whole: [0.85], hull: [0.95]})
    cands = [Candidate(box=whole, phrase="p", det_score=0.45), Candidate(box=hull, phrase="p", det_score=0.5)]
    assert select_target(IMG, cands, ["p"], backend, parse_description("the boat"), TH).box == whole


def test_a_box_around_two_neighbours_does_not_swallow_one() -> None:
    buoy, merged = (100, 100, 120, 150), (100, 100, 150, 152)
    backend = TableBackend({buoy: [0.99], merged: [0.9]})
    cands = [
        Candidate(box=buoy, phrase="p", det_score=0.85),
        Candidate(box=merged, phrase="p", det_score=0.6),
    ]
    assert select_target(IMG, cands, ["p"], backend, parse_description("the buoy"), TH).box == buoy


def test_equal_heights_prefer_the_whole_box() -> None:
    core, whole = (110, 100, 114, 150), (100, 100, 124, 150)  # a narrow core box as tall as the object
    backend = TableBackend({core: [1.0], whole: [1.0]})
    cands = [Candidate(box=core, phrase="p", det_score=0.8), Candidate(box=whole, phrase="p", det_score=0.8)]
    chosen = select_target(IMG, cands, ["p"], backend, parse_description("the larger buoy"), TH, horizon=90.0)
    assert chosen.box == whole
