"""Every tunable number of the lite backend, in one validated place.

Pixel quantities refer to the full-resolution input image unless a name says otherwise.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

#: The shipped crop-model weights (trained by ``sgnav models train-lite``).
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "lite_crops.pt"
#: The shipped instance-detector weights (trained by the same command).
DEFAULT_DETECTOR_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "lite_detector.pt"


class DetectorConfig(BaseModel):
    """The instance detector (see ``detector``): input size and which peaks become candidates."""

    model_config = ConfigDict(extra="forbid")

    input_scale: float = Field(0.5, gt=0.0, le=1.0, description="Detector input = frame size x this")
    max_input_side: int = Field(
        360, ge=32, le=4096, description="... but the input's longer side at most this (pixels)"
    )
    min_objectness: float = Field(
        0.12, gt=0.0, lt=1.0, description="Centre-heatmap peaks at least this likely become instances"
    )
    max_instances: int = Field(16, ge=1, le=256, description="At most this many instances per frame")


class LiteConfig(BaseModel):
    """The lite backend: proposals, crop model and phrase scoring."""

    model_config = ConfigDict(extra="forbid")

    weights: Path = Field(DEFAULT_WEIGHTS, description="Crop-model weights file (.pt, tensors + metadata)")
    detector_weights: Path = Field(
        DEFAULT_DETECTOR_WEIGHTS, description="Instance-detector weights file (.pt, tensors + metadata)"
    )
    detector: DetectorConfig = Field(default_factory=DetectorConfig)
    crop_context: float = Field(
        1.6,
        ge=1.0,
        le=3.0,
        description="Square crop side = context x the box's longer side (shape stays visible)",
    )
    objectness_power: float = Field(
        0.5, ge=0.0, le=4.0, description="Box score = p(match) x predicted IoU x objectness ** this"
    )
    min_score: float = Field(
        0.3, ge=0.0, le=1.0, description="Detections below this phrase score are dropped"
    )
    refine_rounds: int = Field(
        2, ge=0, le=5, description="Box-regression rounds after the first pass (each scores its new boxes)"
    )
    refine_max_boxes: int = Field(
        8, ge=0, le=256, description="At most this many boxes are refined per round"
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
    unknown_category_weight: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="p(match) factor for a phrase naming no known category or colour (e.g. 'pier')",
    )
    num_threads: int = Field(1, ge=1, le=64, description="torch intra-op threads (one core is the target)")
