"""Every tunable number of the lite backend, in one validated place.

Pixel quantities refer to the full-resolution input image unless a name says otherwise.
Colour differences are weighted L1 distances in OpenCV's 8-bit YCrCb (each channel 0-255).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

#: The shipped crop-model weights (trained by ``sgnav models train-lite``).
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "lite_crops.pt"


class ProposalConfig(BaseModel):
    """Class-agnostic proposal stage: row-background contrast and colour regions."""

    model_config = ConfigDict(extra="forbid")

    downscale: int = Field(2, ge=1, le=8, description="Segment at 1/downscale resolution (speed)")
    median_column_step: int = Field(
        8, ge=1, le=32, description="Row background = median over every n-th column (reduced image)"
    )
    luma_weight: float = Field(
        0.5, ge=0.0, le=4.0, description="Weight of luma (Y) in the contrast; wave glints vary mostly luma"
    )
    chroma_weight: float = Field(1.5, ge=0.0, le=4.0, description="Weight of Cr and Cb in the contrast")
    contrast_threshold: int = Field(
        16, ge=1, le=254, description="Salient: weighted YCrCb distance to the row background above this"
    )
    min_area_px: int = Field(3, ge=1, description="Smallest component kept, pixels of the reduced image")
    max_area_fraction: float = Field(0.5, gt=0.0, le=1.0, description="Largest proposal, fraction of image")
    sky_margin_fraction: float = Field(
        0.03, ge=0.0, le=1.0, description="Drop components ending this far (fraction of H) above the horizon"
    )
    split_min_fraction: float = Field(
        0.1, gt=0.0, le=1.0, description="A hue family this share of a component's pixels becomes its own box"
    )
    dedupe_iou: float = Field(
        0.85, gt=0.0, le=1.0, description="Colour boxes this close to their parent are dropped"
    )
    max_proposals: int = Field(30, ge=1, le=256, description="At most this many crops reach the model")


class LiteConfig(BaseModel):
    """The lite backend: proposals, crop model and phrase scoring."""

    model_config = ConfigDict(extra="forbid")

    weights: Path = Field(DEFAULT_WEIGHTS, description="Crop-model weights file (.pt, tensors + metadata)")
    proposals: ProposalConfig = Field(default_factory=ProposalConfig)
    crop_context: float = Field(
        1.3,
        ge=1.0,
        le=3.0,
        description="Square crop side = context x the box's longer side (shape stays visible)",
    )
    min_score: float = Field(
        0.3, ge=0.0, le=1.0, description="Detections below this phrase score are dropped"
    )
    nms_iou: float = Field(
        0.5, gt=0.0, le=1.0, description="Same-phrase boxes overlapping more are suppressed"
    )
    unknown_category_weight: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="p(match) factor for a phrase naming no known category or colour (e.g. 'pier')",
    )
    num_threads: int = Field(1, ge=1, le=64, description="torch intra-op threads (one core is the target)")
