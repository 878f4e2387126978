"""Synthetic harbour frames and a small real backend that grounds on their pixels (for the grounding tests).

``draw_scene`` paints sky, sea and flat-coloured shapes (a disc is a floating marker, a tall box with a
cone a buoy, a narrow box a cylinder marker, a wide hull with a cabin a boat). ``SynthBackend``
implements ``GroundingBackend`` on pixels only: it segments non-background regions, reads each
region's hue and shape, and scores regions against phrases through ``parse_phrase``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from grounding_service.backends.base import Detection
from grounding_service.parse import parse_phrase
from grounding_service.vocabulary import PARENTS

SKY = (150, 190, 230)
SEA = (30, 70, 110)
RGB = {
    "magenta": (220, 30, 200),
    "red": (220, 30, 30),
    "green": (30, 180, 40),
    "yellow": (235, 215, 20),
    "blue": (30, 60, 230),
    "orange": (240, 130, 20),
    "white": (245, 245, 245),
    "black": (15, 15, 15),
}
HORIZON = 0.4  # fraction of the image height


@dataclass(frozen=True)
class Obj:
    """One painted object: category, colour, centre x and bottom y (pixels), height (pixels)."""

    category: str
    colour: str
    cx: float
    bottom: float
    height: float


def draw_scene(objects: list[Obj], size: tuple[int, int] = (320, 240)) -> tuple[np.ndarray, list[tuple]]:
    """Paint ``objects``; returns the RGB frame and each object's box (x1, y1, x2, y2)."""
    width, height = size
    img = np.zeros((height, width, 3), np.uint8)
    horizon = int(HORIZON * height)
    img[:horizon] = SKY
    img[horizon:] = SEA
    boxes = []
    for o in objects:
        col = RGB[o.colour]
        h = o.height
        if o.category == "floating_marker":
            r = h / 2
            cv2.circle(img, (int(o.cx), int(o.bottom - r)), int(r), col, -1)
            boxes.append((o.cx - r, o.bottom - 2 * r, o.cx + r, o.bottom))
        elif o.category == "buoy":
            w = h * 0.5
            cv2.rectangle(
                img, (int(o.cx - w / 2), int(o.bottom - h * 0.7)), (int(o.cx + w / 2), int(o.bottom)), col, -1
            )
            tri = np.array(
                [[o.cx - w / 2, o.bottom - h * 0.7], [o.cx + w / 2, o.bottom - h * 0.7], [o.cx, o.bottom - h]]
            )
            cv2.fillPoly(img, [tri.astype(np.int32)], col)
            boxes.append((o.cx - w / 2, o.bottom - h, o.cx + w / 2, o.bottom))
        elif o.category == "cylinder_marker":
            w = h * 0.3
            cv2.rectangle(
                img, (int(o.cx - w / 2), int(o.bottom - h)), (int(o.cx + w / 2), int(o.bottom)), col, -1
            )
            boxes.append((o.cx - w / 2, o.bottom - h, o.cx + w / 2, o.bottom))
        else:  # a vessel: wide hull and a cabin; width/height ratio encodes the type
            ratio = {"patrol_boat": 2.2, "tugboat": 1.6, "container_ship": 4.0}.get(o.category, 3.0)
            w = h * ratio
            cv2.rectangle(
                img, (int(o.cx - w / 2), int(o.bottom - h * 0.5)), (int(o.cx + w / 2), int(o.bottom)), col, -1
            )
            cv2.rectangle(
                img,
                (int(o.cx - w / 6), int(o.bottom - h)),
                (int(o.cx + w / 6), int(o.bottom - h * 0.5)),
                col,
                -1,
            )
            boxes.append((o.cx - w / 2, o.bottom - h, o.cx + w / 2, o.bottom))
    return img, boxes


def _hue_colour(pixels: np.ndarray) -> str:
    dist = {
        name: float(np.abs(pixels.astype(int) - np.array(rgb)).sum(axis=1).mean())
        for name, rgb in RGB.items()
    }
    return min(dist, key=dist.get)  # type: ignore[arg-type]


