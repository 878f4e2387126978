"""Crop windows, crop extraction and the crop model's output record (no torch here).

The backend and the training data share these, so inference cuts crops exactly as training did.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.geometry import Box

#: Crop side fed to the network, pixels.
CROP_SIZE = 24
#: Smallest crop window, pixels of the input image (tiny distant objects keep some context).
MIN_WINDOW_PX = 8
#: Where the box bottom sits in its crop window, as a fraction of the window height from the top.
WINDOW_BOTTOM_ANCHOR = 0.8
#: Channels of a crop: R, G, B and the box mask (255 inside the box, 0 around it), which tells
#: the model which part of the window the box frames (a narrow piece and the whole object have
#: the same window).
CROP_CHANNELS = 4


def crop_window(box: Box, context: float) -> tuple[int, int, int, int]:
    """Square window around a box, pixels: side = context x the longer box side (>= MIN_WINDOW_PX).

    Centred horizontally; vertically the box bottom sits at WINDOW_BOTTOM_ANCHOR of the window
    height (but the box stays inside), because objects rise from the water: a seed on a hull
    needs the room above it where the cabin and mast are.
    """
    x1, y1, x2, y2 = box
    side = max(MIN_WINDOW_PX, context * max(x2 - x1, y2 - y1))
    top = min(y2 - WINDOW_BOTTOM_ANCHOR * side, (y1 + y2) / 2 - side / 2)
    left = (x1 + x2) / 2 - side / 2
    left_px, top_px, size = int(round(left)), int(round(top)), int(round(side))
    return left_px, top_px, left_px + size, top_px + size


def crop_windows(boxes: np.ndarray, context: float) -> np.ndarray:
    """:func:`crop_window` of many boxes at once: (N, 4) float boxes -> (N, 4) int windows."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    side = np.maximum(
        MIN_WINDOW_PX, context * np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    )
    top = np.minimum(boxes[:, 3] - WINDOW_BOTTOM_ANCHOR * side, (boxes[:, 1] + boxes[:, 3]) / 2 - side / 2)
    left = (boxes[:, 0] + boxes[:, 2]) / 2 - side / 2
    # np.round rounds half to even like Python's round(), so both functions agree exactly.
    left_px, top_px, size = np.round(left), np.round(top), np.round(side)
    return np.stack([left_px, top_px, left_px + size, top_px + size], 1).astype(np.int64)


