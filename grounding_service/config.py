"""Configuration of the grounding pipeline: every threshold of paper section 3.2 has its home here.

Load a YAML/JSON file with ``services.config.load_file(GroundingConfig, path)``. Pixel quantities are
fractions of the image size unless a name says ``_px``.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from grounding_service.backends.hf_config import HFBackendConfig
from grounding_service.lite.config import LiteConfig
from grounding_service.vocabulary import CATEGORIES, COLOUR_CLASSES, PARENT_CATEGORIES
from services.images import MAX_IMAGE_PIXELS
from services.target_state import DEFAULT_CACHE_MAX_AGE_STEPS, DEFAULT_REFRESH_INTERVAL_STEPS


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class GeometryLimits(_Strict):
    """Plausible box shapes of one category (paper's Omega_geo).

    Attributes:
        min_side_px: Shorter box side at least this many pixels (smaller boxes are noise).
        max_area: Box area at most this fraction of the image area.
        max_side: Box width and height at most this fraction of the image width / height.
        min_aspect: Width / height at least this.
        max_aspect: Width / height at most this.
        horizon_tolerance: The box bottom may lie at most this fraction of the image height above
            the estimated horizon (objects float on the water, below the horizon).
    """

    min_side_px: float = Field(2.0, ge=0.0)
    max_area: float = Field(0.35, gt=0.0, le=1.0)
    max_side: float = Field(0.8, gt=0.0, le=1.0)
    min_aspect: float = Field(0.15, gt=0.0)
    max_aspect: float = Field(4.0, gt=0.0)
    horizon_tolerance: float = Field(0.04, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _ordered(self) -> GeometryLimits:
        if self.min_aspect >= self.max_aspect:
            raise ValueError(f"min_aspect {self.min_aspect} must be below max_aspect {self.max_aspect}")
        return self


def _default_geometry() -> dict[str, GeometryLimits]:
    marker = GeometryLimits(max_area=0.35, max_side=0.8, min_aspect=0.2, max_aspect=3.0)
    vessel = GeometryLimits(max_area=0.7, max_side=0.98, min_aspect=0.5, max_aspect=12.0)
    return {
        "buoy": marker.model_copy(update={"min_aspect": 0.15, "max_aspect": 2.0}),
        "floating_marker": marker.model_copy(update={"min_aspect": 0.4, "max_aspect": 3.5}),
        "cylinder_marker": marker.model_copy(update={"min_aspect": 0.15, "max_aspect": 2.5}),
        "safe_water_mark": marker.model_copy(update={"min_aspect": 0.12, "max_aspect": 2.0}),
        "marker": marker,
        "patrol_boat": vessel,
        "tugboat": vessel,
        "container_ship": vessel.model_copy(update={"min_aspect": 0.7, "max_aspect": 16.0}),
        "cargo_ship": vessel.model_copy(update={"min_aspect": 0.7, "max_aspect": 16.0}),
        "tanker": vessel.model_copy(update={"min_aspect": 0.7, "max_aspect": 16.0}),
        "vessel": vessel.model_copy(update={"max_aspect": 16.0}),
        # any description without a known category
        "unknown": GeometryLimits(max_area=0.7, max_side=0.98, min_aspect=0.1, max_aspect=16.0),
    }


class ColourRange(_Strict):
    """Pixels of one colour class in OpenCV 8-bit HSV (hue 0-179, S and V 0-255).

    Chromatic classes use a hue interval (``hue_low > hue_high`` wraps through 0, as red does) and a
    saturation/value floor; achromatic classes use saturation and value bounds only.
    """

    hue_low: int = Field(0, ge=0, le=179)
    hue_high: int = Field(179, ge=0, le=179)
    sat_min: int = Field(0, ge=0, le=255)
    sat_max: int = Field(255, ge=0, le=255)
    val_min: int = Field(0, ge=0, le=255)
    val_max: int = Field(255, ge=0, le=255)


def _default_colours() -> dict[str, ColourRange]:
    # Lenient on purpose: haze and distance desaturate colours, and a missed rejection costs less
    # than rejecting the true target. Classes are told apart by hue, not by saturation.
    chroma = {"sat_min": 45, "val_min": 40}
    return {
        "red": ColourRange(hue_low=170, hue_high=7, **chroma),
        "orange": ColourRange(hue_low=8, hue_high=19, **chroma),
        "yellow": ColourRange(hue_low=20, hue_high=35, **chroma),
        "green": ColourRange(hue_low=36, hue_high=88, sat_min=40, val_min=35),
        "blue": ColourRange(hue_low=89, hue_high=130, **chroma),
        "magenta": ColourRange(hue_low=131, hue_high=169, **chroma),
        "white": ColourRange(sat_max=50, val_min=170),
        "black": ColourRange(sat_max=90, val_max=105),  # haze lifts distant black to dark grey
        "grey": ColourRange(sat_max=50, val_min=60, val_max=190),
    }


class TypicalSize(_Strict):
    """The usual size of a category's objects above the water, metres.

    Attributes:
        height_m: Top above the water.
        width_m: Largest horizontal extent (a buoy's diameter).
    """

    height_m: float = Field(gt=0.0, le=100.0)
    width_m: float = Field(gt=0.0, le=100.0)


def _default_typical_sizes() -> dict[str, TypicalSize]:
    # The harbour's buoyage (the simulator's category defaults, sim_service/data/appearance.yaml): an
    # operator of another harbour sets its own here. Vessels have none: a hull's box spans ranges (its
    # near waterline and a superstructure farther aft), so the flat-sea height of its box is not the
    # vessel's (validation views: a tanker's truth box measures 8.8-9.7 m of its 11 m, a detector's box
    # 6.7-15 m), and "the massive tanker" is emphasis more often than a class.
    sizes = {
        "buoy": (2.6, 1.2),
        "floating_marker": (1.0, 1.2),
        "cylinder_marker": (1.6, 1.0),
        "safe_water_mark": (3.2, 1.4),
    }
    return {k: TypicalSize(height_m=h, width_m=w) for k, (h, w) in sizes.items()}


class CameraCalibration(_Strict):
    """The vehicle camera's calibration: with it, a box's height and the depth of its bottom below the
    horizon give the object's height in metres on a flat sea.

    The defaults are the ASV's bow camera (the simulator's onboard camera). A frame of another size
    is taken as the same camera resized. Frames from a camera of unknown calibration (a photograph)
    are grounded with ``GroundingConfig.camera`` set to None: sizes are then only compared with
    each other, along the horizon estimated from the pixels.

    Attributes:
        hfov_deg: Horizontal field of view.
        pitch_deg: Tilt of the optical axis; negative looks down.
        mount_height_m: Lens height above the water.
    """

    hfov_deg: float = Field(80.0, gt=10.0, lt=170.0)
    pitch_deg: float = Field(-3.0, ge=-30.0, le=30.0)
    mount_height_m: float = Field(1.5, gt=0.2, le=20.0)

    def horizon_row(self, width: int, height: int) -> float:
        """Image row (pixels, from the top) of the water plane's vanishing line in a WIDTHxHEIGHT frame."""
        focal = 0.5 * width / math.tan(math.radians(self.hfov_deg) / 2)
        return 0.5 * height + focal * math.tan(math.radians(self.pitch_deg))


class WhiteBalance(_Strict):
    """The colour test's correction of a camera's colour cast (white-patch colour constancy).

    The frame's illuminant is read as its per-channel ``percentile`` (the brightest pixels are
    mostly white: clouds, hulls, glare) and compared with ``reference``, the same statistic of
    neutral training renders; the crop's pixels are scaled by the ratio before the HSV test, so a
    camera's white-balance error does not move a colour out of its hue range.

    Attributes:
        enabled: Correct the cast before the colour test (off: the frame's pixels as they are).
        percentile: Per-channel percentile read as the illuminant.
        sample_stride: The frame is sampled every this many rows and columns for it.
        reference: The statistic (normalised to mean 1) of neutral renders: 230 start and approach
            views of training-range seeds, Layout A, paper and randomised (sd 1.5-4.3 % a channel).
    """

    enabled: bool = True
    percentile: float = Field(99.5, gt=50.0, le=100.0)
    sample_stride: int = Field(4, ge=1, le=64)
    reference: tuple[float, float, float] = (0.963, 0.990, 1.047)


class Thresholds(_Strict):
    """Thresholds and weights of paper section 3.2.

    Attributes:
        tau_excl: A distractor term is dropped from P- when its text-embedding cosine with the
            description (or any P+ prompt) is at least this.
        tau_conf: A candidate is rejected when its max IoU with a distractor box is at least this.
        tau_s: Semantic verification: a candidate is valid when its best prompt similarity exceeds this.
        tau_attr: Attribute consistency: the named colour must cover more than this fraction of the box.
        alpha: Weight of the similarity in q = sigmoid(alpha * s + beta * r_det).
        beta: Weight of the detector confidence in q.
        tie_margin: Verified candidates within this similarity of the best are equally good matches;
            among them the most prominent (largest apparent physical size) is chosen, because "the X"
            names the most salient X. Size words replace this rule with their own.
        peer_margin: Size and position words ("largest", "leftmost") choose among the verified
            candidates within this similarity of the best (the same kind of object).
        fragment_containment: A verified box with at least this share of its area inside a larger
            verified box that matches within ``peer_margin`` is a fragment of that object (a hull
            without its superstructure) and gives way to the enclosing box ...
        fragment_score_margin: ... provided the enclosing box's detector score is within this of
            the fragment's (a box around two neighbours scores lower and swallows neither).
        conflict_score_ratio: A distractor box enters d_i only when its detector score is at least
            this times the candidate's (0: every distractor box counts, the paper's literal rule).
        typical_size_m: The usual size of each compact category's objects (buoyage; no vessels, whose
            boxes span ranges). With a calibrated camera, a size word is also judged against it: ...
        size_class_ratio: ... an object measured taller than typical x this is of the large class,
            one shorter than typical / this (and not large) of the small class. "Large"/"big"
            excludes the small class and "larger"/"largest" asks for the large class (a comparative
            singles out an object that stands out from its kind's usual size); "small" words mirror
            it. Chosen on training-range views: Layout A's large, standard and small green buoys
            measure 1.19-1.40, 0.89-0.99 and 0.60-0.72 of the typical buoy's height (5th-95th
            percentiles).
        size_class_width_ratio: An object measured wider than typical x this is also of the large
            class: close by, the detector's box can miss a buoy's slender top and measure a large
            buoy standard, but not its width. On training-range Task-2 views the detector's boxes of
            the large green buoy are wider than 1.2 x typical in 178 of 191, of standard buoys in 0 of
            50 and of small ones in 2 of 172.
        geometry: Plausible box shapes per category, parent and "unknown".
        colours: Pixel colour ranges per colour class.
        colour_core: Fraction of the box (centred) the colour test looks at; the rim is mostly background.
        white_balance: How the colour test corrects a camera's colour cast.
    """

    tau_excl: float = Field(0.9, ge=-1.0, le=1.0)
    tau_conf: float = Field(0.5, gt=0.0, le=1.0)
    tau_s: float = Field(0.2, ge=-1.0, le=1.0)
    tau_attr: float = Field(0.06, ge=0.0, lt=1.0)
    alpha: float = Field(4.0, ge=0.0)
    beta: float = Field(2.0, ge=0.0)
    tie_margin: float = Field(0.03, ge=0.0, le=2.0)
    peer_margin: float = Field(0.15, ge=0.0, le=2.0)
    fragment_containment: float = Field(0.8, gt=0.0, le=1.0)
    fragment_score_margin: float = Field(0.1, ge=0.0, le=1.0)
    conflict_score_ratio: float = Field(1.0, ge=0.0)
    typical_size_m: dict[str, TypicalSize] = Field(default_factory=_default_typical_sizes)
    size_class_ratio: float = Field(1.12, gt=1.0, le=4.0)
    size_class_width_ratio: float = Field(1.2, gt=1.0, le=4.0)
    geometry: dict[str, GeometryLimits] = Field(default_factory=_default_geometry)
    colours: dict[str, ColourRange] = Field(default_factory=_default_colours)
    colour_core: float = Field(0.8, gt=0.0, le=1.0)
    white_balance: WhiteBalance = Field(default_factory=WhiteBalance)

    @model_validator(mode="after")
    def _complete(self) -> Thresholds:
        known = set(CATEGORIES) | set(PARENT_CATEGORIES) | {"unknown"}
        unknown = set(self.geometry) - known
        if unknown:
            raise ValueError(f"geometry has unknown categories {sorted(unknown)}; known: {sorted(known)}")
        self.geometry = {**_default_geometry(), **self.geometry}
        bad = set(self.colours) - set(COLOUR_CLASSES)
        if bad:
            raise ValueError(
                f"colours has unknown colour classes {sorted(bad)}; known: {list(COLOUR_CLASSES)}"
            )
        self.colours = {**_default_colours(), **self.colours}
        unknown = set(self.typical_size_m) - set(CATEGORIES)
        if unknown:
            raise ValueError(
                f"typical_size_m has unknown categories {sorted(unknown)}; known: {list(CATEGORIES)}"
            )
        self.typical_size_m = {**_default_typical_sizes(), **self.typical_size_m}
        return self


class GroundingConfig(_Strict):
    """The grounding pipeline: backend choice, thresholds, ablation switches and the z_t cache.

    Attributes:
        backend: "lite" (embedded CPU backend, the default) or "hf" (GroundingDINO/OWLv2 + CLIP).
        thresholds: Paper thresholds and weights. Values not set explicitly may be replaced by the
            backend's calibrated defaults (``backend.threshold_defaults``), since similarity scales
            differ between verifiers.
        filtering: Harbour-aware filtering on (paper Exp. 5 ablation switch).
        semantic_verification: Semantic verification on; off, the highest detector score survivor
            is selected (paper Exp. 5 ablation switch).
        max_age_steps: A cached z_t stays valid for this many control steps.
        steps_per_refresh: Control steps between two grounding refreshes (cache ageing per miss).
        session_ttl_s: A session's cache is dropped after this many seconds without a request.
        prompt_cache_size: Descriptions whose prompt sets and text features stay cached (LRU).
        max_image_pixels: Larger images are refused (InputError), pixels; at most the one image
            limit, ``services.images.MAX_IMAGE_PIXELS``.
        camera: The calibration of the camera whose frames are grounded (the bow camera by
            default); None for frames of unknown calibration.
        hf: Settings of the hf backend.
        lite: Settings of the lite backend.
    """

    backend: Literal["lite", "hf"] = "lite"
    thresholds: Thresholds = Field(default_factory=Thresholds)
    filtering: bool = True
    semantic_verification: bool = True
    max_age_steps: int = Field(DEFAULT_CACHE_MAX_AGE_STEPS, ge=1)
    steps_per_refresh: int = Field(DEFAULT_REFRESH_INTERVAL_STEPS, ge=1)
    session_ttl_s: float = Field(300.0, gt=0.0)
    prompt_cache_size: int = Field(256, ge=1, le=100_000)
    max_image_pixels: int = Field(MAX_IMAGE_PIXELS, ge=1, le=MAX_IMAGE_PIXELS)
    camera: CameraCalibration | None = Field(default_factory=CameraCalibration)
    hf: HFBackendConfig = Field(default_factory=HFBackendConfig)
    lite: LiteConfig = Field(default_factory=LiteConfig)
