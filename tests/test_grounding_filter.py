"""Harbour-aware filtering: horizon, geometry, colour consistency (HSV on the crop), distractor conflict."""

from __future__ import annotations

import numpy as np
import pytest

from grounding_service.backends.base import Detection
from grounding_service.config import Thresholds
from grounding_service.filtering import (
    colour_fraction,
    distance_horizon,
    estimate_horizon,
    estimate_water_edge,
    filter_candidates,
    geometry_ok,
)
from grounding_service.parse import parse_description
from tests.grounding_synth import RGB, Obj, draw_scene

TH = Thresholds()


def test_horizon_found_on_sea_and_sky_and_absent_on_flat_image() -> None:
    img, _ = draw_scene([], size=(320, 240))
    assert estimate_horizon(img) == pytest.approx(96, abs=3)
    assert estimate_horizon(np.full((240, 320, 3), 90, np.uint8)) is None
    assert estimate_horizon(np.zeros((4, 4, 3), np.uint8)) is None


def test_harbour_horizon_lies_between_skyline_and_water_edge() -> None:
    # sky above row 80, a quay front (buildings, then a grey wall) down to row 120, water below
    img = np.empty((240, 320, 3), np.uint8)
    img[:80] = (150, 190, 230)
    img[80:104] = (120, 110, 100)
    img[104:120] = (170, 170, 170)
    img[120:] = (40, 80, 110)
    img[150:200, 20:120] = (240, 240, 60)  # a near vessel narrower than half the frame changes nothing
    skyline = estimate_horizon(img)
    assert skyline == pytest.approx(80, abs=4)
    assert estimate_water_edge(img) == pytest.approx(120, abs=4)
    assert distance_horizon(img, skyline) == pytest.approx(100, abs=4)
    # at sea the two rows coincide: the horizon is the skyline itself
    sea, _ = draw_scene([], size=(320, 240))
    assert distance_horizon(sea, estimate_horizon(sea)) == pytest.approx(96, abs=3)
    assert distance_horizon(img, None) is None
    assert estimate_water_edge(np.full((240, 320, 3), 90, np.uint8)) is None


@pytest.mark.parametrize(
    ("box", "ok"),
    [
        ((100, 100, 120, 120), True),  # a plausible marker
        ((0, 0, 320, 240), False),  # the whole frame
        ((100, 100, 101, 140), False),  # 1-px sliver
        ((100, 130, 220, 140), False),  # far too wide for a marker
        ((100, 20, 120, 40), False),  # floating in the sky above the horizon
    ],
)
def test_geometry_per_category(box, ok) -> None:
    limits = TH.geometry["floating_marker"]
    assert geometry_ok(box, (320, 240), limits, horizon=96.0) is ok


def test_vessel_geometry_allows_long_hulls() -> None:
    assert geometry_ok((40, 150, 240, 200), (320, 240), TH.geometry["container_ship"], 96.0)
    assert not geometry_ok((40, 150, 240, 200), (320, 240), TH.geometry["buoy"], 96.0)


@pytest.mark.parametrize("colour", ["magenta", "red", "green", "yellow", "blue", "orange", "white", "black"])
def test_colour_fraction_separates_colour_classes(colour: str) -> None:
    img = np.zeros((20, 20, 3), np.uint8)
    img[:] = RGB[colour]
    for other, rng in TH.colours.items():
        frac = colour_fraction(img, (0, 0, 20, 20), rng)
        if other == colour:
            assert frac > 0.95
        else:
            assert frac < 0.05, (colour, other, frac)


def test_colour_fraction_of_empty_box_is_zero() -> None:
    assert colour_fraction(np.zeros((5, 5, 3), np.uint8), (10, 10, 12, 12), TH.colours["red"]) == 0.0


def _scene():
    objs = [Obj("floating_marker", "magenta", 60, 150, 20), Obj("floating_marker", "red", 120, 150, 20)]
    return draw_scene(objs)