def extract_crops(image: np.ndarray, boxes: list[Box], context: float) -> np.ndarray:
    """Square context crops of ``boxes``, resized to CROP_SIZE; parts beyond the image edge replicate it.

    Args:
        image: HxWx3 uint8 RGB.
        boxes: ``(x1, y1, x2, y2)`` pixels.
        context: window side over the box's longer side.

    Returns:
        (N, CROP_SIZE, CROP_SIZE, CROP_CHANNELS) uint8: RGB and the box mask.
    """
    height, width = image.shape[:2]
    if not len(boxes):
        return np.empty((0, CROP_SIZE, CROP_SIZE, CROP_CHANNELS), np.uint8)
    box_array = np.asarray(boxes, np.float64).reshape(-1, 4)
    windows = crop_windows(box_array, context)
    # Each window's part inside the image (at least one pixel), and how far it reaches beyond.
    left, top, right, bottom = windows.T
    x1, y1 = np.minimum(np.maximum(left, 0), width - 1), np.minimum(np.maximum(top, 0), height - 1)
    x2, y2 = np.maximum(np.minimum(width, right), x1 + 1), np.maximum(np.minimum(height, bottom), y1 + 1)
    pads = np.maximum(0, np.stack([y1 - top, bottom - y2, x1 - left, right - x2], 1))
    # Large windows: bilinear to twice the crop side, then an exact 2x2 average (a fixed, cheap
    # anti-aliased resize; INTER_AREA at arbitrary ratios costs ~10x more). The averages of all
    # of them are one INTER_AREA call over the doubled crops stacked in a column: at an exact
    # factor of 2 each output pixel is its own 2x2 block's mean, so no crop sees its neighbour.
    large = right - left > 2 * CROP_SIZE
    rgb = np.empty((len(boxes), CROP_SIZE, CROP_SIZE, 3), np.uint8)
    doubled = np.empty((int(large.sum()), 2 * CROP_SIZE, 2 * CROP_SIZE, 3), np.uint8)
    slots = np.cumsum(large) - 1  # the row of doubled of each large window
    double = (2 * CROP_SIZE, 2 * CROP_SIZE)
    placements = zip(*(a.tolist() for a in (x1, y1, x2, y2, pads, large, slots)), strict=True)
    for i, (xa, ya, xb, yb, pad, is_large, slot) in enumerate(placements):
        patch = image[ya:yb, xa:xb]
        if any(pad):
            patch = cv2.copyMakeBorder(patch, *pad, cv2.BORDER_REPLICATE)
        if is_large:
            cv2.resize(patch, double, dst=doubled[slot], interpolation=cv2.INTER_LINEAR)
        else:
            cv2.resize(patch, (CROP_SIZE, CROP_SIZE), dst=rgb[i], interpolation=cv2.INTER_LINEAR)
    if len(doubled):
        column = doubled.reshape(-1, 2 * CROP_SIZE, 3)
        halved = cv2.resize(column, (CROP_SIZE, len(column) // 2), interpolation=cv2.INTER_AREA)
        rgb[large] = halved.reshape(-1, CROP_SIZE, CROP_SIZE, 3)
    # RGB to RGBA in one OpenCV pass (a strided numpy copy into 4 channels costs ~15x more); the
    # fourth channel then becomes the box mask.
    out = cv2.cvtColor(rgb.reshape(-1, CROP_SIZE, 3), cv2.COLOR_RGB2RGBA).reshape(-1, CROP_SIZE, CROP_SIZE, 4)
    # The box mask channel, for all crops at once.
    scale = CROP_SIZE / (windows[:, 2] - windows[:, 0])
    edges = np.round((box_array - windows[:, [0, 1, 0, 1]]) * scale[:, None])
    edges[:, 2:] = np.maximum(edges[:, 2:], edges[:, :2] + 1)
    grid = np.arange(CROP_SIZE)
    columns = (grid[None, :] >= edges[:, 0:1]) & (grid[None, :] < edges[:, 2:3])
    rows = (grid[None, :] >= edges[:, 1:2]) & (grid[None, :] < edges[:, 3:4])
    out[:, :, :, 3] = (rows[:, :, None] & columns[:, None, :]) * np.uint8(255)
    return out


@dataclass(frozen=True)
class CropOutputs:
    """Crop-model outputs for N crops (float32 arrays).

    Attributes:
        p_category: (N, C) probabilities; the last column is background.
        p_colour: (N, K) probabilities.
        iou: (N,) predicted IoU of each box with the object it covers.
        deltas: (N, 4) predicted object-edge offsets (x1, y1, x2, y2) in crop-window sides.
    """

    p_category: np.ndarray
    p_colour: np.ndarray
    iou: np.ndarray
    deltas: np.ndarray

    @staticmethod
    def empty(n_categories: int, n_colours: int) -> CropOutputs:
        return CropOutputs(
            np.zeros((0, n_categories), np.float32),
            np.zeros((0, n_colours), np.float32),
            np.zeros(0, np.float32),
            np.zeros((0, 4), np.float32),
        )

    def take(self, index: list[int] | np.ndarray) -> CropOutputs:
        """The rows ``index``."""
        return CropOutputs(self.p_category[index], self.p_colour[index], self.iou[index], self.deltas[index])

    @staticmethod
    def stack(parts: list[CropOutputs]) -> CropOutputs:
        return CropOutputs(
            *(
                np.concatenate([getattr(p, f) for p in parts])
                for f in ("p_category", "p_colour", "iou", "deltas")
            )
        )


def regression_targets(box: Box, target: Box, context: float) -> np.ndarray:
    """Offsets of ``target``'s edges from ``box``'s, in units of ``box``'s crop-window side, (4,)."""
    left, _, right, _ = crop_window(box, context)
    side = float(right - left)
    return (np.asarray(target, np.float32) - np.asarray(box, np.float32)) / side


def apply_deltas(box: Box, deltas: np.ndarray, context: float) -> tuple[float, ...]:
    """The box that ``deltas`` (from :func:`regression_targets`' units) describe, pixels."""
    return tuple(apply_deltas_rows(np.asarray(box)[None], np.asarray(deltas)[None], context)[0].tolist())


def apply_deltas_rows(boxes: np.ndarray, deltas: np.ndarray, context: float) -> np.ndarray:
    """:func:`apply_deltas` of many boxes at once: (N, 4) boxes and deltas -> (N, 4) float64 boxes,
    each at least one pixel wide and tall."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    windows = crop_windows(boxes, context)
    sides = (windows[:, 2] - windows[:, 0]).astype(np.float64)
    refined = boxes + np.asarray(deltas, np.float64).reshape(-1, 4) * sides[:, None]
    x1, x2 = np.minimum(refined[:, 0], refined[:, 2]), np.maximum(refined[:, 0], refined[:, 2])
    y1, y2 = np.minimum(refined[:, 1], refined[:, 3]), np.maximum(refined[:, 1], refined[:, 3])
    return np.stack([x1, y1, np.maximum(x2, x1 + 1.0), np.maximum(y2, y1 + 1.0)], 1)
