"""Class-agnostic object proposals from pixels alone.

A harbour frame from a boat-mounted camera is layered horizontally: sky, perhaps a shoreline,
then water whose colour changes slowly with range. So the per-row median colour is a good
background model for that row, and anything that differs from it (buoys, vessels, structures,
clouds) is salient. Salient pixels are grouped into connected components; a component holding
several hue families (a red marker touching a magenta one) is also split per family. The
horizon (strongest change of the row background) removes components floating in the sky.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from grounding_service.lite.colour import FAMILY_NAMES, hue_family_map
from grounding_service.lite.config import ProposalConfig

Box = tuple[float, float, float, float]
#: Rows (reduced image) either side used for the row-background gradient that finds the horizon.
_HORIZON_HALF_WINDOW = 2
#: 3x3 closing joins a buoy's topmark to its body and a mast to its hull.
_CLOSE_KERNEL = np.ones((3, 3), np.uint8)
_N_FAMILIES = len(FAMILY_NAMES) + 1


@dataclass(frozen=True)
class Proposal:
    """One candidate object region.

    Attributes:
        box: ``(x1, y1, x2, y2)`` in full-resolution pixels.
        saliency: mean contrast of its pixels to their row background (weighted YCrCb units).
        source: ``"contrast"`` or ``"colour:<family>"``.
    """

    box: Box
    saliency: float
    source: str


@dataclass(frozen=True)
class ProposalResult:
    """Proposals of one frame and the horizon they were filtered with (full-resolution row, pixels)."""

    proposals: list[Proposal]
    horizon_y: float


def row_background_contrast(ycc: np.ndarray, config: ProposalConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel weighted YCrCb L1 distance to the median colour of its row.

    Args:
        ycc: hxwx3 uint8 image in OpenCV YCrCb.
        config: proposal settings (column subsampling, channel weights).

    Returns:
        ``(contrast, background)``: hxw uint8 distances (saturating at 255) and hx3 uint8 row medians.
    """
    columns = ycc[:, :: config.median_column_step]
    background = np.sort(columns, axis=1)[:, columns.shape[1] // 2]
    # Nearest-neighbour resize of the hx1 column is the fastest way to broadcast it to hxw.
    reference = cv2.resize(
        background[:, None, :], (ycc.shape[1], ycc.shape[0]), interpolation=cv2.INTER_NEAREST
    )
    weights = np.array([[config.luma_weight, config.chroma_weight, config.chroma_weight]], np.float32)
    contrast = cv2.transform(cv2.absdiff(ycc, reference), weights)
    return contrast, background


def estimate_horizon(background: np.ndarray) -> int:
    """Row (reduced image) where the row-background colour changes most: the sky/water boundary.

    Args:
        background: hx3 row-median colours.

    Returns:
        Row index in the reduced image; 0 if the image is too short to tell.
    """
    k = _HORIZON_HALF_WINDOW
    if background.shape[0] <= 2 * k + 1:
        return 0
    rows = background.astype(np.float32)
    step = rows[2 * k :] - rows[: -2 * k]
    return int(np.argmax(np.einsum("hc,hc->h", step, step))) + k


def box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two ``(x1, y1, x2, y2)`` boxes (0 when disjoint or degenerate)."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _split_by_family(
    families: np.ndarray, labels: np.ndarray, index: int, stat: np.ndarray, config: ProposalConfig
) -> list[tuple[int, tuple[int, int, int, int]]]:
    """Boxes (reduced-image x, y, w, h) of each hue family's pieces inside component ``index``."""
    x, y, w, h = (int(v) for v in stat[:4])
    roi_labels = labels[y : y + h, x : x + w] == index
    roi_families = np.where(roi_labels, families[y : y + h, x : x + w], 0)
    pieces = []
    for family in np.unique(roi_families[roi_families > 0]):
        mask = cv2.morphologyEx((roi_families == family).astype(np.uint8), cv2.MORPH_CLOSE, _CLOSE_KERNEL)
        count, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for px, py, pw, ph, area in stats[1:count]:
            if area >= config.min_area_px:
                pieces.append((int(family), (x + int(px), y + int(py), int(pw), int(ph))))
    return pieces


def propose(image: np.ndarray, config: ProposalConfig | None = None) -> ProposalResult:
    """Find candidate object boxes in a frame.

    Args:
        image: HxWx3 uint8 RGB frame.
        config: proposal settings; defaults if None.

    Returns:
        At most ``config.max_proposals`` proposals, most salient first, and the horizon row.
    """
    config = config or ProposalConfig()
    height, width = image.shape[:2]
    factor = config.downscale
    small_size = (max(1, width // factor), max(1, height // factor))
    small = cv2.resize(image, small_size, interpolation=cv2.INTER_AREA) if factor > 1 else image
    scale_x, scale_y = width / small.shape[1], height / small.shape[0]
    contrast, background = row_background_contrast(cv2.cvtColor(small, cv2.COLOR_RGB2YCrCb), config)
    horizon_y = estimate_horizon(background) * scale_y
    salient = cv2.threshold(contrast, config.contrast_threshold, 1, cv2.THRESH_BINARY)[1]
    salient = cv2.morphologyEx(salient, cv2.MORPH_CLOSE, _CLOSE_KERNEL)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(salient, connectivity=8)
    if count <= 1:
        return ProposalResult(proposals=[], horizon_y=horizon_y)

    # Per-component contrast sums and hue-family histograms, over salient pixels only.
    families = hue_family_map(cv2.cvtColor(small, cv2.COLOR_RGB2HSV))
    where = np.flatnonzero(salient)
    pixel_labels = labels.ravel()[where]
    sums = np.bincount(pixel_labels, weights=contrast.ravel()[where], minlength=count)
    histogram = np.bincount(
        pixel_labels * _N_FAMILIES + families.ravel()[where], minlength=count * _N_FAMILIES
    ).reshape(count, _N_FAMILIES)

    max_area = config.max_area_fraction * small.shape[0] * small.shape[1]
    sky_limit = horizon_y - config.sky_margin_fraction * height

    def to_box(x: int, y: int, w: int, h: int) -> Box:
        return (x * scale_x, y * scale_y, (x + w) * scale_x, (y + h) * scale_y)

    found: list[Proposal] = []
    for index in range(1, count):
        x, y, w, h, area = (int(v) for v in stats[index])
        if area < config.min_area_px or w * h > max_area or (y + h) * scale_y < sky_limit:
            continue
        saliency = float(sums[index] / area)
        parent = Proposal(box=to_box(x, y, w, h), saliency=saliency, source="contrast")
        found.append(parent)
        shares = histogram[index, 1:] / area
        if np.count_nonzero(shares >= config.split_min_fraction) == 0 or shares.max() > 0.98:
            continue
        for family, piece in _split_by_family(families, labels, index, stats[index], config):
            if shares[family - 1] < config.split_min_fraction:
                continue
            box = to_box(*piece)
            if box_iou(box, parent.box) < config.dedupe_iou:
                found.append(
                    Proposal(box=box, saliency=saliency, source=f"colour:{FAMILY_NAMES[family - 1]}")
                )

    # Salient and large first: tiny faint specks (spray, glints) go when the budget is full.
    found.sort(
        key=lambda p: p.saliency * np.sqrt((p.box[2] - p.box[0]) * (p.box[3] - p.box[1])), reverse=True
    )
    return ProposalResult(proposals=found[: config.max_proposals], horizon_y=horizon_y)
