"""Semantic verification and selection (paper section 3.2.4).

``s_i = max over P+ of similarity(crop_i, p)``; candidates with ``s_i > tau_s`` are verified and the
selected box is ``argmax s_i``, or none (the target is unobserved). Size words ("largest", "the
smaller one") and position words ("leftmost", "nearest") then choose among the verified candidates
that match about as well as the best (``peer_margin``): by apparent physical size, i.e. box height
divided by the box bottom's depth below the horizon (on a flat sea, an object's distance is
inversely proportional to that depth, so the ratio is its height over the camera height), or by
position. Without such words, candidates within ``tie_margin`` of the best are an even match and
the most prominent one wins ("the buoy" names the most salient buoy). Before choosing, a verified
box lying mostly inside a larger verified box that matches about as well is treated as a fragment
of that object and dropped.

With a calibrated camera (``GroundingConfig.camera``) the distance cue is the calibrated horizon
and a size word is also a size class: the box's height and width over its depth below the horizon,
times the camera height, are the object's size in metres, judged against its category's typical size
(``Thresholds.typical_size_m``, ``size_class_ratio``, ``size_class_width_ratio``). "The larger green
buoy" then grounds nothing when only standard or small green buoys are in view, instead of the
largest of them.

With ``semantic_verification`` off (Exp. 5 ablation) the highest detector score survivor is taken;
size and position words still apply.
"""

from __future__ import annotations

import math

import numpy as np

from grounding_service.backends.base import GroundingBackend
from grounding_service.config import CameraCalibration, Thresholds
from grounding_service.filtering import Candidate, distance_horizon
from grounding_service.parse import TargetSpec
from grounding_service.vocabulary import SPATIAL_ATTRIBUTES

#: The horizon-depth denominator never drops below this fraction of the image height: below it, a
#: few pixels of box-bottom or horizon error dominate the depth, so the cue falls back to plain
#: apparent size.
_MIN_DEPTH_FRACTION = 0.02
#: Sizes within about this relative difference are equal and fall back to box area.
_SIZE_TIE = 0.02


def apparent_size(box: tuple[float, float, float, float], horizon: float | None, image_height: int) -> float:
    """Size cue normalised by distance: box height / depth of the box bottom below the horizon.

    Height, not width: a vessel's width depends on its heading, and a box around two neighbours
    is wider but hardly taller. Without a horizon estimate, the plain box height in pixels.
    """
    return max(0.0, box[3] - box[1]) / _depth(box, horizon, image_height)


def _depth(box: tuple[float, float, float, float], horizon: float | None, image_height: int) -> float:
    """How far the box bottom lies below the horizon (pixels, floored), the distance cue; 1 without a
    horizon estimate, so sizes stay plain pixels."""
    if horizon is None:
        return 1.0
    return max(box[3] - horizon, _MIN_DEPTH_FRACTION * image_height)


#: A box edge within this many pixels of the frame's edge is cut by it.
_EDGE_PX = 1.0


def size_class(
    box: tuple[float, float, float, float],
    category: str | None,
    image_size: tuple[int, int],
    camera: CameraCalibration,
    thresholds: Thresholds,
) -> str | None:
    """The object's size class for its category: "small", "standard" or "large"; None when unknown.

    Large: taller than the category's typical height x ``size_class_ratio``, or wider than its
    typical width x ``size_class_width_ratio`` (a box may miss a slender top, not the width). Small:
    shorter than typical / ``size_class_ratio`` and not large. Unknown: no typical size for the
    category (a parent such as "vessel", or none named), or the box's bottom cut by the frame (its
    distance is not measured). A box cut at the top is at least as tall as measured, so only "large"
    is conclusive for it.
    """
    typical = thresholds.typical_size_m.get(category or "")
    width, height = image_size
    if typical is None or box[3] >= height - _EDGE_PX:
        return None
    horizon = camera.horizon_row(width, height)
    metres_per_px = camera.mount_height_m / _depth(box, horizon, height)
    tall = (box[3] - box[1]) * metres_per_px / typical.height_m
    wide = (box[2] - box[0]) * metres_per_px / typical.width_m
    ratio = thresholds.size_class_ratio
    if tall > ratio or wide > thresholds.size_class_width_ratio:
        return "large"
    if box[1] <= _EDGE_PX:
        return None
    return "small" if tall < 1 / ratio else "standard"


