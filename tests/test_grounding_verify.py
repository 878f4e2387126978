"""Semantic verification: max over P+, tau_s, argmax, size/position words and classes, the ablation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from grounding_service.config import CameraCalibration, Thresholds
from grounding_service.filtering import Candidate
from grounding_service.parse import parse_description
from grounding_service.verification import apparent_size, select_target, size_class
from sim_service.camera import CameraConfig, PinholeCamera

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


# --------------------------------------------------------------------------- size classes
BOW = CameraCalibration()
FRAME = np.zeros((480, 640, 3), np.uint8)


def _projected(
    height_m: float, distance_m: float, left: float = 300.0, width_m: float = 1.2
) -> tuple[float, float, float, float]:
    """The box a ``height_m`` x ``width_m`` object floating ``distance_m`` ahead fills in the bow
    camera's 640x480 frame."""
    focal = 320.0 / math.tan(math.radians(BOW.hfov_deg) / 2)
    bottom = BOW.horizon_row(640, 480) + focal * BOW.mount_height_m / distance_m
    return (left, bottom - focal * height_m / distance_m, left + focal * width_m / distance_m, bottom)


def test_calibrated_horizon_is_the_simulated_cameras() -> None:
    for config in (
        CameraConfig(),
        CameraConfig(width=320, height=240),
        CameraConfig(hfov_deg=60, pitch_deg=-8),
    ):
        calibration = CameraCalibration(hfov_deg=config.hfov_deg, pitch_deg=config.pitch_deg)
        assert calibration.horizon_row(config.width, config.height) == pytest.approx(
            PinholeCamera(config).horizon_v
        )


def test_size_class_measures_metres_against_the_typical_height_at_any_distance() -> None:
    th = Thresholds()
    for distance in (8.0, 20.0, 45.0):
        assert size_class(_projected(3.8, distance), "buoy", (640, 480), BOW, th) == "large"
        assert size_class(_projected(2.6, distance), "buoy", (640, 480), BOW, th) == "standard"
        assert size_class(_projected(1.8, distance), "buoy", (640, 480), BOW, th) == "small"
        # a box that misses a large buoy's slender top still measures its width
        assert size_class(_projected(2.6, distance, width_m=1.8), "buoy", (640, 480), BOW, th) == "large"
        assert size_class(_projected(1.8, distance, width_m=0.9), "buoy", (640, 480), BOW, th) == "small"
    # the same box is a small safe water mark: classes are per category
    th_marks = Thresholds(typical_size_m={"safe_water_mark": {"height_m": 5.0, "width_m": 1.4}})
    assert size_class(_projected(3.8, 20.0), "safe_water_mark", (640, 480), BOW, th_marks) == "small"


def test_size_class_is_unknown_without_a_typical_height_or_a_measured_distance() -> None:
    th = Thresholds()
    assert size_class(_projected(1.8, 20.0), "vessel", (640, 480), BOW, th) is None
    assert size_class(_projected(1.8, 20.0), "tanker", (640, 480), BOW, th) is None  # a hull spans ranges
    assert size_class(_projected(1.8, 20.0), None, (640, 480), BOW, th) is None
    x1, y1, x2, _ = _projected(1.8, 20.0)
    assert size_class((x1, y1, x2, 480.0), "buoy", (640, 480), BOW, th) is None  # bottom cut off
    # cut at the top: a lower bound, conclusive only when it already measures large
    # (a box from the top edge down to row 470 measures 2.8 m: standard, or taller)
    assert size_class((300.0, 0.0, 320.0, 470.0), "buoy", (640, 480), BOW, th) is None
    assert size_class((300.0, 1.0, 320.0, 470.0), "buoy", (640, 480), BOW, th) is None
    assert size_class((300.0, 2.0, 320.0, 470.0), "buoy", (640, 480), BOW, th) == "standard"
    x1, _, x2, y2 = _projected(3.8, 20.0)
    assert size_class((x1, 0.0, x2, y2), "buoy", (640, 480), BOW, th) == "large"


def test_a_size_word_rejects_objects_of_the_contradicting_class() -> None:
    small, standard, large = (
        _projected(1.8, 15.0, 100),
        _projected(2.6, 25.0, 300),
        _projected(3.8, 30.0, 500),
    )
    backend = TableBackend({small: [0.6], standard: [0.6], large: [0.6]})

    def pick(text: str, *boxes, camera=BOW):
        chosen = select_target(
            FRAME, _cands(*boxes), ["p"], backend, parse_description(text), TH, camera=camera
        )
        return None if chosen is None else chosen.box

    # only small look-alikes in view: "larger" and "large" ground nothing, "the buoy" the nearest one
    assert pick("Go to the larger green buoy.", small) is None
    assert pick("the large green buoy", small) is None
    assert pick("the green buoy", small) == small
    # a comparative singles out the non-standard one; the positive degree takes a standard one
    assert pick("the larger green buoy", standard, small) is None
    assert pick("the big green buoy", standard, small) == standard
    assert pick("the larger green buoy", standard, small, large) == large
    assert pick("the smallest green buoy", standard, large) is None
    assert pick("the little green buoy", standard) == standard
    assert pick("the smaller green buoy", standard, small, large) == small
    # without a calibration (and here without a horizon) sizes are only compared, in pixels
    assert pick("Go to the larger green buoy.", small, camera=None) == small
    assert pick("the larger green buoy", standard, small, camera=None) == small  # 46 px against 40 px


def test_size_classes_apply_without_semantic_verification() -> None:
    small = _projected(1.8, 15.0)
    chosen = select_target(
        FRAME,
        _cands(small),
        ["p"],
        TableBackend({}),
        parse_description("the larger buoy"),
        TH,
        semantic=False,
        camera=BOW,
    )
    assert chosen is None


def test_typical_sizes_name_known_categories_and_positive_metres() -> None:
    with pytest.raises(ValidationError, match="unknown categories"):
        Thresholds(typical_size_m={"lighthouse": {"height_m": 20.0, "width_m": 5.0}})
    with pytest.raises(ValidationError, match="height_m"):
        Thresholds(typical_size_m={"buoy": {"height_m": 0.0, "width_m": 1.2}})
    merged = Thresholds(typical_size_m={"buoy": {"height_m": 3.0, "width_m": 1.2}}).typical_size_m
    assert (merged["buoy"].height_m, merged["floating_marker"].height_m) == (3.0, 1.0)
