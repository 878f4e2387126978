"""Class-agnostic object proposals from pixels alone.

Two cues, both cheap at half resolution:
  * colour seeds: connected regions of one vivid hue family (buoys, markers and hulls are
    painted in saturated colours; reflections in the water are blended towards the water colour,
    so they fall below the saturation floor). Blue is not a seed: it is the water and the sky.
  * local contrast: pixels that differ from a small box-blurred neighbourhood. Smooth wave
    shading and sky gradients vanish; the crisp outlines of objects and structures remain, and
    their regions give boxes for grey, white, black and blue objects.
Regions come from external contours (fast on sparse masks). A seed may cover only part of an
object (a yellow hull without its cabin): the crop model's box regression completes it.
The horizon (strongest change of the row-median colour) removes regions floating in the sky.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from grounding_service.lite.colour import FAMILY_NAMES, hue_family_map
from grounding_service.lite.config import ProposalConfig
from services.geometry import Box, iou_matrix

#: Sampled rows (every other row of the reduced image) either side of a row-colour step.
_HORIZON_HALF_WINDOW = 1
#: A row-colour step at least this share of the strongest counts as a sky boundary.
_HORIZON_SHARE = 0.5
#: Closing that joins a buoy's topmark to its body across a thin dark band (3 wide, 5 tall).
_SEED_CLOSE = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 5))
#: Wide closing that joins pieces of one hull across a short gap (13 wide, 3 tall).
_SEED_CLOSE_WIDE = cv2.getStructuringElement(cv2.MORPH_RECT, (13, 3))
_EDGE_CLOSE = np.ones((3, 3), np.uint8)
#: Regions narrower or shorter than this (reduced-image pixels) are not split at outline steps.
_MIN_SPLIT_SIDE = 8
#: Margin (reduced-image pixels) around a colour's pixels when closing within its rectangle.
_ROI_PAD = 16


@dataclass(frozen=True)
class Proposal:
    """One candidate object region.

    Attributes:
        box: ``(x1, y1, x2, y2)`` in full-resolution pixels.
        source: ``"colour:<family>"`` or ``"contrast"``.
    """

    box: Box
    source: str


@dataclass(frozen=True)
class ProposalResult:
    """Proposals of one frame and the horizon they were filtered with (full-resolution row, pixels)."""

    proposals: list[Proposal]
    horizon_y: float


def estimate_horizon(rgb: np.ndarray, column_step: int) -> int:
    """The sky's lower edge: the highest row whose row-median colour step is near the strongest.

    Taking the highest strong step (not the strongest) keeps the estimate conservative: with a
    shoreline or a big vessel below the sky, the boundary used is the one with the sky.

    Args:
        rgb: hxwx3 uint8 image (reduced resolution).
        column_step: use every n-th column for the medians.

    Returns:
        Row index; 0 if the image is too short to tell.
    """
    k = _HORIZON_HALF_WINDOW
    if rgb.shape[0] <= 4 * k + 2:
        return 0
    columns = rgb[::2, ::column_step]  # every other row: the horizon needs no finer step
    rows = np.partition(columns, columns.shape[1] // 2, axis=1)[:, columns.shape[1] // 2].astype(np.float32)
    step = rows[2 * k :] - rows[: -2 * k]
    magnitude = np.sqrt(np.einsum("hc,hc->h", step, step))
    return 2 * (int(np.flatnonzero(magnitude >= _HORIZON_SHARE * magnitude.max())[0]) + k)


def _regions(
    mask: np.ndarray, config: ProposalConfig, max_area: float, x0: int = 0, y0: int = 0
) -> list[tuple[int, int, int, int]]:
    """(x, y, w, h) of each outer region of a binary mask with its origin at (x0, y0), reduced-image px."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    regions = []
    for contour in contours:
        x, y, w, h = cv2.boundingRect(contour)
        if w * h >= config.min_area_px and w * h <= max_area:
            regions.append((x + x0, y + y0, w, h))
    return regions


