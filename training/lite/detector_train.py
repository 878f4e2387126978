"""Training of the lite instance detector (:mod:`grounding_service.lite.detector`) on rendered frames.

Targets per frame, at the detector's input scale and output stride (CenterNet / TTFNet style):

  * a centre heatmap: an elliptical Gaussian per object (sigma = ``SIGMA_SHARE`` of the box side
    in cells, at least ``SIGMA_MIN``), 1 at the cell holding the box centre, the maximum where
    objects overlap; objects too small or too hidden to learn are masked out of the loss instead;
  * at each centre cell: the centre's offset in the cell and ``log(side / STRIDE)`` of the box.

Where two centres fall into one cell the smaller box keeps it (small objects are otherwise lost).
Samples are random windows of the shrunk frames, at a random zoom and mirrored at random.
Losses: the penalty-reduced focal loss on the heatmap (normalised by the number of centres), L1
on offsets and log sizes at the centres.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from grounding_service.lite.detector import STRIDE, input_scale

#: Gaussian spread per axis as a share of the box side, in cells, and its floor.
SIGMA_SHARE = 0.16
SIGMA_MIN = 0.45
#: Objects smaller than this (shorter side, detector-input pixels) or less visible are ignored.
MIN_SIDE_INPUT_PX = 1.0
MIN_VISIBLE = 0.25
#: Training window (width, height) in detector-input pixels (multiples of 16) and zoom range.
WINDOW = (224, 160)
ZOOM = (0.75, 1.35)
#: Loss weights.
SIZE_WEIGHT = 1.0
OFFSET_WEIGHT = 1.0


def shrink(image: np.ndarray, scale: float, max_side: int) -> tuple[np.ndarray, float]:
    """The frame at the detector's input size, and the factor used."""
    factor = input_scale(image.shape[1], image.shape[0], scale, max_side)
    size = (max(8, int(round(image.shape[1] * factor))), max(8, int(round(image.shape[0] * factor))))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), factor


def targets(
    boxes: np.ndarray, visible: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Training targets of one input image.

    Args:
        boxes: (N, 4) boxes in input pixels.
        visible: (N,) visible fractions.
        height: input height, pixels.
        width: input width, pixels.

    Returns:
        ``(heat (h, w), weight (h, w), regression (4, h, w), centres (h, w) bool)``: heatmap,
        per-cell loss weight (0 around ignored objects), offset x/y and log size w/h targets
        (valid at centres), and the centre cells.
    """
    h, w = math.ceil(height / STRIDE), math.ceil(width / STRIDE)
    heat = np.zeros((h, w), np.float32)
    weight = np.ones((h, w), np.float32)
    regression = np.zeros((4, h, w), np.float32)
    centres = np.zeros((h, w), bool)
    rows, cols = np.arange(h, dtype=np.float32)[:, None] + 0.5, np.arange(w, dtype=np.float32)[None, :] + 0.5
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) if len(boxes) else np.zeros(0)
    for k in np.argsort(-areas, kind="stable"):  # large first: smaller boxes overwrite shared cells
        x1, y1, x2, y2 = boxes[k]
        bw, bh = x2 - x1, y2 - y1
        cx, cy = (x1 + x2) / 2 / STRIDE, (y1 + y2) / 2 / STRIDE
        if bw <= 0 or bh <= 0 or not (0 <= cx < w and 0 <= cy < h):
            continue
        if min(bw, bh) < MIN_SIDE_INPUT_PX or visible[k] < MIN_VISIBLE:
            r0, r1 = max(0, int(cy) - 1), min(h, int(cy) + 2)
            c0, c1 = max(0, int(cx) - 1), min(w, int(cx) + 2)
            weight[r0:r1, c0:c1] = 0.0
            continue
        sx = max(SIGMA_MIN, SIGMA_SHARE * bw / STRIDE)
        sy = max(SIGMA_MIN, SIGMA_SHARE * bh / STRIDE)
        gauss = np.exp(-((cols - cx) ** 2) / (2 * sx * sx) - ((rows - cy) ** 2) / (2 * sy * sy))
        np.maximum(heat, gauss, out=heat)
        r, c = int(cy), int(cx)
        heat[r, c] = 1.0
        centres[r, c] = True
        regression[:, r, c] = (cx - c, cy - r, math.log(bw / STRIDE), math.log(bh / STRIDE))
    return heat, weight, regression, centres


def sample_window(
    image: np.ndarray, boxes: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A random zoomed, mirrored window of a shrunk frame and its boxes (input pixels, clipped)."""
    zoom = math.exp(rng.uniform(math.log(ZOOM[0]), math.log(ZOOM[1])))
    height, width = image.shape[:2]
    zoomed = cv2.resize(
        image, (max(1, int(width * zoom)), max(1, int(height * zoom))), interpolation=cv2.INTER_LINEAR
    )
    boxes = boxes * zoom
    ww, wh = WINDOW
    zh, zw = zoomed.shape[:2]
    canvas = np.empty((wh, ww, 3), np.uint8)
    canvas[:] = zoomed.reshape(-1, 3).mean(axis=0).astype(np.uint8)
    x0 = int(rng.integers(min(0, zw - ww), max(0, zw - ww) + 1))
    y0 = int(rng.integers(min(0, zh - wh), max(0, zh - wh) + 1))
    sx0, sy0 = max(0, x0), max(0, y0)
    sx1, sy1 = min(zw, x0 + ww), min(zh, y0 + wh)
    canvas[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = zoomed[sy0:sy1, sx0:sx1]
    shifted = boxes - np.array([x0, y0, x0, y0], np.float32)
    clipped = np.clip(shifted, [0, 0, 0, 0], [ww, wh, ww, wh])
    if rng.uniform() < 0.5:
        canvas = canvas[:, ::-1].copy()
        clipped = np.stack([ww - clipped[:, 2], clipped[:, 1], ww - clipped[:, 0], clipped[:, 3]], 1)
    return canvas, clipped.astype(np.float32)


def focal_loss(logits, heat, weight):
    """Penalty-reduced pixel-wise focal loss (CenterNet), summed over cells; also returns the centre count."""
    import torch
    import torch.nn.functional as F

    p = torch.sigmoid(logits)
    positive = heat >= 1.0
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)
    pos = -((1 - p) ** 2) * log_p * positive
    neg = -((1 - heat) ** 4) * p**2 * log_not_p * (~positive) * weight
    return (pos + neg).sum(), positive.sum()
