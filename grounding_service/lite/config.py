"""Every tunable number of the lite backend, in one validated place.

Pixel quantities refer to the full-resolution input image unless a name says otherwise.
Colour differences are weighted L1 distances in OpenCV's 8-bit YCrCb, hue and saturation in its 8-bit HSV.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

#: The shipped crop-model weights (trained by ``sgnav models train-lite``).
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "lite_crops.pt"
#: The instance detector's weights (trained by ``sgnav models train-detector``).
DEFAULT_DETECTOR_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "lite_detector.pt"


class ProposalConfig(BaseModel):
    """Class-agnostic proposal stage: colour seeds and local-contrast regions (see ``proposals``)."""

    model_config = ConfigDict(extra="forbid")

    downscale: int = Field(2, ge=1, le=8, description="Segment at 1/downscale resolution (speed)")
    min_saturation: int = Field(90, ge=0, le=255, description="Colour seed: HSV saturation at least this")
    min_value: int = Field(60, ge=0, le=255, description="Colour seed: HSV value at least this")
    seed_families: tuple[str, ...] = Field(
        ("red", "orange", "yellow", "green", "magenta"),
        description="Hue families that seed proposals (blue is left out: it is the colour of water and sky)",
    )
    outline_step_fraction: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="A colour region splits where its outline jumps by this share of its height",
    )
    contrast_downscale: int = Field(
        2, ge=1, le=8, description="Outlines are found at a further 1/contrast_downscale of the reduced image"
    )
    contrast_window_px: int = Field(
        5, ge=3, le=63, description="Local background = box blur of this side (outline-image pixels)"
    )
    luma_weight: float = Field(1.0, ge=0.0, le=4.0, description="Weight of luma (Y) in the local contrast")
    chroma_weight: float = Field(2.0, ge=0.0, le=4.0, description="Weight of Cr and Cb in the local contrast")
    contrast_threshold: int = Field(
        24, ge=1, le=254, description="Edge pixel: weighted YCrCb distance to the local background above this"
    )
    line_row_fraction: float = Field(
        0.35,
        gt=0.0,
        le=1.0,
        description="Rows with a larger share of edge pixels (horizon lines) are cleared",
    )
    min_area_px: int = Field(2, ge=1, description="Smallest region kept, pixels of the reduced image")
    max_area_fraction: float = Field(0.3, gt=0.0, le=1.0, description="Largest proposal, fraction of image")
    median_column_step: int = Field(
        8, ge=1, le=32, description="Horizon: row-median colours over every n-th column (reduced image)"
    )
    sky_margin_fraction: float = Field(
        0.03, ge=0.0, le=1.0, description="Drop regions ending this far (fraction of H) above the horizon"
    )
    dedupe_iou: float = Field(
        0.7, gt=0.0, le=1.0, description="A box this close to an earlier one is dropped"
    )
    max_proposals: int = Field(30, ge=1, le=256, description="At most this many crops reach the model")
    contrast_quota: int = Field(
        10,
        ge=0,
        le=256,
        description="Places among max_proposals kept for contrast regions when there are any",
    )


class DetectorConfig(BaseModel):
    """The learned instance detector (``lite.detector``): its boxes join the colour proposals."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="Add the detector's boxes to the proposals (needs its weights)")
    weights: Path = Field(DEFAULT_DETECTOR_WEIGHTS, description="Detector weights file (.pt)")
    min_score: float = Field(0.3, ge=0.0, le=1.0, description="Heatmap peaks below this are no object")
    max_boxes: int = Field(16, ge=1, le=256, description="At most this many detector boxes per frame")
    dedupe_iou: float = Field(
        0.7, gt=0.0, le=1.0, description="A detector box this close to a colour proposal is not added again"
    )


class LiteConfig(BaseModel):
    """The lite backend: proposals, crop model and phrase scoring."""

    model_config = ConfigDict(extra="forbid")

    weights: Path = Field(DEFAULT_WEIGHTS, description="Crop-model weights file (.pt, tensors + metadata)")
    proposals: ProposalConfig = Field(default_factory=ProposalConfig)
    detector: DetectorConfig = Field(default_factory=DetectorConfig)
    crop_context: float = Field(
        1.6,
        ge=1.0,
        le=3.0,
        description="Square crop side = context x the box's longer side (shape stays visible)",
    )
    min_score: float = Field(
        0.3, ge=0.0, le=1.0, description="Detections below this phrase score are dropped"
    )
    refine_rounds: int = Field(
        1, ge=0, le=5, description="Box-regression rounds after the first pass (each scores its new boxes)"
    )
    refine_max_boxes: int = Field(
        12, ge=0, le=256, description="At most this many boxes are refined per round"
    )
    refine_min_object: float = Field(
        0.3, ge=0.0, le=1.0, description="Proposals at least this likely an object get a regressed second box"
    )
    refine_max_iou: float = Field(
        0.8, ge=0.0, le=1.0, description="... unless their predicted IoU already reaches this (well framed)"
    )
    refine_same_iou: float = Field(
        0.9, ge=0.0, le=1.0, description="A regressed box this close to its proposal is not scored again"
    )
    nms_iou: float = Field(
        0.45, gt=0.0, le=1.0, description="Boxes overlapping a better one more are suppressed"
    )
    nms_contain: float = Field(
        0.7, gt=0.0, le=1.0, description="Same-phrase boxes lying this much inside one another are suppressed"
    )
    nms_whole_margin: float = Field(
        0.1,
        ge=0.0,
        le=1.0,
        description="A wider, larger same-phrase box holding a kept one and scoring within this is kept too",
    )
    nms_whole_height_ratio: float = Field(
        1.25,
        ge=1.0,
        le=4.0,
        description="... when at most this times as tall (more of a hull, not a looser frame)",
    )
    unknown_category_weight: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="p(match) factor for a phrase naming no known category or colour (e.g. 'pier')",
    )
    num_threads: int = Field(1, ge=1, le=64, description="torch intra-op threads (one core is the target)")