def _column_pieces(
    mask: np.ndarray, region: tuple[int, int, int, int], x0: int, y0: int, config: ProposalConfig
) -> list[tuple[int, int, int, int]]:
    """Split a region where its top or bottom outline jumps: two objects of one colour side by side.

    A ball in front of a taller buoy of the same paint is one colour region, but its upper outline
    steps where one ends and the other begins; each column run between steps is a piece.

    Args:
        mask: binary mask whose origin is at (x0, y0).
        region: (x, y, w, h) of one outer region of ``mask``, image coordinates (reduced).
        x0: mask origin, column.
        y0: mask origin, row.
        config: proposal settings (``outline_step_fraction``, ``min_area_px``).

    Returns:
        (x, y, w, h) of each piece, or [] when the outline has no step.
    """
    x, y, w, h = region
    if w < _MIN_SPLIT_SIDE or h < _MIN_SPLIT_SIDE:
        return []
    window = mask[y - y0 : y - y0 + h, x - x0 : x - x0 + w] > 0
    filled = window.any(axis=0)
    top = np.where(filled, window.argmax(axis=0), h)
    bottom = np.where(filled, h - 1 - window[::-1].argmax(axis=0), -1)
    limit = max(2.0, config.outline_step_fraction * h)
    jumps = (np.abs(top[1:] - top[:-1]) >= limit) | (np.abs(bottom[1:] - bottom[:-1]) >= limit) | ~filled[1:]
    steps = np.flatnonzero(jumps).tolist()
    if not steps:
        return []
    pieces = []
    for start, stop in zip([0, *(k + 1 for k in steps)], [*(k + 1 for k in steps), w], strict=True):
        if stop - start < 2 or not filled[start:stop].any():
            continue
        y_top, y_bottom = int(top[start:stop].min()), int(bottom[start:stop].max())
        if (stop - start) * (y_bottom - y_top + 1) >= config.min_area_px:
            pieces.append((x + start, y + y_top, stop - start, y_bottom - y_top + 1))
    return pieces