def size_consistent(
    candidates: list[Candidate],
    spec: TargetSpec,
    image_size: tuple[int, int],
    camera: CameraCalibration | None,
    thresholds: Thresholds,
) -> list[Candidate]:
    """The candidates whose size class does not contradict the description's size word.

    "large" (positive degree) drops the small class; "larger"/"largest" (``spec.superlative``)
    keeps only the large class; "small" words mirror it. A candidate of unknown class stays (its
    size is then only compared with its peers'). Dropped ones get ``rejected_by = "size"``.
    Without a size word or a calibration, every candidate stays.
    """
    if spec.size is None or camera is None:
        return candidates
    opposite = "small" if spec.size == "large" else "large"
    kept = []
    for c in candidates:
        measured = size_class(c.box, spec.category, image_size, camera, thresholds)
        wrong = measured == opposite or (spec.superlative and measured == "standard")
        if wrong:
            c.rejected_by = "size"
        else:
            kept.append(c)
    return kept


def _size_key(box: tuple[float, float, float, float], horizon: float | None, image_height: int) -> tuple:
    """Size order: the distance-normalised height (to 2 %), then the distance-normalised width.

    The width breaks ties the way the height cue does, by physical size (a whole box over a part of
    it at the same depth), not by pixel area, which would favour whichever object is nearer.
    """
    cue = apparent_size(box, horizon, image_height)
    width = max(0.0, box[2] - box[0]) / _depth(box, horizon, image_height)
    return (round(math.log(max(cue, 1e-9)) / _SIZE_TIE), width)


def _area(box: tuple[float, float, float, float]) -> float:
    return max(0.0, box[2] - box[0]) * max(0.0, box[3] - box[1])


def _inside_share(
    inner: tuple[float, float, float, float], outer: tuple[float, float, float, float]
) -> float:
    """Share of ``inner``'s area that lies inside ``outer``."""
    ix = max(0.0, min(inner[2], outer[2]) - max(inner[0], outer[0]))
    iy = max(0.0, min(inner[3], outer[3]) - max(inner[1], outer[1]))
    area = _area(inner)
    return ix * iy / area if area > 0 else 0.0


def absorb_fragments(verified: list[Candidate], thresholds: Thresholds) -> list[Candidate]:
    """Drop verified boxes that are fragments of a larger verified box rated about as well.

    Detectors often return part of an object (a hull, a mast) beside the whole, and a saturating
    verifier scores both alike. A box with ``fragment_containment`` of its area inside a larger
    verified box gives way to it when the larger box's similarity is within ``peer_margin`` and its
    detector score within ``fragment_score_margin``: the detector's score reflects box quality, so
    a box around two neighbouring objects (scored lower) does not swallow one of them.
    """
    kept = []
    for c in verified:
        s_c = c.similarity or 0.0
        hosted = any(
            o is not c
            and _area(o.box) > _area(c.box)
            and (o.similarity or 0.0) >= s_c - thresholds.peer_margin
            and o.det_score >= c.det_score - thresholds.fragment_score_margin
            and _inside_share(c.box, o.box) >= thresholds.fragment_containment
            for o in verified
        )
        if not hosted:
            kept.append(c)
    return kept or verified


def _position_key(attribute: str, box: tuple[float, float, float, float], width: int) -> float:
    """Smaller is better for the position word ``attribute``."""
    cx = (box[0] + box[2]) / 2
    return {
        "left": cx,
        "right": -cx,
        "nearest": -box[3],  # lower in the image = closer on the water plane
        "farthest": box[3],
        "centre": abs(cx - width / 2),
    }[attribute]


