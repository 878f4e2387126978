"""Lite backend, model-free parts: pixel proposals, crop extraction, weights I/O, concept space."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from grounding_service.lite import concept
from grounding_service.lite.colour import FAMILY_NAMES, hue_family_map
from grounding_service.lite.config import ProposalConfig
from grounding_service.lite.crops import CROP_CHANNELS, CROP_SIZE, extract_crops
from grounding_service.lite.model import CropNet, load_model, save_model, to_input
from grounding_service.lite.proposals import propose
from grounding_service.vocabulary import CATEGORIES, COLOUR_CLASSES
from services.errors import ModelNotFoundError
from services.geometry import iou

HORIZON = 200


def sea(seed: int = 0, width: int = 640, height: int = 480) -> np.ndarray:
    """A sky gradient over noisy water, horizon at row HORIZON."""
    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, 3), np.float32)
    t = np.linspace(0, 1, HORIZON)[:, None]
    image[:HORIZON] = (np.array([120, 170, 230]) * (1 - t) + np.array([200, 215, 235]) * t)[:, None, :]
    t = np.linspace(0, 1, height - HORIZON)[:, None]
    image[HORIZON:] = (np.array([40, 80, 110]) * (1 - t) + np.array([20, 50, 80]) * t)[:, None, :]
    image[HORIZON:] += rng.normal(0, 6, (height - HORIZON, width, 1))
    return np.clip(image, 0, 255).astype(np.uint8)


def sea_with_objects(seed: int = 0) -> tuple[np.ndarray, list[tuple[float, float, float, float]]]:
    """Sea with a magenta ball, a green pillar, a yellow boat with a grey cabin and a tiny red float."""
    image = sea(seed)
    cv2.circle(image, (150, 230), 8, (230, 0, 200), -1)
    cv2.rectangle(image, (300, 215), (309, 245), (10, 160, 40), -1)
    cv2.rectangle(image, (450, 225), (520, 245), (240, 210, 20), -1)
    cv2.rectangle(image, (470, 212), (495, 224), (120, 120, 120), -1)
    cv2.rectangle(image, (80, 300), (83, 306), (200, 20, 20), -1)
    return image, [(142, 222, 159, 239), (300, 215, 310, 246), (450, 212, 521, 246), (80, 300, 84, 307)]


def test_proposals_find_each_drawn_object_and_the_horizon() -> None:
    image, objects = sea_with_objects()
    result = propose(image)
    assert abs(result.horizon_y - HORIZON) <= 6
    for obj in objects:
        assert max(iou(p.box, obj) for p in result.proposals) >= 0.7, obj


def test_plain_sea_gives_no_proposals() -> None:
    assert propose(sea(seed=3)).proposals == []


def test_objects_in_the_sky_are_dropped_but_kept_on_the_water() -> None:
    image = sea()
    cv2.circle(image, (320, 80), 10, (250, 250, 250), -1)  # a cloud-like blob high in the sky
    cv2.circle(image, (320, 300), 10, (250, 120, 0), -1)  # an orange float on the water
    boxes = [p.box for p in propose(image).proposals]
    assert boxes and all(box[1] > HORIZON for box in boxes)
    assert max(iou(box, (310, 290, 331, 311)) for box in boxes) > 0.8


def test_touching_objects_of_different_hue_are_split() -> None:
    image = sea()
    cv2.rectangle(image, (200, 260), (219, 280), (220, 20, 20), -1)  # red
    cv2.rectangle(image, (220, 260), (239, 280), (220, 20, 200), -1)  # magenta, touching
    boxes = [(p.box, p.source) for p in propose(image).proposals]
    assert any(src == "contrast" and iou(b, (200, 260, 240, 281)) > 0.6 for b, src in boxes), boxes
    assert any(src == "colour:red" and iou(b, (200, 260, 220, 281)) > 0.7 for b, src in boxes)
    assert any(src == "colour:magenta" and iou(b, (220, 260, 240, 281)) > 0.7 for b, src in boxes)


def test_proposal_budget_is_respected() -> None:
    image = sea()
    for i in range(60):
        cv2.circle(image, (20 + (i % 15) * 40, 240 + (i // 15) * 50), 5, (230, 230, 20), -1)
    assert len(propose(image, ProposalConfig(max_proposals=12)).proposals) == 12


def test_hue_families() -> None:
    pixels = np.array(
        [[[230, 20, 20], [20, 200, 40], [230, 220, 20], [220, 20, 200], [128, 128, 128]]], np.uint8
    )
    labels = hue_family_map(cv2.cvtColor(pixels, cv2.COLOR_RGB2HSV), 90, 60)[0]
    names = [FAMILY_NAMES[v - 1] if v else None for v in labels]
    assert names == ["red", "green", "yellow", "magenta", None]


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


def test_suppression_keeps_the_whole_hull_beside_its_half_and_no_looser_frame() -> None:
    from grounding_service.lite.backend import _nms

    boxes = [
        (150, 160, 330, 277),  # the bow half of a patrol boat, rated best
        (148, 149, 479, 289),  # the whole boat: wider, about as tall, rated alike
        (140, 120, 340, 300),  # the half with sky and reflection: taller, a looser frame
        (150, 150, 640, 285),  # the boat and the ship behind it: wider, rated much lower
    ]
    scores = np.array([0.75, 0.72, 0.70, 0.60])
    labels = np.array([0, 0, 0, 0])
    assert _nms(list(range(4)), boxes, scores, labels, 0.45, 0.7, 0.1, 1.25) == [0, 1]
    # off (no margin): the paper's plain suppression keeps the half alone
    assert _nms(list(range(4)), boxes, scores, labels, 0.45, 0.7) == [0]
    # a wider but much lower strip inside the kept box holds none of it: suppressed as before
    strip = [(150, 160, 330, 277), (140, 200, 340, 230)]
    assert _nms([0, 1], strip, np.array([0.75, 0.72]), np.array([0, 0]), 0.45, 0.7, 0.1, 1.25) == [0]
    # another phrase's box is never "more of" the kept one
    assert _nms(list(range(2)), boxes, scores, np.array([0, 1]), 0.45, 0.7, 0.1, 1.25) == [0]


def test_the_whole_hull_wins_over_its_half_in_a_real_frame() -> None:
    """A patrol boat in front of a same-coloured container ship (paper Layout A, Exp-3 distractors,
    a validation seed, 30 % of the way from the start): with plain suppression a part of the boat is
    the answer; kept beside it, the whole boat is."""
    from grounding_service.config import GroundingConfig
    from grounding_service.pipeline import Grounder
    from services.geometry import iou
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import build_scene

    scene = build_scene(3, layout="A", distractors="all", seed=5_000_010, protocol="paper")
    e, n, _ = scene.start_pose
    te, tn = scene.get(scene.target_id).position(0.0)
    pose = (e + 0.3 * (te - e), n + 0.3 * (tn - n), float(np.arctan2(tn - n, te - e)))
    image, truth = Renderer(CameraConfig(width=640, height=480)).render(scene, pose, 0.0)
    target = truth.target()
    assert target.box is not None and target.visible_fraction > 0.9

    def overlap(config: GroundingConfig) -> float:
        result = Grounder(config).ground(image, "Navigate to the yellow patrol boat.")
        return 0.0 if result.target is None else iou(result.target.box, target.box)

    assert overlap(GroundingConfig(lite={"nms_whole_margin": 0.0})) < 0.5
    assert overlap(GroundingConfig()) >= 0.8


def test_embed_text_is_the_sentence_encoder() -> None:
    from grounding_service import text_encoder
    from grounding_service.lite.backend import LiteBackend

    texts = ["tugboat", "towing vessel", "magenta sphere"]
    vectors = LiteBackend().embed_text(texts)
    assert vectors.shape == (3, text_encoder.DIM)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(vectors, text_encoder.encode(texts), atol=1e-6)
    # a paraphrase is nearer than an unrelated object
    assert vectors[0] @ vectors[1] > vectors[0] @ vectors[2]
