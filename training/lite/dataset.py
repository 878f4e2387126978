"""Training crops for the lite crop model, generated from simulator renders.

Training data is the one place the lite backend meets the simulator: frames are rendered with
their per-object labels (category, colour, pixel box) and cut into crops the way inference cuts
them. Crops come from three sources per frame:
  * the first boxes of inference itself (colour proposals and, when given, the instance detector's
    boxes: :func:`grounding_service.lite.backend.first_boxes`), so the model learns exactly the boxes
    it will see, including partial and merged ones;
  * jittered labelled boxes (more positives, robustness to loose boxes);
  * random boxes anywhere (water, sky, shoreline, structures: background).
Each crop is labelled by the labelled object it overlaps best (IoU):
  * IoU >= POSITIVE_IOU: that object's category and colour;
  * a part of one object (IoU >= PART_IOU and most of the crop box inside the object): its
    category (not its colour: a white cabin is part of a yellow boat);
  * IoU < BACKGROUND_IOU and no part: background;
  * otherwise (and crops of mostly hidden objects): no category target.
The IoU itself is the localisation target; the box regression target is the object's edges,
for every crop overlapping an object (IoU >= PART_IOU) whose window contains that object.

Runtime modules never import this one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from grounding_service.lite.backend import first_boxes
from grounding_service.lite.config import LiteConfig
from grounding_service.lite.crops import crop_window, extract_crops, regression_targets
from services import geometry
from services.geometry import Box

#: A crop whose best IoU reaches this is a positive of that object.
POSITIVE_IOU = 0.5
#: A crop whose best IoU is below this is background (unless it is a part).
BACKGROUND_IOU = 0.3
#: Parts: IoU at least this and at least PART_INSIDE of the crop box inside the object.
PART_IOU = 0.1
PART_INSIDE = 0.7
#: Regression targets only for objects reaching at most this far (window sides) out of the window.
REGRESSION_SLACK = 0.05
#: Objects less visible than this (occlusion, image edge) give no category target.
MIN_VISIBLE_FRACTION = 0.5
#: Labelled boxes with a shorter side (pixels) are too small to learn from.
MIN_LABEL_SIDE_PX = 2.0
#: Jittered copies per labelled object per frame, and their relative shift / log-scale spread.
JITTER_PER_OBJECT = 2
JITTER_SHIFT = 0.15
JITTER_LOG_SCALE = 0.2
#: Random boxes per frame, their side range (pixels) and aspect (w/h) range.
RANDOM_PER_FRAME = 4
RANDOM_SIDE_PX = (6.0, 160.0)
RANDOM_ASPECT = (0.3, 4.0)
#: Label of crops without a category target.
IGNORE = -1


@dataclass(frozen=True)
class ObjectLabel:
    """One labelled object in a rendered frame (pixels, full resolution)."""

    box: Box
    category: str
    colour: str
    visible_fraction: float


@dataclass
class CropSet:
    """Crops with their targets, as numpy arrays of equal length."""

    crops: np.ndarray  # (N, S, S, 3) uint8
    category: np.ndarray  # (N,) int64: index into categories (background last) or IGNORE
    colour: np.ndarray  # (N,) int64: index into colours, or IGNORE
    iou: np.ndarray  # (N,) float32 best IoU with any labelled object
    deltas: np.ndarray  # (N, 4) float32 box-regression targets (NaN: none)
    boxes: np.ndarray  # (N, 4) float32 the crops' boxes, pixels

    @staticmethod
    def concatenate(parts: list[CropSet]) -> CropSet:
        """One set from many (an empty list gives an empty set)."""
        if not parts:
            from grounding_service.lite.crops import CROP_CHANNELS, CROP_SIZE

            return CropSet(
                np.zeros((0, CROP_SIZE, CROP_SIZE, CROP_CHANNELS), np.uint8),
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
                np.zeros(0, np.float32),
                np.zeros((0, 4), np.float32),
                np.zeros((0, 4), np.float32),
            )
        fields = ("crops", "category", "colour", "iou", "deltas", "boxes")
        return CropSet(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))

    def __len__(self) -> int:
        return len(self.category)


def _jittered(box: Box, rng: np.random.Generator) -> Box:
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    cx = (x1 + x2) / 2 + rng.normal(0, JITTER_SHIFT) * w
    cy = (y1 + y2) / 2 + rng.normal(0, JITTER_SHIFT) * h
    w *= math.exp(rng.normal(0, JITTER_LOG_SCALE))
    h *= math.exp(rng.normal(0, JITTER_LOG_SCALE))
    return (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def _random_box(width: int, height: int, rng: np.random.Generator) -> Box:
    side = math.exp(rng.uniform(math.log(RANDOM_SIDE_PX[0]), math.log(RANDOM_SIDE_PX[1])))
    aspect = math.exp(rng.uniform(math.log(RANDOM_ASPECT[0]), math.log(RANDOM_ASPECT[1])))
    w, h = side * math.sqrt(aspect), side / math.sqrt(aspect)
    x1, y1 = rng.uniform(-w / 4, width - 3 * w / 4), rng.uniform(-h / 4, height - 3 * h / 4)
    return (x1, y1, x1 + w, y1 + h)


def frame_crops(
    image: np.ndarray,
    labels: list[ObjectLabel],
    categories: tuple[str, ...],
    colours: tuple[str, ...],
    rng: np.random.Generator,
    settings: LiteConfig | None = None,
    detector=None,
) -> CropSet:
    """Labelled training crops of one frame.

    Args:
        image: HxWx3 uint8 RGB render.
        labels: every object with a box in the frame.
        categories: model category names, background last.
        colours: model colour names.
        rng: seeded generator (jitter and random boxes).
        settings: lite settings (proposal stage, crop context); defaults if None.
        detector: a ``LoadedDetector`` whose boxes join the proposals, as at inference; None: none.

    Returns:
        The frame's crops and targets.
    """
    settings = settings or LiteConfig()
    height, width = image.shape[:2]
    boxes = first_boxes(image, settings, detector)[0]
    for i, label in enumerate(labels):
        if i in _learnable(labels):
            boxes += [_jittered(label.box, rng) for _ in range(JITTER_PER_OBJECT)]
    boxes += [_random_box(width, height, rng) for _ in range(RANDOM_PER_FRAME)]
    category, colour, iou, deltas = label_boxes(boxes, labels, categories, colours, settings.crop_context)
    return CropSet(
        crops=extract_crops(image, boxes, settings.crop_context),
        category=category,
        colour=colour,
        iou=iou,
        deltas=deltas,
        boxes=np.asarray(boxes, np.float32).reshape(-1, 4),
    )


def _learnable(labels: list[ObjectLabel]) -> set[int]:
    """Indices of labels visible and large enough to give category targets."""
    return {
        i
        for i, label in enumerate(labels)
        if min(label.box[2] - label.box[0], label.box[3] - label.box[1]) >= MIN_LABEL_SIDE_PX
        and label.visible_fraction >= MIN_VISIBLE_FRACTION
    }


def label_boxes(
    boxes: list[Box],
    labels: list[ObjectLabel],
    categories: tuple[str, ...],
    colours: tuple[str, ...],
    context: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Training targets of crop boxes (rules in the module docstring).

    Args:
        boxes: crop boxes, pixels.
        labels: the frame's labelled objects.
        categories: model category names, background last.
        colours: model colour names.
        context: crop-window context (regression targets are in window sides).

    Returns:
        ``(category (N,) int64, colour (N,) int64, iou (N,) float32, deltas (N, 4) float32)``;
        IGNORE / NaN where a box has no such target.
    """
    learnable = _learnable(labels)
    background = len(categories) - 1
    category, colour, iou, deltas = [], [], [], []
    for box in boxes:
        overlaps = [geometry.iou(box, label.box) for label in labels]
        best = int(np.argmax(overlaps)) if overlaps else -1
        best_iou = overlaps[best] if overlaps else 0.0
        part = best >= 0 and best_iou >= PART_IOU and _inside_fraction(box, labels[best].box) >= PART_INSIDE
        if best in learnable and best_iou >= POSITIVE_IOU:
            category.append(categories.index(labels[best].category))
            colour.append(colours.index(labels[best].colour))
        elif best in learnable and part:
            category.append(categories.index(labels[best].category))
            colour.append(IGNORE)
        elif best_iou < BACKGROUND_IOU and not part:
            category.append(background)
            colour.append(IGNORE)
        else:
            category.append(IGNORE)
            colour.append(IGNORE)
        iou.append(best_iou)
        target = np.full(4, np.nan, np.float32)
        if best >= 0 and best_iou >= PART_IOU and _within_window(box, labels[best].box, context):
            target = regression_targets(box, labels[best].box, context)
        deltas.append(target)
    return (
        np.asarray(category, np.int64),
        np.asarray(colour, np.int64),
        np.asarray(iou, np.float32),
        np.asarray(deltas, np.float32).reshape(-1, 4),
    )


def _inside_fraction(box: Box, other: Box) -> float:
    """Share of ``box``'s area that lies inside ``other``."""
    ix = max(0.0, min(box[2], other[2]) - max(box[0], other[0]))
    iy = max(0.0, min(box[3], other[3]) - max(box[1], other[1]))
    area = (box[2] - box[0]) * (box[3] - box[1])
    return ix * iy / area if area > 0 else 0.0


def _within_window(box: Box, target: Box, context: float) -> bool:
    """True when ``target`` lies inside ``box``'s crop window (up to REGRESSION_SLACK sides)."""
    left, top, right, bottom = crop_window(box, context)
    slack = REGRESSION_SLACK * (right - left)
    return (
        target[0] >= left - slack
        and target[1] >= top - slack
        and target[2] <= right + slack
        and target[3] <= bottom + slack
    )
