"""The ``hf`` backend: transformers GroundingDINO (or OWLv2) detection and CLIP verification.

Models load lazily, once, on first use or on ``warmup()``; from then on every method may be called
from several threads at once. Images are HxWx3 uint8 RGB; boxes are (x1, y1, x2, y2) pixels.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from grounding_service.backends.base import Detection
from grounding_service.backends.hf_config import HFBackendConfig
from grounding_service.backends.hf_detect import (
    Phrase,
    RawBox,
    build_caption_batch,
    build_phrases,
    chunk_phrases,
    decode_grounding_dino,
    decode_owlv2,
    phrase_token_ids,
    suppress,
)
from grounding_service.backends.hf_loading import load_pretrained, resolve_device, resolve_dtype
from grounding_service.backends.hf_verify import TextFeatureCache, crops
from services.errors import InputError, ModelNotFoundError
from services.geometry import Box

#: Side of the grey frame ``warmup`` runs through both models, pixels.
WARMUP_IMAGE_SIDE = 64


@dataclass
class _Models:
    """Everything ``from_pretrained`` produced, on its device."""

    detector: Any
    detector_processor: Any
    clip: Any
    clip_processor: Any
    device: str
    dtype: Any


def _check_image(image: np.ndarray) -> None:
    """Raise InputError unless ``image`` is a non-empty HxWx3 uint8 array."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise InputError(f"image shape {shape}: expected an HxWx3 RGB array")
    if image.dtype != np.uint8:
        raise InputError(f"image dtype {image.dtype}: expected uint8")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise InputError(f"image shape {image.shape}: zero-size image")


