"""Axis-aligned boxes ``(x1, y1, x2, y2)``: the one home of IoU, normalisation and clipping.

Boxes are in pixels unless a function says otherwise; ``x1 <= x2`` and ``y1 <= y2`` for a proper box.
The scalar :func:`iou` takes any sequence of four numbers; the array forms take ``(N, 4)`` arrays and keep
their dtype.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: An ``(x1, y1, x2, y2)`` box.
Box = tuple[float, float, float, float]
#: Floor of the union in the array IoUs: keeps the division finite where the union is (nearly) empty.
UNION_EPS = 1e-12


def iou(a: Box | Sequence[float], b: Box | Sequence[float]) -> float:
    """Intersection over union of two boxes; 0 when they are disjoint, empty or inverted."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    area_a = max(0.0, a[2] - a[0]) * max(0.0, a[3] - a[1])
    area_b = max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])
    union = area_a + area_b - inter
    return inter / union if union > 0.0 else 0.0


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``(N, 4)`` ``a`` with every box in ``(M, 4)`` ``b``, ``(N, M)``; 0 where the
    union is empty."""
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, UNION_EPS), 0.0)


def paired_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of each box in ``(N, 4)`` ``a`` with the box in the same row of ``b``, ``(N,)``."""
    ix = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = ix * iy
    union = area(a) + area(b) - inter
    return np.where(union > 0, inter / np.maximum(union, UNION_EPS), 0.0)


def area(boxes: np.ndarray) -> np.ndarray:
    """Signed area ``(x2 - x1) (y2 - y1)`` of each row of an ``(N, 4)`` box array."""
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])


def normalise_box(box: Box | Sequence[float], width: float, height: float) -> Box:
    """A pixel box in ``[0, 1]`` image coordinates: x by ``width``, y by ``height``."""
    return (box[0] / width, box[1] / height, box[2] / width, box[3] / height)


def clip_box(box: Box | Sequence[float], width: float, height: float) -> Box:
    """``box`` with each corner clipped to the ``width`` x ``height`` image, corners in order."""
    x1, x2 = sorted((min(max(float(box[0]), 0.0), width), min(max(float(box[2]), 0.0), width)))
    y1, y2 = sorted((min(max(float(box[1]), 0.0), height), min(max(float(box[3]), 0.0), height)))
    return (x1, y1, x2, y2)


def clip_box_min_size(box: Box | Sequence[float], width: int, height: int, min_side: float = 1.0) -> Box:
    """``box`` clipped to the image and at least ``min_side`` pixels wide and tall (a crop never empties).

    The corner ``x1`` stays within ``[0, width - min_side]`` and ``x2`` within ``[min_side, width]`` (same
    for y); a box thinner than ``min_side`` grows to the right and down.
    """
    x1, x2 = min(max(box[0], 0.0), width - min_side), min(max(box[2], min_side), float(width))
    y1, y2 = min(max(box[1], 0.0), height - min_side), min(max(box[3], min_side), float(height))
    return (x1, y1, max(x2, x1 + min_side), max(y2, y1 + min_side))