def test_attribute_filter_rejects_wrong_colour() -> None:
    img, boxes = _scene()
    spec = parse_description("the magenta ball")
    dets = [Detection(b, 0.8, "magenta ball") for b in boxes]
    out = filter_candidates(img, spec, dets, [], TH, horizon=96.0)
    assert [c.rejected_by for c in out] == [None, "attribute"]
    assert out[0].colour_fraction > 0.5 and out[1].colour_fraction < 0.05


def test_attribute_filter_rejects_incompatible_phrase_category() -> None:
    img, boxes = _scene()
    out = filter_candidates(
        img, parse_description("the magenta ball"), [Detection(boxes[0], 0.8, "tanker")], [], TH
    )
    assert out[0].rejected_by == "attribute"


def test_conflict_filter_uses_iou_with_distractors() -> None:
    img, boxes = _scene()
    spec = parse_description("the magenta ball")
    pos = [Detection(boxes[0], 0.6, "magenta ball")]
    strong = [Detection(boxes[0], 0.9, "magenta buoy", negative=True)]
    weak = [Detection(boxes[0], 0.3, "magenta buoy", negative=True)]
    far = [Detection(boxes[1], 0.9, "red ball", negative=True)]
    assert filter_candidates(img, spec, pos, strong, TH)[0].rejected_by == "conflict"
    assert filter_candidates(img, spec, pos, weak, TH)[0].rejected_by is None  # better-scored reading wins
    literal = TH.model_copy(update={"conflict_score_ratio": 0.0})
    assert filter_candidates(img, spec, pos, weak, literal)[0].rejected_by == "conflict"
    kept = filter_candidates(img, spec, pos, far, TH)[0]
    assert kept.rejected_by is None and kept.conflict == 0.0
    assert filter_candidates(img, spec, pos, [], TH)[0].conflict == 0.0  # empty B-: d_i = 0


def test_geometry_is_checked_first() -> None:
    img, _ = _scene()
    out = filter_candidates(
        img, parse_description("the magenta ball"), [Detection((0, 0, 320, 240), 0.9, "magenta ball")], [], TH
    )
    assert out[0].rejected_by == "geometry"


def _render():
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.seeds import VALIDATION
    from sim_service.world import build_scene

    scene = build_scene(3, layout="A", distractors="none", seed=VALIDATION.start + 3, protocol="paper")
    image, truth = Renderer(CameraConfig()).render(scene, scene.start_pose, 0.0)
    return image, truth.target().box


def test_cast_gains_undo_a_white_balance_error_and_leave_a_neutral_frame_alone() -> None:
    from grounding_service.filtering import cast_gains

    image, _ = _render()
    neutral = cast_gains(image, TH.white_balance)
    assert neutral is not None and np.abs(neutral - 1.0).max() < 0.1
    cast = np.asarray((0.75, 1.0, 1.2))
    gains = cast_gains(np.clip(image * cast, 0, 255).astype(np.uint8), TH.white_balance)
    # Cast, then corrected: the same balance as the neutral frame's (each scaled to mean 1).
    corrected = gains * cast
    assert np.abs(corrected / corrected.mean() - neutral / neutral.mean()).max() < 0.05, (gains, neutral)
    off = TH.white_balance.model_copy(update={"enabled": False})
    assert cast_gains(image, off) is None
    assert cast_gains(np.zeros((8, 8, 3), np.uint8), TH.white_balance) is None  # nothing white to read


def test_the_colour_test_sees_through_a_cool_cast() -> None:
    """Under a cool cast the yellow patrol boat's hull reads lime in HSV; corrected, it is yellow."""
    image, box = _render()
    cooled = np.clip(image * np.asarray((0.75, 1.0, 1.2)), 0, 255).astype(np.uint8)
    spec = parse_description("the yellow patrol boat")
    detections = [Detection(box, 0.8, "yellow patrol boat")]
    assert filter_candidates(image, spec, detections, [], TH)[0].rejected_by is None
    assert filter_candidates(cooled, spec, detections, [], TH)[0].rejected_by is None
    raw = Thresholds(white_balance={"enabled": False})
    assert filter_candidates(cooled, spec, detections, [], raw)[0].rejected_by == "attribute"


def test_white_balance_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="percentile"):
        Thresholds(white_balance={"percentile": 120})