def _shape_category(w: float, h: float, fill: float) -> str:
    aspect = w / h
    if aspect > 1.3:
        return "container_ship" if aspect > 3.3 else ("patrol_boat" if aspect > 1.9 else "tugboat")
    if aspect < 0.4:
        return "cylinder_marker"
    return "floating_marker" if fill < 0.83 and aspect > 0.8 else "buoy"


class SynthBackend:
    """GroundingBackend for ``draw_scene`` frames: segmentation, shape/colour reading, phrase scoring."""

    name = "synth"

    def __init__(self) -> None:
        self.calls = {"detect": 0, "verify": 0, "embed_text": 0}

    def _regions(self, image: np.ndarray) -> list[tuple[tuple[float, float, float, float], str, str]]:
        diff_sky = np.abs(image.astype(int) - np.array(SKY)).sum(axis=2)
        diff_sea = np.abs(image.astype(int) - np.array(SEA)).sum(axis=2)
        mask = ((diff_sky > 40) & (diff_sea > 40)).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        out = []
        for i in range(1, n):
            x, y, w, h, area = stats[i]
            if area < 6:
                continue
            pixels = image[labels == i]
            out.append(
                (
                    (float(x), float(y), float(x + w), float(y + h)),
                    _shape_category(w, h, area / (w * h)),
                    _hue_colour(pixels),
                )
            )
        return out

    @staticmethod
    def _match(category: str, colour: str, phrase: str) -> float:
        spec = parse_phrase(phrase)
        if spec.category is None and spec.colour is None:
            return 0.0
        if spec.colour is not None and spec.colour != colour:
            return 0.0
        if spec.category is not None and spec.category not in (category, PARENTS[category]):
            return 0.0
        specific = (spec.colour is not None) + (spec.category == category) * 2 + (spec.category is not None)
        return 0.4 + 0.15 * specific

    def detect(
        self, image: np.ndarray, positive: list[str], negative: list[str]
    ) -> tuple[list[Detection], list[Detection]]:
        self.calls["detect"] += 1
        pos, neg = [], []
        phrases = [(p, False) for p in positive] + [(p, True) for p in negative]
        for box, category, colour in self._regions(image):
            scored = [(self._match(category, colour, p), p, is_neg) for p, is_neg in phrases]
            score, phrase, is_neg = max(scored, key=lambda t: t[0]) if scored else (0.0, "", False)
            if score <= 0:
                continue
            (neg if is_neg else pos).append(Detection(box=box, score=score, phrase=phrase, negative=is_neg))
        return pos, neg

    def verify(
        self, image: np.ndarray, boxes: list[tuple[float, float, float, float]], prompts: list[str]
    ) -> np.ndarray:
        self.calls["verify"] += 1
        out = np.zeros((len(boxes), len(prompts)), np.float32)
        for i, box in enumerate(boxes):
            x1, y1, x2, y2 = (int(round(v)) for v in box)
            crop = image[y1:y2, x1:x2].reshape(-1, 3)
            mask = (np.abs(crop.astype(int) - np.array(SEA)).sum(axis=1) > 40) & (
                np.abs(crop.astype(int) - np.array(SKY)).sum(axis=1) > 40
            )
            colour = _hue_colour(crop[mask]) if mask.any() else "grey"
            category = _shape_category(x2 - x1, y2 - y1, mask.mean() if mask.size else 0)
            for j, p in enumerate(prompts):
                m = self._match(category, colour, p)
                out[i, j] = m if m > 0 else -0.2
        return out

    def embed_text(self, texts: list[str]) -> np.ndarray:
        self.calls["embed_text"] += 1
        out = np.zeros((len(texts), 128), np.float32)
        for i, text in enumerate(texts):
            for word in text.lower().split():
                out[i, sum(map(ord, word)) * 31 % 128] += 1.0
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)

    def warmup(self) -> None:
        self.detect(np.zeros((8, 8, 3), np.uint8), ["buoy"], [])
