"""Lite training: clean split, crop labelling, randomisation, reproducibility and resuming, the command."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounding_service.lite.config import LiteConfig
from grounding_service.lite.crops import apply_deltas
from grounding_service.lite.model import load_model
from training.lite.dataset import IGNORE, ObjectLabel, frame_crops, label_boxes
from training.lite.scenes import TRAIN_SEED_MAX, TRAIN_SEED_MIN, check_training_seed, draw_scene
from training.lite.train import TrainLiteConfig, model_classes, run

CATEGORIES, COLOURS = model_classes()


def _scene() -> tuple[np.ndarray, list[ObjectLabel]]:
    image = np.zeros((240, 320, 3), np.uint8)
    image[:100] = (150, 190, 230)
    image[100:] = (30, 70, 100)
    image[110:140, 60:72] = (20, 160, 50)  # a green buoy
    image[120:132, 200:212] = (220, 30, 190)  # a magenta ball
    labels = [
        ObjectLabel((60, 110, 72, 140), "buoy", "green", 1.0),
        ObjectLabel((200, 120, 212, 132), "floating_marker", "magenta", 1.0),
    ]
    return image, labels


def test_crops_are_labelled_by_overlap_with_the_labelled_objects() -> None:
    image, labels = _scene()
    detector_boxes = [(58, 105, 75, 143), (150, 40, 190, 80)]
    crops = frame_crops(
        image, labels, CATEGORIES, COLOURS, np.random.default_rng(0), LiteConfig(), detector_boxes
    )
    assert len(crops) >= len(detector_boxes) + 2 * 3
    assert np.allclose(crops.boxes[: len(detector_boxes)], detector_boxes)
    assert len(crops) == len(crops.crops) == len(crops.iou) == len(crops.deltas) == len(crops.boxes)
    background = CATEGORIES.index("background")
    assert (crops.category == background).any()
    for box, category, colour, iou, deltas in zip(
        crops.boxes, crops.category, crops.colour, crops.iou, crops.deltas, strict=True
    ):
        if iou >= 0.5:
            assert CATEGORIES[category] in ("buoy", "floating_marker")
            assert COLOURS[colour] == {"buoy": "green", "floating_marker": "magenta"}[CATEGORIES[category]]
        if category == background:
            assert colour == IGNORE and iou < 0.3
        if not np.isnan(deltas[0]):  # the regression target leads back to the labelled box
            refined = apply_deltas(tuple(box), deltas, LiteConfig().crop_context)
            assert any(np.allclose(refined, label.box, atol=0.5) for label in labels)


def test_labelling_rules_for_whole_objects_parts_background_and_ambiguous_boxes() -> None:
    boat = ObjectLabel((100, 100, 200, 160), "patrol_boat", "yellow", 1.0)
    hidden = ObjectLabel((300, 100, 340, 160), "tugboat", "red", 0.2)
    boxes = [
        (102, 101, 199, 161),  # the whole boat
        (100, 140, 200, 160),  # its hull: a part (inside the boat, IoU 1/3)
        (400, 300, 430, 330),  # open water
        (60, 80, 240, 190),  # loose box around the boat: IoU 0.3..0.5, no category
        (300, 100, 340, 160),  # a mostly hidden object: no category
    ]
    category, colour, iou, deltas = label_boxes(boxes, [boat, hidden], CATEGORIES, COLOURS, 1.6)
    assert [CATEGORIES[c] if c != IGNORE else None for c in category] == [
        "patrol_boat",
        "patrol_boat",
        "background",
        None,
        None,
    ]
    assert COLOURS[colour[0]] == "yellow" and list(colour[1:]) == [IGNORE] * 4
    assert iou[0] > 0.9 and abs(iou[1] - 1 / 3) < 1e-3 and iou[2] == 0.0
    assert np.isnan(deltas[2]).all() and not np.isnan(deltas[1]).any()
    grown = apply_deltas(boxes[1], deltas[1], 1.6)
    assert np.allclose(grown, boat.box, atol=1e-3)


def _state(path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["state_dict"]


def _same(a, b) -> bool:
    first, second = _state(a), _state(b)
    return first.keys() == second.keys() and all(torch.equal(first[k], second[k]) for k in first)


TINY = {"frames": 3, "epochs": 1, "detector_epochs": 1, "views_per_scene": 3, "val_fraction": 0.34}


def _config(tmp_path, name: str, work: str, **extra) -> TrainLiteConfig:
    return TrainLiteConfig(
        out=tmp_path / f"{name}-crops.pt",
        detector_out=tmp_path / f"{name}-detector.pt",
        work_dir=tmp_path / work,
        **{**TINY, **extra},
    )


def test_training_is_reproducible_resumable_and_writes_loadable_models(tmp_path, monkeypatch) -> None:
    from grounding_service.lite.detector import load_detector
    from training.lite import train

    first = _config(tmp_path, "a", "work-a")
    metrics = run(first)
    run(_config(tmp_path, "b", "work-b"))
    assert _same(first.out, tmp_path / "b-crops.pt") and _same(first.detector_out, tmp_path / "b-detector.pt")
    loaded = load_model(first.out)
    assert loaded.categories == CATEGORIES and loaded.metadata["frames"] == 3
    assert "layout A" in loaded.metadata["split"] and loaded.metadata["wall_time_s"] >= 0
    assert load_detector(first.detector_out).metadata["epochs"] == 1
    assert 0.0 <= metrics["category_accuracy"] <= 1.0 and 0.0 <= metrics["detector"]["recall50"] <= 1.0

    # Interrupted after the detector stage, then resumed: the same weights as the run without a break.
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train, "fit", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run(_config(tmp_path, "c", "work-c"))
    assert not (tmp_path / "c-crops.pt").exists() and list((tmp_path / "work-c").glob("detector-*.ckpt"))
    monkeypatch.undo()
    run(_config(tmp_path, "c", "work-c", resume=True))
    assert _same(first.out, tmp_path / "c-crops.pt") and _same(first.detector_out, tmp_path / "c-detector.pt")
    assert not list(tmp_path.glob("*.tmp")), "a temporary file was left behind"
    assert first.out.stat().st_mode & 0o004, "weights must be readable by other users (services, containers)"


def test_training_scenes_are_layout_a_without_distractors_on_training_seeds_only() -> None:
    from sgnav.evaluation.episode_loop import EVAL_SEED_BASE

    assert TRAIN_SEED_MIN < TRAIN_SEED_MAX <= EVAL_SEED_BASE, (
        "training seeds must never meet evaluation seeds"
    )
    protocols = set()
    for k in range(12):
        scene = draw_scene(np.random.default_rng([5, k]), task=1 + k % 3)
        assert scene.layout == "A" and scene.distractors == "none"
        assert TRAIN_SEED_MIN <= scene.seed < TRAIN_SEED_MAX
        assert not [o for o in scene.objects if o.role == "distractor"]
        protocols.add(scene.protocol)
    assert protocols == {"paper", "randomised"}
    with pytest.raises(AssertionError):
        check_training_seed(EVAL_SEED_BASE)
    assert TrainLiteConfig().frames > 0  # no option selects other layouts, distractor sets or photographs
    assert not {"layouts", "distractors", "photos"} & set(TrainLiteConfig.model_fields)


def test_randomised_scenes_repaint_objects_and_frames_keep_instance_truth() -> None:
    from sim_service.world import build_scene
    from training.lite.augment import decode_jpeg
    from training.lite.frames import render_frames

    repainted = 0
    for k in range(4):
        scene = draw_scene(np.random.default_rng([9, k]), task=3)
        plain = build_scene(3, "A", "none", seed=scene.seed, protocol=scene.protocol)
        repainted += sum(a.colour != b.colour for a, b in zip(scene.objects, plain.objects, strict=True))
        assert all(o.colour in scene.palette for o in scene.objects)
    assert repainted >= 8  # about a third of the paint changes (half redrawn, some to the same colour)
    frames = render_frames(4, "train", 3, views_per_scene=2)
    again = render_frames(4, "train", 3, views_per_scene=2)
    assert [f.jpeg for f in frames] == [f.jpeg for f in again], "same seed, same frames"
    for frame in frames:
        image = decode_jpeg(frame.jpeg)
        assert image.shape == (480, 640, 3)
        for label in frame.labels:
            x1, y1, x2, y2 = label.box
            assert 0 <= x1 < x2 <= 640 and 0 <= y1 < y2 <= 480 and 0 < label.visible_fraction <= 1


def test_train_lite_command_validates_its_options(tmp_path) -> None:
    from sgnav.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["models", "train-lite", "--frames", "0", "--out", str(tmp_path / "x.pt")])
    assert exit_info.value.code == 2
    assert not (tmp_path / "x.pt").exists()