class HFBackend:
    """GroundingDINO or OWLv2 candidates, CLIP crop verification and CLIP text embeddings.

    Args:
        config: Model ids or directories, device, thresholds (``HFBackendConfig``).
    """

    name = "hf"

    def __init__(self, config: HFBackendConfig | None = None) -> None:
        self.config = config or HFBackendConfig()
        self._models: _Models | None = None
        self._load_lock = threading.Lock()
        # Fast tokenizers set their padding/truncation state per call, and the Rust side can
        # refuse a second thread mid-call ("Already borrowed"); the models run concurrently.
        self._tokenizer_lock = threading.Lock()
        self.text_cache = TextFeatureCache(self.config.text_cache_size)

    # -- loading ---------------------------------------------------------------------------------

    def _loaded(self) -> _Models:
        """The models, loading them on first call.

        Raises:
            ModelNotFoundError: Weights missing, with how to get them.
        """
        if self._models is not None:
            return self._models
        with self._load_lock:
            if self._models is None:
                self._models = self._load()
        return self._models

    def _load(self) -> _Models:
        from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor, CLIPModel, CLIPProcessor

        cfg = self.config
        device = resolve_device(cfg.device)
        dtype = resolve_dtype(device, cfg.fp16)
        detector_processor = load_pretrained(AutoProcessor, cfg.detector, "detector", cfg)
        detector = load_pretrained(
            AutoModelForZeroShotObjectDetection, cfg.detector, "detector", cfg, dtype=dtype
        )
        expected = "owlv2" if cfg.detector_kind == "owlv2" else "grounding-dino"
        found = detector.config.model_type.replace("_", "-")
        if found != expected:
            raise ModelNotFoundError(
                f"hf.detector = {cfg.detector!r} is a {found!r} model but hf.detector_kind = "
                f"{cfg.detector_kind!r}; set detector_kind to match the model"
            )
        clip_processor = load_pretrained(CLIPProcessor, cfg.clip, "clip", cfg)
        clip = load_pretrained(CLIPModel, cfg.clip, "clip", cfg, dtype=dtype)
        detector.to(device).eval()
        clip.to(device).eval()
        return _Models(detector, detector_processor, clip, clip_processor, device, dtype)

    @property
    def device(self) -> str:
        """The device the models run on (loads them if needed)."""
        return self._loaded().device

    def warmup(self) -> None:
        """Load both models and run one dummy detection and verification."""
        self._loaded()
        frame = np.full((WARMUP_IMAGE_SIDE, WARMUP_IMAGE_SIDE, 3), 127, dtype=np.uint8)
        self.detect(frame, ["boat"], ["pier"])
        self.verify(frame, [(8.0, 8.0, 40.0, 40.0)], ["boat"])
        self.text_cache.clear()

    # -- detection -------------------------------------------------------------------------------

    def detect(
        self, image: np.ndarray, positive: list[str], negative: list[str]
    ) -> tuple[list[Detection], list[Detection]]:
        """One detection pass over P+ and P- together; returns (B+, B-), best-scored first.

        Each box is assigned to exactly one phrase; ``Detection.phrase`` is that phrase as given.
        GroundingDINO prompt sets longer than ``max_text_tokens`` run as several captions in one
        batched forward pass.
        """
        _check_image(image)
        phrases = build_phrases(list(positive), list(negative))
        if not phrases:
            return [], []
        models = self._loaded()
        if self.config.detector_kind == "owlv2":
            raw = self._detect_owlv2(models, image, phrases)
        else:
            raw = self._detect_grounding_dino(models, image, phrases)
        kept = suppress(raw, self.config.nms_iou, self.config.max_detections, self.config.min_box_px)
        plus: list[Detection] = []
        minus: list[Detection] = []
        for r in kept:
            phrase = phrases[r.phrase]
            detection = Detection(
                box=r.box,
                score=r.score,
                phrase=phrase.original,
                negative=phrase.negative,
                extras={"chunk": r.chunk, "query": r.query, "detector": self.config.detector_kind},
            )
            (minus if phrase.negative else plus).append(detection)
        return plus, minus

    def caption_chunks(self, positive: list[str], negative: list[str]) -> list[list[str]]:
        """How ``detect`` splits the prompt sets into passes' captions (original phrases).

        OWLv2 takes every phrase as a separate query of one pass, so it is always one chunk.
        """
        phrases = build_phrases(list(positive), list(negative))
        if self.config.detector_kind == "owlv2":
            return [[phrase.original for phrase in phrases]] if phrases else []
        chunks, _ = self._chunks(self._loaded(), phrases)
        return [[phrases[i].original for i in chunk] for chunk in chunks]

    def _chunks(self, models: _Models, phrases: list[Phrase]) -> tuple[list[list[int]], list[list[int]]]:
        tokenizer = models.detector_processor.tokenizer
        limit = min(self.config.max_text_tokens, int(models.detector.config.max_text_len))
        budget = limit - 2  # [CLS] and [SEP]
        with self._tokenizer_lock:
            token_ids = phrase_token_ids(tokenizer, phrases, budget)
        return chunk_phrases(token_ids, budget), token_ids

    def _detect_grounding_dino(
        self, models: _Models, image: np.ndarray, phrases: list[Phrase]
    ) -> list[RawBox]:
        import torch

        chunks, token_ids = self._chunks(models, phrases)
        text, spans = build_caption_batch(chunks, token_ids, models.detector_processor.tokenizer)
        pixels = self._dino_pixels(models, image)
        n = len(chunks)
        inputs = {key: value.to(models.device) for key, value in text.items()}
        # The same frame under every caption chunk: one batched forward pass.
        inputs["pixel_values"] = pixels["pixel_values"].to(models.device, models.dtype).expand(n, -1, -1, -1)
        inputs["pixel_mask"] = pixels["pixel_mask"].to(models.device).expand(n, -1, -1)
        with torch.inference_mode():
            outputs = models.detector(**inputs)
        height, width = image.shape[:2]
        return decode_grounding_dino(
            outputs.logits, outputs.pred_boxes, chunks, spans, (width, height), self.config.dino_box_threshold
        )

    def _dino_pixels(self, models: _Models, image: np.ndarray) -> dict[str, Any]:
        """GroundingDINO ``pixel_values``/``pixel_mask`` (1, 3, h, w), resized per the config's edges."""
        size: dict[str, int] = {}
        if self.config.detector_shortest_edge is not None:
            size["shortest_edge"] = self.config.detector_shortest_edge
        if self.config.detector_longest_edge is not None:
            size["longest_edge"] = self.config.detector_longest_edge
        processor = models.detector_processor.image_processor
        if not size:
            return processor(images=image, return_tensors="pt")
        edges = ("shortest_edge", "longest_edge")
        current = {key: getattr(processor.size, key, None) for key in edges}
        merged = {key: value for key, value in current.items() if value is not None} | size
        return processor(images=image, return_tensors="pt", size=merged)

    def _detect_owlv2(self, models: _Models, image: np.ndarray, phrases: list[Phrase]) -> list[RawBox]:
        import torch

        max_tokens = int(models.detector.config.text_config.max_position_embeddings)
        # OWLv2 reads each phrase as its own query (16 tokens at most, longer ones are cut).
        with self._tokenizer_lock:
            inputs = models.detector_processor(
                text=[[phrase.text for phrase in phrases]],
                images=image,
                return_tensors="pt",
                padding="max_length",
                truncation=True,
                max_length=max_tokens,
            )
        inputs = {key: value.to(models.device) for key, value in inputs.items()}
        inputs["pixel_values"] = inputs["pixel_values"].to(models.dtype)
        with torch.inference_mode():
            outputs = models.detector(**inputs)
        height, width = image.shape[:2]
        return decode_owlv2(
            outputs.logits, outputs.pred_boxes, (width, height), self.config.owlv2_box_threshold
        )

    # -- verification and text -------------------------------------------------------------------

    def _text_features(self, models: _Models, texts: list[str]) -> np.ndarray:
        import torch

        if not texts:
            return np.zeros((0, int(models.clip.config.projection_dim)), dtype=np.float32)
        with self._tokenizer_lock:
            tokens = models.clip_processor.tokenizer(
                texts,
                padding=True,
                truncation=True,
                max_length=int(models.clip.config.text_config.max_position_embeddings),
                return_tensors="pt",
            )
        with torch.inference_mode():
            # transformers 5 returns an output object; the projected embedding is pooler_output.
            features = models.clip.get_text_features(**tokens.to(models.device)).pooler_output
        return _normalised(features)

    def embed_text(self, texts: list[str]) -> np.ndarray:
        """L2-normalised CLIP text embeddings, (len(texts), dim) float32; cached per text tuple."""
        models = self._loaded()
        return self.text_cache.get(list(texts), lambda batch: self._text_features(models, batch)).copy()

    def verify(self, image: np.ndarray, boxes: list[Box], prompts: list[str]) -> np.ndarray:
        """Cosine similarity of each box crop to each prompt, (len(boxes), len(prompts)) in [-1, 1].

        All crops go through CLIP's image tower in one batch; the prompts' text features come from
        the per-tuple cache.
        """
        _check_image(image)
        models = self._loaded()
        text = self.text_cache.get(list(prompts), lambda batch: self._text_features(models, batch))
        if not boxes or not prompts:
            return np.zeros((len(boxes), len(prompts)), dtype=np.float32)
        image_features = self._image_features(
            models, crops(image, boxes, self.config.crop_margin, self.config.min_crop_px)
        )
        return np.clip(image_features @ text.T, -1.0, 1.0).astype(np.float32)

    def _image_features(self, models: _Models, patches: list[np.ndarray]) -> np.ndarray:
        import torch

        pixels = models.clip_processor.image_processor(images=patches, return_tensors="pt")["pixel_values"]
        with torch.inference_mode():
            features = models.clip.get_image_features(
                pixel_values=pixels.to(models.device, models.dtype)
            ).pooler_output
        return _normalised(features)


def _normalised(features: Any) -> np.ndarray:
    """Rows scaled to unit L2 norm, as float32 numpy."""
    array = features.float().cpu().numpy()
    norms = np.linalg.norm(array, axis=1, keepdims=True)
    return (array / np.maximum(norms, 1e-12)).astype(np.float32)