def reduce_frame(image: np.ndarray, config: ProposalConfig) -> np.ndarray:
    """The frame at 1/``config.downscale`` (area averaging): the resolution proposals are found at."""
    height, width = image.shape[:2]
    factor = config.downscale
    small_size = (max(1, width // factor), max(1, height // factor))
    return cv2.resize(image, small_size, interpolation=cv2.INTER_AREA) if factor > 1 else image


def propose(
    image: np.ndarray, config: ProposalConfig | None = None, small: np.ndarray | None = None
) -> ProposalResult:
    """Find candidate object boxes in a frame.

    Args:
        image: HxWx3 uint8 RGB frame.
        config: proposal settings; defaults if None.
        small: ``reduce_frame(image, config)`` when the caller has it already; made here if None.

    Returns:
        At most ``config.max_proposals`` proposals (colour seeds, then contrast regions, larger
        first within each; contrast regions keep ``contrast_quota`` places) and the horizon row.
    """
    config = config or ProposalConfig()
    height, width = image.shape[:2]
    small = reduce_frame(image, config) if small is None else small
    scale_x, scale_y = width / small.shape[1], height / small.shape[0]
    max_area = config.max_area_fraction * small.shape[0] * small.shape[1]
    horizon_y = estimate_horizon(small, config.median_column_step) * scale_y

    families = hue_family_map(cv2.cvtColor(small, cv2.COLOR_RGB2HSV), config.min_saturation, config.min_value)
    seeds: list[tuple[tuple[int, int, int, int], str]] = []
    seed_mask = np.zeros(families.shape, np.uint8)
    for name in config.seed_families:
        mask = cv2.inRange(families, FAMILY_NAMES.index(name) + 1, FAMILY_NAMES.index(name) + 1)
        if cv2.countNonZero(mask) < config.min_area_px:
            continue
        seed_mask |= mask
        # Work inside the colour's bounding rectangle (plus room for the closings): masks are sparse.
        x, y, w, h = cv2.boundingRect(mask)
        x0, y0 = max(0, x - _ROI_PAD), max(0, y - _ROI_PAD)
        roi = mask[y0 : y + h + _ROI_PAD, x0 : x + w + _ROI_PAD]
        source = f"colour:{name}"
        closed = cv2.morphologyEx(roi, cv2.MORPH_CLOSE, _SEED_CLOSE)
        for region in _regions(closed, config, max_area, x0, y0):
            seeds.append((region, source))
            seeds += [(piece, source) for piece in _column_pieces(closed, region, x0, y0, config)]
        # Unclosed too: neighbours of one colour that the closing joined come apart again.
        seeds += [(r, source) for r in _regions(roi, config, max_area, x0, y0)]
        # And closed wide: a hull interrupted by a differently painted section is one piece again.
        wide = cv2.morphologyEx(roi, cv2.MORPH_CLOSE, _SEED_CLOSE_WIDE)
        seeds += [(r, source) for r in _regions(wide, config, max_area, x0, y0)]

    # Outlines are found at a further reduced resolution: vessels and structures are large, and
    # small vivid objects are already seeded by colour.
    k = config.contrast_downscale
    coarse = cv2.resize(
        small, (max(1, small.shape[1] // k), max(1, small.shape[0] // k)), interpolation=cv2.INTER_AREA
    )
    ycc = cv2.cvtColor(coarse, cv2.COLOR_RGB2YCrCb)
    blurred = cv2.blur(ycc, (config.contrast_window_px, config.contrast_window_px))
    weights = np.array([[config.luma_weight, config.chroma_weight, config.chroma_weight]], np.float32)
    contrast = cv2.transform(cv2.absdiff(ycc, blurred), weights)
    edges = cv2.threshold(contrast, config.contrast_threshold, 255, cv2.THRESH_BINARY)[1]
    # Rows that are mostly edge are the horizon or a shoreline: they would chain every object on them.
    line_rows = cv2.reduce(edges, 1, cv2.REDUCE_AVG).ravel() > config.line_row_fraction * 255
    edges[line_rows] = 0
    edges |= cv2.resize(seed_mask, (edges.shape[1], edges.shape[0]), interpolation=cv2.INTER_AREA)
    edges = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, _EDGE_CLOSE)
    # The blur spreads an outline by about half its window: take that back off contrast boxes.
    spill = config.contrast_window_px // 2 - 1
    regions = [
        (((x + spill) * k, (y + spill) * k, (w - 2 * spill) * k, (h - 2 * spill) * k), "contrast")
        for x, y, w, h in _regions(edges, config, max_area / (k * k))
        if w > 2 * spill and h > 2 * spill
    ]

    sky_limit = horizon_y - config.sky_margin_fraction * height
    ordered = sorted(seeds, key=lambda s: -s[0][2] * s[0][3]) + sorted(
        regions, key=lambda s: -s[0][2] * s[0][3]
    )
    candidates = [
        ((x * scale_x, y * scale_y, (x + w) * scale_x, (y + h) * scale_y), source)
        for (x, y, w, h), source in ordered
        if (y + h) * scale_y >= sky_limit
    ]
    n_seeds = sum(1 for _, source in candidates if source != "contrast")
    if not candidates:
        return ProposalResult(proposals=[], horizon_y=horizon_y)
    boxes = np.array([c[0] for c in candidates])
    duplicate = iou_matrix(boxes, boxes) >= config.dedupe_iou
    suppressed = np.zeros(len(candidates), bool)
    kept: list[int] = []
    for i in range(len(candidates)):
        if not suppressed[i]:
            kept.append(i)
            suppressed |= duplicate[i]
    # Colour seeds first, but contrast regions (grey, white, black, blue objects) keep a quota.
    colour = [i for i in kept if i < n_seeds]
    contrast = [i for i in kept if i >= n_seeds]
    n_contrast = min(len(contrast), max(config.contrast_quota, config.max_proposals - len(colour)))
    kept = colour[: config.max_proposals - n_contrast] + contrast[:n_contrast]
    return ProposalResult(
        proposals=[Proposal(box=candidates[i][0], source=candidates[i][1]) for i in kept], horizon_y=horizon_y
    )
