"""Harbour-aware candidate filtering (paper section 3.2.3).

Each target candidate ``b_i`` of B+ must pass, in order:

1. geometric plausibility ``g_i``: box side, area and aspect ratio within the category's limits and
   the box bottom not above the horizon (objects float on the water);
2. attribute consistency ``h_i``: ``rho_attr > tau_attr``, the fraction of the box core whose pixels
   fall in the named colour class (OpenCV HSV ranges, computed on the crop after correcting the
   camera's colour cast, :func:`cast_gains`), and a detection phrase
   whose category is compatible with the target's;
3. distractor conflict: ``d_i = max IoU(b_i, B-) < tau_conf`` (``d_i = 0`` when B- is empty). A
   distractor box counts only when its detector score is at least ``conflict_score_ratio`` times the
   candidate's: one object often draws boxes for several phrases, and the better-scored reading wins.
   ``conflict_score_ratio = 0`` is the paper's literal rule.

The first test a candidate fails is recorded in ``rejected_by`` ("geometry", "attribute", "conflict").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from grounding_service.backends.base import Detection
from grounding_service.config import ColourRange, GeometryLimits, Thresholds, WhiteBalance
from grounding_service.parse import TargetSpec, parse_phrase
from grounding_service.vocabulary import PARENTS
from services.geometry import Box, iou

#: The horizon search ignores this fraction of rows at the top and bottom (sky glare, own bow).
_HORIZON_MARGIN = 0.04
#: Rows whose colour step reaches this share of the strongest step count as horizon candidates; the
#: highest is chosen, since objects lie below the horizon and a high estimate is the safe error.
_HORIZON_SHARE = 0.6
#: A step weaker than this (RGB units, 0-255) means no visible horizon.
_HORIZON_MIN_STEP = 8.0
#: The horizon search samples about this many rows and columns of the image.
_HORIZON_ROWS = 160
_HORIZON_COLUMNS = 48
#: The water's far edge is the lowest row whose step reaches this share of the strongest step...
_WATER_EDGE_SHARE = 0.3
#: ...above this fraction of the image height (the own bow and near wakes lie below it).
_WATER_EDGE_LOWEST = 0.9
#: Colour tests look at no more than about this many pixels (large crops are subsampled).
_MAX_COLOUR_PIXELS = 6000


@dataclass
class Candidate:
    """One target candidate travelling through filtering and verification.

    Attributes:
        box: ``(x1, y1, x2, y2)`` pixels.
        phrase: The P+ phrase the detector assigned.
        det_score: Detector confidence in [0, 1].
        similarity: Verifier similarity s_i (None until verified).
        rejected_by: None while kept; else the stage that rejected it.
        colour_fraction: rho_attr of the named colour (None when no colour was named).
        conflict: d_i, the max IoU with a distractor box.
    """

    box: Box
    phrase: str
    det_score: float
    similarity: float | None = None
    rejected_by: str | None = None
    colour_fraction: float | None = None
    conflict: float = 0.0
    extras: dict = field(default_factory=dict)

    @classmethod
    def from_detection(cls, det: Detection) -> Candidate:
        return cls(box=tuple(float(v) for v in det.box), phrase=det.phrase, det_score=float(det.score))  # type: ignore[arg-type]

    @property
    def kept(self) -> bool:
        return self.rejected_by is None


def _row_steps(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Rows (strided sample) and the colour step between the bands above and below each, with the
    sampling stride in rows; None when the image is too small or no step is strong enough."""
    height, width = image.shape[:2]
    if height < 16 or width < 4:
        return None
    # a strided sample is enough for row colours and costs a few microseconds
    step_y, step_x = max(1, height // _HORIZON_ROWS), max(1, width // _HORIZON_COLUMNS)
    sample = image[::step_y, ::step_x]
    small_h = sample.shape[0]
    rows = np.median(sample, axis=1).astype(np.float32)  # (small_h, 3)
    band = max(2, small_h // 30)
    csum = np.vstack([np.zeros((1, 3), np.float32), np.cumsum(rows, axis=0)])
    lo = max(band, int(_HORIZON_MARGIN * small_h))
    hi = min(small_h - band, int((1 - _HORIZON_MARGIN) * small_h))
    if hi <= lo:
        return None
    r = np.arange(lo, hi)
    above = (csum[r] - csum[r - band]) / band
    below = (csum[r + band] - csum[r]) / band
    step = np.linalg.norm(above - below, axis=1)
    return None if float(step.max()) < _HORIZON_MIN_STEP else (r, step, step_y)


def estimate_horizon(image: np.ndarray) -> float | None:
    """Row of the sky/water boundary, in pixels, or None when no clear boundary is visible.

    Rows are summarised by their median RGB colour over a strided sample of columns; the horizon
    is the highest row with a strong colour step between the bands above and below it.
    """
    profile = _row_steps(image)
    if profile is None:
        return None
    r, step, step_y = profile
    best = float(step.max())
    first = int(np.flatnonzero(step >= _HORIZON_SHARE * best)[0])
    # refine to the local maximum of that step
    run_end = first
    while run_end + 1 < len(step) and step[run_end + 1] >= step[run_end]:
        run_end += 1
    return float(r[run_end]) * step_y


def estimate_water_edge(image: np.ndarray) -> float | None:
    """Row of the water's far edge (a quay, a shore, the sea horizon), in pixels, or None.

    The lowest strong row-colour step above the bottom rows: row medians ignore objects narrower
    than half the frame, so below this row the rows are water.
    """
    profile = _row_steps(image)
    if profile is None:
        return None
    r, step, step_y = profile
    best = float(step.max())
    lowest = _WATER_EDGE_LOWEST * image.shape[0] / step_y
    strong = np.flatnonzero((step >= _WATER_EDGE_SHARE * best) & (r <= lowest))
    if not len(strong):
        return None
    peak = int(strong[-1])  # back up to the local maximum of that step
    while peak > 0 and step[peak - 1] >= step[peak]:
        peak -= 1
    return float(r[peak]) * step_y


def distance_horizon(image: np.ndarray, skyline: float | None) -> float | None:
    """Estimate of the geometric horizon (the water plane's vanishing line), for distances.

    It lies between two visible rows: the skyline (``skyline``, the sky's lower edge: anything taller
    than the camera rises above the horizon) and the water's far edge (every point of the water
    lies below it). At sea the two coincide; in a harbour the middle has the smallest worst-case
    error.
    """
    if skyline is None:
        return None
    edge = estimate_water_edge(image)
    return skyline if edge is None or edge <= skyline else 0.5 * (skyline + edge)


def colour_mask(hsv: np.ndarray, colour: ColourRange) -> np.ndarray:
    """Boolean mask of the pixels of an HSV image inside one colour range."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    ok = (s >= colour.sat_min) & (s <= colour.sat_max) & (v >= colour.val_min) & (v <= colour.val_max)
    if colour.hue_low <= colour.hue_high:
        hue_ok = (h >= colour.hue_low) & (h <= colour.hue_high)
    else:  # wraps through 0 (red)
        hue_ok = (h >= colour.hue_low) | (h <= colour.hue_high)
    return ok & hue_ok


def cast_gains(image: np.ndarray, balance: WhiteBalance) -> np.ndarray | None:
    """Per-channel gains that undo the frame's colour cast (None when off or nothing to read).

    White-patch estimate: the frame's per-channel high percentile, normalised to mean 1, against
    the same statistic of neutral renders; the gains keep the mean brightness.
    """
    if not balance.enabled:
        return None
    sample = np.ascontiguousarray(image[:: balance.sample_stride, :: balance.sample_stride])
    if sample.size == 0:
        return None
    # The percentile from each channel's 256-bin histogram: 8-bit values are the histogram's bins,
    # so this is np.percentile(..., method="lower") exactly, at a fraction of its cost.
    rank = balance.percentile / 100.0 * (sample.shape[0] * sample.shape[1] - 1)
    estimate = np.asarray(
        [
            np.searchsorted(
                np.cumsum(cv2.calcHist([sample], [channel], None, [256], [0, 256])), rank, "right"
            )
            for channel in range(3)
        ],
        np.float64,
    )
    if estimate.min() <= 0.0:
        return None  # a channel dark everywhere: no white to read
    ratio = np.asarray(balance.reference, np.float64) / (estimate / estimate.mean())
    return (ratio / ratio.mean()).astype(np.float32)


def colour_fraction(
    image: np.ndarray, box: Box, colour: ColourRange, core: float = 1.0, gains: np.ndarray | None = None
) -> float:
    """rho_attr: fraction of the box's central ``core`` part whose pixels lie in ``colour``, the
    pixels first scaled by ``gains`` (:func:`cast_gains`) when given."""
    height, width = image.shape[:2]
    x1, y1, x2, y2 = box
    cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) * core / 2, (y2 - y1) * core / 2
    xa, xb = int(max(0, np.floor(cx - hw))), int(min(width, np.ceil(cx + hw)))
    ya, yb = int(max(0, np.floor(cy - hh))), int(min(height, np.ceil(cy + hh)))
    if xb <= xa or yb <= ya:
        return 0.0
    crop = image[ya:yb, xa:xb]
    stride = max(1, int(np.sqrt(crop.shape[0] * crop.shape[1] / _MAX_COLOUR_PIXELS)))
    crop = np.ascontiguousarray(crop[::stride, ::stride])
    if gains is not None:
        crop = np.clip(crop * gains, 0.0, 255.0).astype(np.uint8)
    hsv = cv2.cvtColor(crop, cv2.COLOR_RGB2HSV)
    return float(colour_mask(hsv, colour).mean())


def geometry_limits(spec: TargetSpec, thresholds: Thresholds) -> GeometryLimits:
    """The geometric limits that apply to the target's category (or parent, or "unknown")."""
    return thresholds.geometry.get(spec.category or "unknown", thresholds.geometry["unknown"])


def geometry_ok(box: Box, image_size: tuple[int, int], limits: GeometryLimits, horizon: float | None) -> bool:
    """g_i: the box's side, area, aspect and position are plausible for the category."""
    width, height = image_size
    w, h = box[2] - box[0], box[3] - box[1]
    if min(w, h) < limits.min_side_px or w <= 0 or h <= 0:
        return False
    if w * h > limits.max_area * width * height:
        return False
    if w > limits.max_side * width or h > limits.max_side * height:
        return False
    if not limits.min_aspect <= w / h <= limits.max_aspect:
        return False
    return not (horizon is not None and box[3] < horizon - limits.horizon_tolerance * height)


def _phrase_compatible(phrase: str, spec: TargetSpec) -> bool:
    """The detection phrase names a category compatible with the target (or none at all)."""
    cat = parse_phrase(phrase).category
    if cat is None or spec.category is None:
        return True
    return cat == spec.category or PARENTS.get(cat) == spec.category or PARENTS.get(spec.category) == cat


def filter_candidates(
    image: np.ndarray,
    spec: TargetSpec,
    positives: list[Detection],
    negatives: list[Detection],
    thresholds: Thresholds,
    horizon: float | None = None,
) -> list[Candidate]:
    """Apply the three filters to B+; every candidate is returned, the rejected ones marked.

    Args:
        image: HxWx3 uint8 RGB.
        spec: The parsed description.
        positives: B+ (detections of P+ phrases).
        negatives: B- (detections of P- phrases); empty skips the conflict term.
        thresholds: tau_attr, tau_conf, geometry limits and colour ranges.
        horizon: Horizon row in pixels (``estimate_horizon``), or None to skip the position test.
    """
    height, width = image.shape[:2]
    limits = geometry_limits(spec, thresholds)
    colour = thresholds.colours.get(spec.colour) if spec.colour else None
    gains = cast_gains(image, thresholds.white_balance) if colour is not None and positives else None
    out: list[Candidate] = []
    for det in positives:
        cand = Candidate.from_detection(det)
        out.append(cand)
        if not geometry_ok(cand.box, (width, height), limits, horizon):
            cand.rejected_by = "geometry"
            continue
        if colour is not None:
            cand.colour_fraction = colour_fraction(image, cand.box, colour, thresholds.colour_core, gains)
        if (cand.colour_fraction is not None and cand.colour_fraction <= thresholds.tau_attr) or not (
            _phrase_compatible(cand.phrase, spec)
        ):
            cand.rejected_by = "attribute"
            continue
        floor = thresholds.conflict_score_ratio * cand.det_score
        cand.conflict = max((iou(cand.box, n.box) for n in negatives if n.score >= floor), default=0.0)
        if cand.conflict >= thresholds.tau_conf:
            cand.rejected_by = "conflict"
    return out
