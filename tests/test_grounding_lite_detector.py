"""The lite instance detector: decoding, training targets, weights I/O, and instances on renders."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounding_service.lite.detector import (
    OUTPUTS,
    STRIDE,
    DetectorNet,
    decode,
    fold_batchnorm,
    input_scale,
    load_detector,
    save_detector,
    to_input,
)
from services.errors import ModelNotFoundError
from services.geometry import iou
from training.lite.detector_train import sample_window, targets


def _outputs_with_peaks(
    peaks: list[tuple[int, int, float, float, float]], h: int = 30, w: int = 40
) -> np.ndarray:
    """Raw outputs with objectness peaks at (row, col) of probability p and box size (w, h) in input px."""
    out = np.zeros((OUTPUTS, h, w), np.float32)
    out[0] = -6.0
    for row, col, p, bw, bh in peaks:
        out[0, row, col] = np.log(p / (1 - p))
        out[3, row, col], out[4, row, col] = np.log(bw / STRIDE), np.log(bh / STRIDE)
    return out


def test_two_adjacent_peaks_decode_to_two_boxes_in_frame_pixels() -> None:
    outputs = _outputs_with_peaks([(10, 10, 0.9, 16, 8), (10, 12, 0.6, 40, 24), (20, 30, 0.05, 8, 8)])
    boxes, scores = decode(outputs, factor=0.5, threshold=0.1, max_instances=8)
    assert len(boxes) == 2 and scores[0] == pytest.approx(0.9, abs=1e-5) and scores[1] < scores[0]
    # centre of cell (10, 10) with offset sigmoid(0) = 0.5, in frame pixels at factor 0.5
    centre = 10.5 * STRIDE / 0.5
    np.testing.assert_allclose(boxes[0], [centre - 16, centre - 8, centre + 16, centre + 8], atol=1e-4)
    assert decode(outputs, 0.5, 0.1, max_instances=1)[0].shape == (1, 4)
    assert decode(_outputs_with_peaks([]), 0.5, 0.1, 8)[0].shape == (0, 4)


def test_a_plateau_of_equal_neighbours_is_one_box_per_local_maximum_only() -> None:
    outputs = _outputs_with_peaks([(5, 5, 0.8, 16, 16), (5, 6, 0.7, 16, 16)])
    boxes, _ = decode(outputs, 1.0, 0.1, 8)
    assert len(boxes) == 1  # the weaker neighbour of a peak is not a peak


def test_targets_give_overlapping_objects_a_centre_each() -> None:
    # A small boat in front of a big ship, both of one colour: two centres, two sizes.
    boxes = np.array([[40, 40, 200, 100], [60, 60, 100, 90]], np.float32)
    heat, weight, regression, centres = targets(boxes, np.array([1.0, 0.9]), 160, 224)
    assert (
        heat.shape == (160 // STRIDE, 224 // STRIDE) and centres.sum() == 2 and (heat[centres] == 1.0).all()
    )
    rows, cols = np.nonzero(centres)
    sizes = {
        (
            round(float(np.exp(regression[2, r, c]) * STRIDE)),
            round(float(np.exp(regression[3, r, c]) * STRIDE)),
        )
        for r, c in zip(rows, cols, strict=True)
    }
    assert sizes == {(160, 60), (40, 30)}
    assert (weight == 1.0).all()
    # Too small or too hidden: no centre, and no penalty around it either.
    heat, weight, _, centres = targets(np.array([[10, 10, 10.5, 11]], np.float32), np.array([1.0]), 160, 224)
    assert not centres.any() and (weight == 0).any()


def test_training_windows_keep_boxes_on_their_pixels() -> None:
    image = np.zeros((240, 320, 3), np.uint8)
    image[100:120, 150:170] = 255
    rng = np.random.default_rng(0)
    for _ in range(20):
        window, boxes = sample_window(image, np.array([[150, 100, 170, 120]], np.float32), rng)
        x1, y1, x2, y2 = boxes[0]
        if x2 - x1 >= 4 and y2 - y1 >= 4:
            inside = window[int(y1) + 1 : int(y2) - 1, int(x1) + 1 : int(x2) - 1]
            assert inside.mean() > 200


def test_weights_round_trip_with_batchnorm_folded(tmp_path) -> None:
    torch.manual_seed(0)
    net = DetectorNet()
    net.train()
    net(torch.randn(4, 3, 96, 128))  # move BN running statistics off their init
    net.eval()
    image = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    with torch.inference_mode():
        expected = net(to_input(image, 1.0)).numpy()
    path = tmp_path / "detector.pt"
    save_detector(net, path, {"seed": 0})
    loaded = load_detector(path)
    assert loaded.metadata == {"seed": 0}
    np.testing.assert_allclose(loaded.raw(image, 1.0), expected[0], atol=1e-4)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in loaded.net.modules())
    folded = DetectorNet().eval()
    fold_batchnorm(folded)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())


def test_missing_or_foreign_detector_weights_raise_a_clear_error(tmp_path) -> None:
    with pytest.raises(ModelNotFoundError, match="train-lite"):
        load_detector(tmp_path / "absent.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"hello": torch.zeros(1)}, foreign)
    with pytest.raises(ModelNotFoundError, match="not a lite detector file"):
        load_detector(foreign)


def test_input_scale_caps_the_longer_side() -> None:
    assert input_scale(640, 480, 0.5, 360) == 0.5
    assert input_scale(546, 709, 0.5, 320) == pytest.approx(320 / 709)
    assert to_input(np.zeros((480, 640, 3), np.uint8), 0.5).shape == (1, 3, 240, 320)


def test_overlapping_same_coloured_vessels_get_a_box_each() -> None:
    """Task 3 from the start pose with every Exp-3 distractor: the yellow patrol boat stands in front
    of the yellow tug and the yellow container ship. Each visible one gets its own instance box."""
    from grounding_service.lite.backend import LiteBackend
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import build_scene

    backend = LiteBackend()
    renderer = Renderer(CameraConfig())
    hits = total = 0
    for seed in (1_000_000, 1_000_001, 1_000_002):  # evaluation seeds: never trained on
        scene = build_scene(3, "A", "all", seed=seed)
        image, truth = renderer.render(scene, scene.start_pose, 0.0)
        yellow = [
            o
            for o in truth.objects
            if o.colour == "yellow"
            and o.box is not None
            and o.visible_fraction >= 0.5
            and min(o.box[2] - o.box[0], o.box[3] - o.box[1]) >= 6
        ]
        boxes = backend.candidates(image)[0]  # instances and their refined boxes
        for obj in yellow:
            total += 1
            hits += max((iou(b, obj.box) for b in boxes), default=0.0) >= 0.5
    assert total >= 6 and hits >= total - 1, (hits, total)