def _choose(
    peers: list[Candidate],
    spec: TargetSpec,
    image: np.ndarray,
    skyline: float | None,
    prominence: bool,
    camera: CameraCalibration | None,
) -> Candidate:
    """Pick one of ``peers`` by the description's size or position words (else prominence or first).

    Sizes are measured from the calibrated horizon, else from :func:`distance_horizon`, estimated
    only when two or more peers need it.
    """
    if len(peers) == 1:
        return peers[0]
    height, width = image.shape[:2]

    def horizon_row() -> float | None:
        if camera is not None:
            return camera.horizon_row(width, height)
        return distance_horizon(image, skyline)

    if spec.size is not None:
        horizon = horizon_row()
        keys = {id(c): _size_key(c.box, horizon, height) for c in peers}
        pick = max if spec.size == "large" else min
        chosen = pick(peers, key=lambda c: keys[id(c)])
        for c in peers:
            if c is not chosen:
                c.rejected_by = "size"
        return chosen
    spatial = [a for a in spec.attributes if a in SPATIAL_ATTRIBUTES]
    if spatial:
        return min(peers, key=lambda c: _position_key(spatial[0], c.box, width))
    if prominence:
        horizon = horizon_row()
        return max(peers, key=lambda c: _size_key(c.box, horizon, height))
    return peers[0]


def select_target(
    image: np.ndarray,
    candidates: list[Candidate],
    prompts: tuple[str, ...] | list[str],
    backend: GroundingBackend,
    spec: TargetSpec,
    thresholds: Thresholds,
    semantic: bool = True,
    horizon: float | None = None,
    camera: CameraCalibration | None = None,
) -> Candidate | None:
    """Verify the surviving candidates and select the target.

    Args:
        image: HxWx3 uint8 RGB.
        candidates: Output of filtering; only those with ``rejected_by is None`` take part. Their
            ``similarity`` and ``rejected_by`` ("semantic", "size") are filled in.
        prompts: P+(g).
        backend: Supplies ``verify``.
        spec: The parsed description (size and position words).
        thresholds: tau_s, tie_margin and peer_margin.
        semantic: False runs the Exp. 5 ablation (highest detector score).
        horizon: The skyline row in pixels (the backend's or ``estimate_horizon``); without a
            calibration the size cue measures distance from
            :func:`~grounding_service.filtering.distance_horizon` of it.
        camera: The frame's camera calibration (size classes and the calibrated horizon), or None.

    Returns:
        The selected candidate, or None when no candidate is valid.
    """
    image_size = (image.shape[1], image.shape[0])
    kept = [c for c in candidates if c.kept]
    if not kept:
        return None
    if not semantic:
        kept = size_consistent(kept, spec, image_size, camera, thresholds)
        if not kept:
            return None
        kept.sort(key=lambda c: -c.det_score)
        if spec.size is None and not any(a in SPATIAL_ATTRIBUTES for a in spec.attributes):
            return kept[0]
        return _choose(kept, spec, image, horizon, prominence=False, camera=camera)
    sims = np.asarray(backend.verify(image, [c.box for c in kept], list(prompts)), dtype=np.float64)
    if sims.shape != (len(kept), len(prompts)):
        raise RuntimeError(
            f"backend.verify returned shape {sims.shape}, expected {(len(kept), len(prompts))}"
        )
    best_per_box = sims.max(axis=1) if len(prompts) else np.full(len(kept), -1.0)
    verified: list[Candidate] = []
    for cand, s in zip(kept, best_per_box, strict=True):
        cand.similarity = float(s)
        if cand.similarity > thresholds.tau_s:
            verified.append(cand)
        else:
            cand.rejected_by = "semantic"
    if not verified:
        return None
    verified = absorb_fragments(verified, thresholds)
    verified = size_consistent(verified, spec, image_size, camera, thresholds)
    if not verified:
        return None
    verified.sort(key=lambda c: -(c.similarity or 0.0))
    best = verified[0].similarity or 0.0
    worded = spec.size is not None or any(a in SPATIAL_ATTRIBUTES for a in spec.attributes)
    margin = thresholds.peer_margin if worded else thresholds.tie_margin
    peers = [c for c in verified if (c.similarity or 0.0) >= best - margin]
    return _choose(peers, spec, image, horizon, prominence=True, camera=camera)
