"""Crop windows, crop extraction and the crop model's output record (no torch here).

The backend and the training data share these, so inference cuts crops exactly as training did.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Crop side fed to the network, pixels.
CROP_SIZE = 32
#: Smallest crop window, pixels of the input image (tiny distant objects keep some context).
MIN_WINDOW_PX = 8
#: Where the box bottom sits in its crop window, as a fraction of the window height from the top.
WINDOW_BOTTOM_ANCHOR = 0.8


def crop_window(box: tuple[float, float, float, float], context: float) -> tuple[int, int, int, int]:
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


def extract_crops(
    image: np.ndarray, boxes: list[tuple[float, float, float, float]], context: float
) -> np.ndarray:
    """Square context crops of ``boxes``, resized to CROP_SIZE; parts beyond the image edge replicate it.

    Args:
        image: HxWx3 uint8 RGB.
        boxes: ``(x1, y1, x2, y2)`` pixels.
        context: window side over the box's longer side.

    Returns:
        (N, CROP_SIZE, CROP_SIZE, 3) uint8.
    """
    height, width = image.shape[:2]
    out = np.empty((len(boxes), CROP_SIZE, CROP_SIZE, 3), np.uint8)
    double = (2 * CROP_SIZE, 2 * CROP_SIZE)
    for i, box in enumerate(boxes):
        left, top, right, bottom = crop_window(box, context)
        x1, y1 = min(max(0, left), width - 1), min(max(0, top), height - 1)
        x2, y2 = max(min(width, right), x1 + 1), max(min(height, bottom), y1 + 1)
        patch = image[y1:y2, x1:x2]
        if (x1, y1, x2, y2) != (left, top, right, bottom):
            pads = [max(0, v) for v in (y1 - top, bottom - y2, x1 - left, right - x2)]
            patch = cv2.copyMakeBorder(patch, *pads, cv2.BORDER_REPLICATE)
        # Bilinear to twice the crop side, then an exact 2x2 average: a fixed, cheap
        # anti-aliased resize (INTER_AREA at arbitrary ratios costs ~10x more).
        out[i] = cv2.resize(
            cv2.resize(patch, double, interpolation=cv2.INTER_LINEAR),
            (CROP_SIZE, CROP_SIZE),
            interpolation=cv2.INTER_AREA,
        )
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


def regression_targets(
    box: tuple[float, float, float, float], target: tuple[float, float, float, float], context: float
) -> np.ndarray:
    """Offsets of ``target``'s edges from ``box``'s, in units of ``box``'s crop-window side, (4,)."""
    left, _, right, _ = crop_window(box, context)
    side = float(right - left)
    return (np.asarray(target, np.float32) - np.asarray(box, np.float32)) / side


def apply_deltas(
    box: tuple[float, float, float, float], deltas: np.ndarray, context: float
) -> tuple[float, ...]:
    """The box that ``deltas`` (from :func:`regression_targets`' units) describe, pixels."""
    left, _, right, _ = crop_window(box, context)
    refined = np.asarray(box, np.float64) + np.asarray(deltas, np.float64) * float(right - left)
    x1, x2 = sorted((refined[0], refined[2]))
    y1, y2 = sorted((refined[1], refined[3]))
    return (float(x1), float(y1), float(max(x2, x1 + 1.0)), float(max(y2, y1 + 1.0)))
