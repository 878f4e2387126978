"""Settings of the ``hf`` backend (transformers GroundingDINO or OWLv2, plus CLIP).

Light on purpose (pydantic only): ``GroundingConfig.hf`` embeds it, and the CLI imports it for its
defaults, without pulling in torch or transformers.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: Default open-vocabulary detector: GroundingDINO with a Swin-T backbone (689 MB).
DEFAULT_DETECTOR = "IDEA-Research/grounding-dino-tiny"
#: The OWLv2 checkpoint meant when ``detector_kind`` is "owlv2" and no detector is named.
DEFAULT_OWLV2_DETECTOR = "google/owlv2-base-patch16-ensemble"
#: Default crop verifier and text encoder: CLIP ViT-B/32 (224 px crops, 512-d embeddings).
DEFAULT_CLIP = "openai/clip-vit-base-patch32"

DetectorKind = Literal["grounding-dino", "owlv2"]


class HFBackendConfig(BaseModel):
    """Model ids (or local directories), device and the thresholds of the ``hf`` backend.

    Attributes:
        detector: Hugging Face model id or a local directory holding a saved detector and its
            processor. Left out, it is the default checkpoint of ``detector_kind``.
        detector_kind: Which detector family ``detector`` is.
        clip: Hugging Face model id or local directory of a CLIP model and processor.
        cache_dir: Hugging Face cache directory to read (and, with ``allow_download``, fill);
            ``None`` uses the library's default cache.
        allow_download: Fetch missing weights from the Hub at load time. Off by default, so a
            service never reaches the network: fetch weights with ``sgnav models download``.
        device: "auto" (cuda, then mps, then cpu), "cpu", "mps", "cuda" or "cuda:N".
        fp16: Run the models in float16 when the device is CUDA (ignored elsewhere).
        dino_box_threshold: GroundingDINO: keep a box when its assigned phrase's best token
            probability is at least this.
        owlv2_box_threshold: OWLv2: keep a box when its best query probability is at least this
            (OWLv2 scores run much lower than GroundingDINO's).
        nms_iou: Boxes of the same phrase overlapping more than this IoU are merged into the
            best-scored one; 1.0 disables the suppression.
        min_box_px: Boxes narrower or shorter than this (pixels, after clipping to the frame) are
            dropped: nothing that small can be verified or approached.
        max_detections: At most this many boxes per image (best-scored first), P+ and P- together.
        max_text_tokens: GroundingDINO text budget per pass, special tokens included; longer prompt
            sets are split into chunks that run together as one batched pass. Clamped to the
            model's own limit (256 for the released checkpoints).
        detector_shortest_edge: Resize frames to this shortest edge (pixels) before detection;
            ``None`` keeps the processor's setting (800 for GroundingDINO).
        detector_longest_edge: Cap on the resized longest edge (pixels); ``None`` keeps the
            processor's setting (1333 for GroundingDINO).
        crop_margin: CLIP crops grow by this fraction of the box side on every side, so the
            verifier sees a little context around the object.
        min_crop_px: CLIP crops are widened to at least this many pixels a side.
        text_cache_size: How many prompt tuples keep their CLIP text features (LRU).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    detector: str = Field(default=DEFAULT_DETECTOR, min_length=1)
    detector_kind: DetectorKind = "grounding-dino"
    clip: str = Field(default=DEFAULT_CLIP, min_length=1)
    cache_dir: str | None = None
    allow_download: bool = False
    device: str = Field(default="auto", pattern=r"^(auto|cpu|mps|cuda(:\d+)?)$")
    fp16: bool = True
    dino_box_threshold: float = Field(default=0.35, gt=0.0, lt=1.0)
    owlv2_box_threshold: float = Field(default=0.1, gt=0.0, lt=1.0)
    nms_iou: float = Field(default=0.7, gt=0.0, le=1.0)
    min_box_px: float = Field(default=1.0, ge=0.0, le=1000.0)
    max_detections: int = Field(default=50, ge=1, le=900)
    max_text_tokens: int = Field(default=256, ge=8, le=4096)
    detector_shortest_edge: int | None = Field(default=None, ge=32, le=4096)
    detector_longest_edge: int | None = Field(default=None, ge=32, le=8192)
    crop_margin: float = Field(default=0.1, ge=0.0, le=2.0)
    min_crop_px: int = Field(default=10, ge=1, le=1024)
    text_cache_size: int = Field(default=128, ge=1, le=100_000)

    @model_validator(mode="before")
    @classmethod
    def _default_detector_of_kind(cls, data: Any) -> Any:
        """``detector_kind: owlv2`` alone means the default OWLv2 checkpoint."""
        if isinstance(data, dict) and data.get("detector_kind") == "owlv2" and data.get("detector") is None:
            return {**data, "detector": DEFAULT_OWLV2_DETECTOR}
        return data

    @property
    def box_threshold(self) -> float:
        """The box threshold of the configured detector kind."""
        return self.owlv2_box_threshold if self.detector_kind == "owlv2" else self.dino_box_threshold
