"""The narrow interface every grounding backend implements (lite, hf).

Images are HxWx3 uint8 RGB numpy arrays. Boxes are ``(x1, y1, x2, y2)`` float pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from services.geometry import Box


@dataclass(frozen=True)
class Detection:
    """One detector box, assigned to exactly one prompt phrase."""

    box: Box
    score: float
    phrase: str
    #: True when ``phrase`` came from the negative (distractor) prompt set P-.
    negative: bool = False
    extras: dict = field(default_factory=dict, compare=False)


@runtime_checkable
class GroundingBackend(Protocol):
    """Open-vocabulary detector, crop verifier and text encoder."""

    name: str

    def detect(
        self, image: np.ndarray, positive: list[str], negative: list[str]
    ) -> tuple[list[Detection], list[Detection]]:
        """One detection pass over P+ and P- together; returns (B+, B-)."""

    def verify(self, image: np.ndarray, boxes: list[Box], prompts: list[str]) -> np.ndarray:
        """Similarity of each box crop to each prompt: array (len(boxes), len(prompts)), cosine in [-1, 1]."""

    def embed_text(self, texts: list[str]) -> np.ndarray:
        """L2-normalised text embeddings, array (len(texts), dim)."""

    def warmup(self) -> None:
        """Load weights and run one dummy pass, so the first real request is not slow."""
