"""Box geometry (``services.geometry``): IoU in its three forms, normalisation, clipping."""

from __future__ import annotations

import numpy as np
import pytest

from services.geometry import (
    area,
    clip_box,
    clip_box_min_size,
    iou,
    iou_matrix,
    normalise_box,
    paired_iou,
)

BOXES = [
    (0.0, 0.0, 10.0, 10.0),
    (5.0, 0.0, 15.0, 10.0),
    (2.0, 2.0, 3.0, 3.0),
    (20.0, 20.0, 30.0, 25.0),
    (0.0, 0.0, 0.0, 0.0),  # empty
    (10.0, 10.0, 0.0, 0.0),  # inverted
    (4.5, 1.25, 9.75, 30.0),
]


def test_iou_values() -> None:
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert iou((0, 0, 40, 40), (20, 0, 60, 40)) == pytest.approx(1 / 3)
    assert iou((0, 0, 1, 1), (2, 2, 3, 3)) == 0.0  # disjoint
    assert iou((0, 0, 10, 10), (10, 0, 20, 10)) == 0.0  # touching
    assert iou((0, 0, 0, 0), (0, 0, 0, 0)) == 0.0  # empty
    assert iou((10, 10, 0, 0), (0, 0, 10, 10)) == 0.0  # inverted
    assert iou([0, 0, 10, 10], np.array([0.0, 0.0, 5.0, 10.0])) == pytest.approx(0.5)


def _unclamped_iou(a, b) -> float:
    """The IoU the grounding filter, the lite proposals and the benchmark used (areas not clamped)."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def test_iou_equals_the_unclamped_copies_it_replaced() -> None:
    rng = np.random.default_rng(0)
    corners = rng.uniform(-20, 60, (400, 4))  # a quarter of them inverted in x or y
    pairs = [(tuple(a), tuple(b)) for a, b in zip(corners[:200], corners[200:], strict=True)]
    pairs += [(a, b) for a in BOXES for b in BOXES]
    for a, b in pairs:
        assert iou(a, b) == _unclamped_iou(a, b)


def test_matrix_and_paired_iou_agree_with_scalar_iou() -> None:
    boxes = np.array(BOXES)
    matrix = iou_matrix(boxes, boxes[:4])
    assert matrix.shape == (len(BOXES), 4)
    for i, a in enumerate(BOXES):
        for j, b in enumerate(BOXES[:4]):
            assert matrix[i, j] == pytest.approx(iou(a, b), abs=1e-12)
    paired = paired_iou(boxes, boxes[::-1])
    assert paired.shape == (len(BOXES),)
    np.testing.assert_allclose(paired, [iou(a, b) for a, b in zip(BOXES, BOXES[::-1], strict=True)])
    assert np.all(np.isfinite(matrix)) and np.all(np.isfinite(paired))


def test_matrix_iou_keeps_float32() -> None:
    boxes = np.array(BOXES[:4], np.float32)
    assert iou_matrix(boxes, boxes).dtype == np.float32
    assert np.diag(iou_matrix(boxes, boxes)).tolist() == [1.0, 1.0, 1.0, 1.0]


def test_area() -> None:
    np.testing.assert_array_equal(area(np.array(BOXES[:4])), [100.0, 100.0, 1.0, 50.0])


def test_normalise_box() -> None:
    assert normalise_box((32, 24, 160, 120), 320, 240) == (0.1, 0.1, 0.5, 0.5)


def test_clip_box_clips_and_orders_corners() -> None:
    assert clip_box((-50, -10, 50, 90), 100, 100) == (0.0, 0.0, 50.0, 90.0)
    assert clip_box((120, 80, 30, 130), 100, 100) == (30.0, 80.0, 100.0, 100.0)
    assert clip_box((10, 10, 20, 20), 100, 100) == (10.0, 10.0, 20.0, 20.0)


def test_clip_box_min_size_keeps_a_pixel() -> None:
    assert clip_box_min_size((-5, -5, 50, 60), 100, 80) == (0.0, 0.0, 50.0, 60.0)
    assert clip_box_min_size((99.5, 10, 130, 10.2), 100, 80) == (99.0, 10.0, 100.0, 11.0)
    assert clip_box_min_size((-10, -10, -5, -5), 100, 80) == (0.0, 0.0, 1.0, 1.0)
    assert clip_box_min_size((10, 10, 11, 11), 100, 80, min_side=4.0) == (10.0, 10.0, 14.0, 14.0)
