"""Lite crop-model training: crop labelling, reproducibility, the train-lite command."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounding_service.lite.config import LiteConfig
from grounding_service.lite.crops import apply_deltas
from grounding_service.lite.model import load_model
from training.lite.dataset import IGNORE, ObjectLabel, frame_crops, label_boxes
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
    crops = frame_crops(image, labels, CATEGORIES, COLOURS, np.random.default_rng(0), LiteConfig())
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


def test_training_is_reproducible_and_writes_a_loadable_model(tmp_path) -> None:
    config = {"frames": 3, "epochs": 1, "views_per_scene": 3, "val_fraction": 0.34}
    first = tmp_path / "a.pt"
    second = tmp_path / "b.pt"
    metrics = run(TrainLiteConfig(out=first, **config))
    run(TrainLiteConfig(out=second, **config))
    a, b = _state(first), _state(second)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    loaded = load_model(first)
    assert loaded.categories == CATEGORIES and loaded.metadata["frames"] == 3
    assert 0.0 <= metrics["category_accuracy"] <= 1.0
    assert not list(tmp_path.glob("*.tmp")), "a temporary file was left behind"
    assert first.stat().st_mode & 0o004, "weights must be readable by other users (services, containers)"


def test_train_lite_command_validates_its_options(tmp_path) -> None:
    from sgnav.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["models", "train-lite", "--frames", "0", "--out", str(tmp_path / "x.pt")])
    assert exit_info.value.code == 2
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize(
    ("command", "config"),
    [
        ("train-lite", "training.lite.train:TrainLiteConfig"),
        ("train-detector", "training.lite.detector_train:TrainDetectorConfig"),
    ],
)
def test_training_commands_state_their_configs_defaults(command, config) -> None:
    import importlib
    import re

    from typer.testing import CliRunner

    from sgnav.cli import build_app

    module, name = config.split(":")
    fields = getattr(importlib.import_module(module), name).model_fields
    result = CliRunner().invoke(
        build_app(), ["models", command, "--help"], env={"COLUMNS": "300", "NO_COLOR": "1"}
    )
    assert result.exit_code == 0
    for option in ("frames", "seed", "epochs"):
        stated = re.search(rf"--{option}\b.*?\(default (\d+)", result.output)
        assert stated and int(stated.group(1)) == fields[option].default, (command, option)
    if "fov_range_deg" in fields:
        stated = re.search(r"--fov-range\b.*?\(default ([\d.]+) ([\d.]+)\)", result.output, re.S)
        assert stated and tuple(map(float, stated.groups())) == fields["fov_range_deg"].default
    if "cast_jitter" in fields:
        stated = re.search(r"--cast-jitter\b.*?\(default ([\d.]+)", result.output)
        assert stated and float(stated.group(1)) == fields["cast_jitter"].default


def test_white_balance_augmentation_spreads_the_channel_balance_by_its_jitter() -> None:
    import torch

    from training.lite.train import TrainLiteConfig, _augment_rgb

    grey = torch.full((4000, 3, 16, 16), 0.5)

    def red_to_blue(jitter: float) -> torch.Tensor:
        out, _ = _augment_rgb(grey.clone(), torch.Generator().manual_seed(0), jitter)
        means = out.mean(dim=(2, 3))
        return (means[:, 0] / means[:, 2]).log()

    mild, strong = red_to_blue(0.12), red_to_blue(0.3)
    # log(R/B) of two independent uniform gains: its spread grows with the jitter (2.5x here).
    assert 2.0 < float(strong.std() / mild.std()) < 3.0
    # No cast: what spread is left is the sensor noise's, a fraction of the mild cast's.
    assert float(red_to_blue(0.0).std()) < 0.3 * float(mild.std())
    with pytest.raises(ValueError, match="cast_jitter"):
        TrainLiteConfig(cast_jitter=1.0)


def test_training_scenes_are_layout_a_training_seeds_of_both_protocols() -> None:
    from sim_service import seeds
    from training.lite.train import TRAINING_LAYOUTS, training_scene

    config = TrainLiteConfig()
    scenes = [training_scene(config, i, np.random.default_rng([0, i])) for i in range(60)]
    assert {s.layout for s in scenes} == set(TRAINING_LAYOUTS) == {"A"}
    assert {s.protocol for s in scenes} == {"paper", "randomised"}
    assert {s.task for s in scenes} == {1, 2, 3}
    assert all(seeds.use_of(s.seed) == "training" for s in scenes)


@pytest.mark.parametrize("layouts", [("B",), ("A", "C"), ()])
def test_held_out_layouts_cannot_be_trained_on(layouts) -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="held-out"):
        TrainLiteConfig(layouts=layouts)


def test_shipped_weights_were_trained_on_layout_a_training_seeds_only() -> None:
    from grounding_service.lite.config import DEFAULT_WEIGHTS

    metadata = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)["metadata"]
    assert metadata["layouts"] == ["A"]
    assert set(metadata["protocols"]) == {"paper", "randomised"}
    assert "sim_service.seeds.TRAINING" in metadata["scene_seeds"]
