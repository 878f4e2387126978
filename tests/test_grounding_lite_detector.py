"""The lite instance detector: targets, decoding, training, loading and its place among the proposals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from grounding_service.lite.config import DetectorConfig, LiteConfig
from grounding_service.lite.detector import DETECTOR_SIZE, OUTPUTS, STRIDE, decode, load_detector
from services.errors import ModelNotFoundError
from training.lite.dataset import ObjectLabel
from training.lite.detector_train import TrainDetectorConfig, augment, run, scaled_labels, targets

GRID = (DETECTOR_SIZE[1] // STRIDE, DETECTOR_SIZE[0] // STRIDE)


def _raw(peaks: list[tuple[int, int, float, float, float]]) -> torch.Tensor:
    """Raw network output with a heatmap peak (row, col, p, w, h) each; everything else empty."""
    outputs = torch.zeros((OUTPUTS, *GRID))
    outputs[0] = -10.0
    for row, col, p, w, h in peaks:
        outputs[0, row, col] = math.log(p / (1 - p))
        outputs[1, row, col], outputs[2, row, col] = math.log(w), math.log(h)
        outputs[3, row, col], outputs[4, row, col] = 0.5, 0.5
    return outputs


def test_decode_gives_one_box_per_peak_in_frame_pixels() -> None:
    # Two touching objects: two peaks two cells apart give two boxes, not one merged region.
    outputs = _raw([(30, 40, 0.9, 8.0, 12.0), (30, 42, 0.6, 8.0, 12.0), (5, 5, 0.1, 4.0, 4.0)])
    boxes = decode(outputs, min_score=0.3, max_boxes=8, frame_size=DETECTOR_SIZE)
    assert [round(score, 2) for _, score in boxes] == [0.9, 0.6]
    (first, _), (second, _) = boxes
    assert first == pytest.approx(
        (40.5 * STRIDE - 4, 30.5 * STRIDE - 6, 40.5 * STRIDE + 4, 30.5 * STRIDE + 6)
    )
    assert second[0] == pytest.approx(first[0] + 2 * STRIDE)
    # At twice the resolution the same peaks give boxes twice as large; max_boxes keeps the strongest.
    (big, _), *_ = decode(outputs, 0.3, 8, (2 * DETECTOR_SIZE[0], 2 * DETECTOR_SIZE[1]))
    assert big == pytest.approx(tuple(2 * v for v in first))
    assert len(decode(outputs, 0.3, 1, DETECTOR_SIZE)) == 1
    assert decode(outputs, 0.95, 8, DETECTOR_SIZE) == []


def test_a_neighbouring_weaker_cell_is_not_a_second_object() -> None:
    outputs = _raw([(30, 40, 0.9, 8.0, 8.0), (30, 41, 0.7, 8.0, 8.0)])
    assert len(decode(outputs, 0.3, 8, DETECTOR_SIZE)) == 1  # 3x3 local maxima only


def test_targets_mark_each_visible_object_and_ignore_hidden_ones() -> None:
    labels = [
        ObjectLabel((80, 200, 112, 248), "buoy", "green", 1.0),  # 640x480 pixels
        ObjectLabel((120, 200, 152, 248), "buoy", "green", 1.0),  # its same-coloured neighbour
        ObjectLabel((400, 100, 440, 140), "tug", "red", 0.1),  # mostly hidden
    ]
    boxes, learnable = scaled_labels(labels, 640, 480)
    assert boxes[0] == pytest.approx((40, 100, 56, 124)) and learnable.tolist() == [True, True, False]
    maps = targets(boxes, learnable)
    centres = np.argwhere(maps[0] == 1.0)
    assert sorted(map(tuple, centres)) == [(28, 12), (28, 17)]  # (row, column): one cell each
    assert maps[1, 28, 12] == pytest.approx(math.log(16)) and maps[2, 28, 12] == pytest.approx(math.log(24))
    assert maps[3, 28, 12] == pytest.approx(0.0) and maps[4, 28, 12] == pytest.approx(0.0)
    # The hidden tug (200-220, 50-70 detector pixels) is no target, and no penalty near its centre.
    assert (maps[0, 14:17, 51:54] < 1.0).all() and (maps[5, 14:17, 51:54] == 0.0).all()
    assert maps[5].sum() == maps[5].size - 9


def test_mirroring_moves_the_targets_with_the_pixels() -> None:
    boxes = np.asarray([[41.0, 100.0, 57.0, 124.0]], np.float32)  # centre 12.25 cells across
    maps = torch.from_numpy(targets(boxes, np.asarray([True])))[None].repeat(64, 1, 1, 1)
    images = torch.rand(64, 3, DETECTOR_SIZE[1], DETECTOR_SIZE[0])
    _, out = augment(images, maps, torch.Generator().manual_seed(0))
    flipped = out[:, 0, 28, GRID[1] - 1 - 12] == 1.0
    assert 0 < int(flipped.sum()) < 64  # some frames mirrored, some not
    assert maps[0, 3, 28, 12] == pytest.approx(0.25)
    assert torch.allclose(out[flipped, 3, 28, GRID[1] - 1 - 12], torch.tensor(0.75))
    assert torch.equal(out[~flipped], maps[~flipped])


def test_training_is_reproducible_and_writes_a_loadable_detector(tmp_path) -> None:
    first = run(TrainDetectorConfig(frames=6, epochs=1, batch_size=4, out=tmp_path / "a.pt"))
    second = run(TrainDetectorConfig(frames=6, epochs=1, batch_size=4, out=tmp_path / "b.pt"))
    assert first == second and {"recall_detector", "recall_proposals", "precision_detector"} <= set(first)
    a, b = load_detector(tmp_path / "a.pt"), load_detector(tmp_path / "b.pt")
    assert all(
        torch.equal(x, y)
        for x, y in zip(a.net.state_dict().values(), b.net.state_dict().values(), strict=True)
    )
    assert a.metadata["layouts"] == ["A"] and a.metadata["frames"] == 6
    frame = np.full((480, 640, 3), 90, np.uint8)
    boxes = a.boxes(frame, min_score=0.0, max_boxes=5)
    assert len(boxes) == 5 and all(0 <= box[0] < box[2] <= 640 for box, _ in boxes)


@pytest.mark.parametrize("layouts", [("B",), ("A", "C")])
def test_the_detector_cannot_train_on_held_out_layouts(layouts) -> None:
    with pytest.raises(ValueError, match="held-out"):
        TrainDetectorConfig(layouts=layouts)


def test_missing_or_foreign_detector_weights_are_a_clear_error(tmp_path) -> None:
    from grounding_service.lite.backend import LiteBackend

    backend = LiteBackend(
        lite=LiteConfig(detector=DetectorConfig(enabled=True, weights=tmp_path / "none.pt"))
    )
    with pytest.raises(ModelNotFoundError, match="sgnav models train-detector"):
        backend.candidates(np.zeros((48, 64, 3), np.uint8))
    foreign = tmp_path / "foreign.pt"
    torch.save({"format_version": 99}, foreign)
    with pytest.raises(ModelNotFoundError, match="not a lite detector file"):
        load_detector(foreign)
    assert LiteBackend(lite=LiteConfig(detector=DetectorConfig(enabled=False))).detector is None


def test_detector_boxes_join_the_proposals(tmp_path) -> None:
    from grounding_service.lite.backend import LiteBackend

    run(TrainDetectorConfig(frames=4, epochs=1, batch_size=4, out=tmp_path / "d.pt"))
    frame = np.zeros((240, 320, 3), np.uint8)
    frame[:100] = (150, 190, 230)
    frame[100:] = (30, 70, 100)
    frame[110:140, 60:72] = (20, 160, 50)
    off = LiteConfig(detector=DetectorConfig(enabled=False))
    plain, plain_sources, *_ = LiteBackend(lite=off).candidates(frame)
    on = DetectorConfig(enabled=True, weights=tmp_path / "d.pt", min_score=0.0, max_boxes=6, dedupe_iou=1.0)
    boxes, sources, outputs, _ = LiteBackend(lite=LiteConfig(detector=on)).candidates(frame)
    proposals = [s for s in plain_sources if not s.endswith("+refined")]
    assert (
        proposals
        and sources[: len(proposals)] == proposals
        and boxes[: len(proposals)] == plain[: len(proposals)]
    )
    assert sources[len(proposals) : len(proposals) + 6] == ["detector"] * 6 and len(outputs.iou) == len(boxes)


def test_shipped_detector_is_small_trained_on_layout_a_training_seeds_and_on_by_default() -> None:
    from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS

    assert LiteConfig().detector.enabled and LiteConfig().detector.weights == DEFAULT_DETECTOR_WEIGHTS
    assert DEFAULT_DETECTOR_WEIGHTS.stat().st_size < 1024 * 1024
    detector = load_detector(DEFAULT_DETECTOR_WEIGHTS)
    assert detector.metadata["layouts"] == ["A"] and detector.metadata["scene_seeds"].startswith(
        "sim_service.seeds.TRAINING"
    )
    # The defaults of the training command are what made the shipped file.
    defaults = TrainDetectorConfig()
    assert (detector.metadata["frames"], detector.metadata["epochs"], detector.metadata["seed"]) == (
        defaults.frames,
        defaults.epochs,
        defaults.seed,
    )
    assert detector.metadata["recall_detector"] > detector.metadata["recall_proposals"]
    assert detector.metadata["fov_range_deg"] == list(defaults.fov_range_deg)
    assert detector.metadata["fov_steps"] == defaults.fov_steps


def test_the_crop_model_trains_on_the_detector_boxes_inference_will_see(tmp_path) -> None:
    from training.lite.dataset import frame_crops
    from training.lite.train import model_classes

    run(TrainDetectorConfig(frames=4, epochs=1, batch_size=4, out=tmp_path / "d.pt"))
    detector = load_detector(tmp_path / "d.pt")
    frame = np.zeros((240, 320, 3), np.uint8)
    frame[:100] = (150, 190, 230)
    frame[100:] = (30, 70, 100)
    labels = [ObjectLabel((60, 110, 72, 140), "buoy", "green", 1.0)]
    frame[110:140, 60:72] = (20, 160, 50)
    categories, colours = model_classes()
    settings = LiteConfig(detector=DetectorConfig(min_score=0.0, max_boxes=5, dedupe_iou=1.0))
    plain = frame_crops(frame, labels, categories, colours, np.random.default_rng(0), settings)
    with_detector = frame_crops(
        frame, labels, categories, colours, np.random.default_rng(0), settings, detector
    )
    expected = [box for box, _ in detector.boxes(frame, 0.0, 5)]
    assert len(with_detector) == len(plain) + 5
    gaps = np.abs(with_detector.boxes[None, :, :] - np.asarray(expected, np.float32)[:, None, :]).max(axis=2)
    assert (gaps.min(axis=1) < 1e-3).all()  # every detector box is among the training crops


def test_input_size_keeps_the_aspect_and_the_training_width() -> None:
    from grounding_service.lite.detector import input_size

    assert input_size(640, 480) == input_size(320, 240) == input_size(1600, 1200) == DETECTOR_SIZE
    assert input_size(1280, 720) == (320, 176)  # 16:9: 180 rows, to a multiple of 16
    assert input_size(546, 709) == (320, 416)  # portrait
    assert input_size(4000, 100) == (320, 16)  # never a side of 0


def test_a_taller_frame_is_read_at_the_same_scale_not_squeezed() -> None:
    """Rows of sky and water added above and below a render leave the boxes where they were."""
    import cv2

    from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS
    from services.geometry import iou
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.seeds import TRAINING
    from sim_service.world import build_scene

    scene = build_scene(2, layout="A", distractors="all", seed=TRAINING.start + 7, protocol="paper")
    image, truth = Renderer(CameraConfig()).render(scene, scene.start_pose, 0.0)
    pad = 128  # 64 detector rows: a whole number of the network's coarsest cells
    taller = cv2.copyMakeBorder(image, pad, pad, 0, 0, cv2.BORDER_REPLICATE)
    detector = load_detector(DEFAULT_DETECTOR_WEIGHTS)
    plain = [box for box, score in detector.boxes(image, 0.3, 20)]
    padded = [(x1, y1 - pad, x2, y2 - pad) for (x1, y1, x2, y2), _ in detector.boxes(taller, 0.3, 20)]
    assert len(plain) >= 3
    kept = [max(iou(box, other) for other in padded) for box in plain]
    assert min(kept) >= 0.8, kept


def test_field_of_view_randomisation_shows_objects_at_other_sizes() -> None:
    from training.lite.detector_train import render_frames

    def median_height(fov: tuple[float, float]) -> float:
        config = TrainDetectorConfig(fov_range_deg=fov, fov_steps=2)
        images, _, truth = render_frames(48, "train", config)
        native = truth[24:]  # the first half: the onboard camera's 640x480, resized
        heights = [box[3] - box[1] for boxes, learnable in native for box in boxes[learnable]]
        assert images.shape[1:3] == (DETECTOR_SIZE[1], DETECTOR_SIZE[0])
        return float(np.median(heights))

    # A wide lens shows the same kind of scene much smaller than a narrow one.
    assert median_height((119.0, 120.0)) < 0.6 * median_height((50.0, 51.0))
    with pytest.raises(ValueError, match="fov_range_deg"):
        TrainDetectorConfig(fov_range_deg=(100.0, 60.0))


def test_train_detector_refuses_a_range_and_a_fixed_field_of_view_together(tmp_path) -> None:
    from sgnav.cli import main

    for args in (["--fov-range", "60", "100", "--fixed-fov"], ["--fov-range", "100", "60"]):
        with pytest.raises(SystemExit) as exit_info:
            main(["models", "train-detector", *args, "--out", str(tmp_path / "d.pt")])
        assert exit_info.value.code != 0, args
    assert not (tmp_path / "d.pt").exists()
    assert TrainDetectorConfig(fov_range_deg=()).fov_range_deg is None  # what --fixed-fov passes
