"""Lite backend, model-free parts: crop extraction, weights I/O, concept space, suppression."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounding_service.lite import concept
from grounding_service.lite.crops import CROP_CHANNELS, CROP_SIZE, extract_crops
from grounding_service.lite.model import CropNet, load_model, save_model, to_input
from grounding_service.vocabulary import CATEGORIES, COLOUR_CLASSES
from services.errors import ModelNotFoundError


def test_crops_are_square_context_windows_even_at_the_image_edge() -> None:
    image = np.zeros((100, 200, 3), np.uint8)
    image[40:60, 90:110] = 255
    crops = extract_crops(image, [(90, 40, 110, 60), (-30, -30, 5, 5), (195, 90, 260, 140)], context=2.0)
    assert crops.shape == (3, CROP_SIZE, CROP_SIZE, CROP_CHANNELS)
    centre = crops[0]
    # the white square fills the middle half of a 2x context window (bottom at 0.8), black around it
    inside = centre[:, :, 3] == 255
    assert centre[inside][:, :3].mean() > 200 and centre[~inside][:, :3].mean() < 40
    assert abs(inside.mean() - 0.25) < 0.05  # the box mask covers the box: half the side each way
    assert crops[1, :, :, 3].any() and crops[2, :, :, 3].any()


def test_weights_round_trip_with_batchnorm_folded(tmp_path) -> None:
    torch.manual_seed(0)
    net = CropNet(len(CATEGORIES) + 1, len(COLOUR_CLASSES))
    net.train()
    net(torch.randn(64, CROP_CHANNELS, CROP_SIZE, CROP_SIZE))  # move BN running statistics off their init
    net.eval()
    crops = np.random.default_rng(0).integers(
        0, 256, (5, CROP_SIZE, CROP_SIZE, CROP_CHANNELS), dtype=np.uint8
    )
    with torch.inference_mode():
        expected = [t.numpy() for t in net(to_input(crops))]
    path = tmp_path / "crops.pt"
    save_model(net, (*CATEGORIES, "background"), COLOUR_CLASSES, path, {"seed": 0})
    loaded = load_model(path)
    assert loaded.categories[-1] == "background" and loaded.metadata == {"seed": 0}
    with torch.inference_mode():
        got = [t.numpy() for t in loaded.net(to_input(crops))]
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in loaded.net.modules())


def test_missing_or_foreign_weights_raise_a_clear_error(tmp_path) -> None:
    with pytest.raises(ModelNotFoundError, match="train-lite"):
        load_model(tmp_path / "absent.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"hello": torch.zeros(1)}, foreign)
    with pytest.raises(ModelNotFoundError, match="not a lite crop-model file"):
        load_model(foreign)


def _cos(a: str, b: str) -> float:
    va, vb = concept.text_vectors([a, b])
    return float(va @ vb)


def test_text_concepts_order_compatible_above_conflicting_above_unrelated() -> None:
    vectors = concept.text_vectors(["buoy", "green navigation buoy", "pier", ""])
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-6)
    assert _cos("yellow patrol boat", "yellow patrol boat") == pytest.approx(1.0)
    assert (
        _cos("buoy", "green navigation buoy") > _cos("buoy", "green floating marker") > _cos("buoy", "tanker")
    )
    assert _cos("yellow patrol boat", "patrol boat") > _cos("yellow patrol boat", "red patrol boat")
    assert _cos("yellow patrol boat", "red patrol boat") > _cos("yellow patrol boat", "red tanker")
    assert _cos("large green buoy", "green buoy") > _cos("large green buoy", "small green buoy")
    assert _cos("pier", "buoy") == 0.0 and _cos("pier", "yellow boat") == 0.0


def _probabilities(category: str, colour: str, confidence: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    p_category = np.full((1, len(CATEGORIES) + 1), (1 - confidence) / len(CATEGORIES), np.float32)
    p_category[0, CATEGORIES.index(category)] = confidence
    p_colour = np.full((1, len(COLOUR_CLASSES)), (1 - confidence) / (len(COLOUR_CLASSES) - 1), np.float32)
    p_colour[0, COLOUR_CLASSES.index(colour)] = confidence
    return p_category, p_colour


def test_match_scores_follow_category_parent_and_colour() -> None:
    p_category, p_colour = _probabilities("patrol_boat", "yellow")
    phrases = [
        "yellow patrol boat",
        "yellow boat",
        "patrol boat",
        "red patrol boat",
        "yellow tugboat",
        "pier",
        "yellow one",
        "the thing",
    ]
    scores = dict(zip(phrases, concept.match_scores(p_category, p_colour, phrases, 0.25)[0], strict=True))
    assert scores["yellow patrol boat"] == pytest.approx(0.81, abs=0.01)
    vessel_mass = sum(
        p_category[0, CATEGORIES.index(c)]
        for c in CATEGORIES
        if c in ("patrol_boat", "tugboat", "container_ship", "cargo_ship", "tanker")
    )
    assert scores["yellow boat"] == pytest.approx(vessel_mass * 0.9, abs=1e-5)
    assert scores["patrol boat"] == pytest.approx(0.9)
    assert scores["red patrol boat"] < 0.02 and scores["yellow tugboat"] < 0.02
    assert scores["pier"] == 0.0
    assert scores["yellow one"] == pytest.approx(p_category[0, :-1].sum() * 0.9, abs=1e-5)
    assert scores["the thing"] == pytest.approx(0.25 * p_category[0, :-1].sum(), abs=1e-5)


def test_crop_concepts_align_with_their_description() -> None:
    p_category, p_colour = _probabilities("buoy", "green", confidence=0.95)
    crop = concept.crop_vectors(p_category, p_colour)[0]
    texts = concept.text_vectors(["green buoy", "red buoy", "green tugboat", "pier"])
    sims = texts @ crop
    assert sims[0] > 0.9 and sims[0] > sims[1] > sims[3] and sims[0] > sims[2] > sims[3]
    background = np.zeros((1, len(CATEGORIES) + 1), np.float32)
    background[0, -1] = 1.0
    assert float((texts @ concept.crop_vectors(background, p_colour)[0]).max()) == pytest.approx(
        0.0, abs=1e-6
    )


def test_suppression_drops_overlaps_and_looser_boxes_of_the_same_phrase_only() -> None:
    from grounding_service.lite.backend import _nms

    boxes = [
        (100, 100, 120, 120),  # a ball
        (99, 99, 121, 122),  # a near copy: IoU > 0.5
        (98, 96, 126, 140),  # the ball with its reflection: same phrase, contains the ball
        (60, 60, 200, 160),  # a ship behind it: another phrase, contains the ball
        (300, 100, 320, 120),  # another ball elsewhere
    ]
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    labels = np.array([0, 0, 0, 1, 0])
    assert _nms(list(range(5)), boxes, scores, labels, iou=0.5, contain=0.8) == [0, 3, 4]
