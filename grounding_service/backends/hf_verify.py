"""CLIP crop preparation and the text-feature cache of the ``hf`` backend."""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence

import numpy as np

from services.errors import InputError


def crop_window(
    box: Sequence[float], image_size: tuple[int, int], margin: float, min_side: int
) -> tuple[int, int, int, int]:
    """Integer crop (x1, y1, x2, y2), pixels, around ``box`` for the verifier.

    The box grows by ``margin`` times its side on every side, then to at least ``min_side`` pixels a
    side about its centre, and is clipped to the image (keeping at least one pixel).

    Raises:
        InputError: The box is not four finite numbers with x2 >= x1 and y2 >= y1.
    """
    width, height = image_size
    if len(box) != 4 or not all(math.isfinite(float(v)) for v in box):
        raise InputError(f"box {list(box)!r}: expected four finite pixel coordinates (x1, y1, x2, y2)")
    x1, y1, x2, y2 = (float(v) for v in box)
    if x2 < x1 or y2 < y1:
        raise InputError(f"box {[x1, y1, x2, y2]!r}: x2 < x1 or y2 < y1")
    bw, bh = x2 - x1, y2 - y1
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    half_w = max(bw * (1 + 2 * margin), min_side) / 2
    half_h = max(bh * (1 + 2 * margin), min_side) / 2
    left = int(np.clip(math.floor(cx - half_w), 0, width - 1))
    top = int(np.clip(math.floor(cy - half_h), 0, height - 1))
    right = int(np.clip(math.ceil(cx + half_w), left + 1, width))
    bottom = int(np.clip(math.ceil(cy + half_h), top + 1, height))
    return left, top, right, bottom


def crops(
    image: np.ndarray, boxes: Sequence[Sequence[float]], margin: float, min_side: int
) -> list[np.ndarray]:
    """HxWx3 crops of ``image`` (views) for each box, as ``crop_window`` sizes them."""
    size = (image.shape[1], image.shape[0])
    out = []
    for box in boxes:
        left, top, right, bottom = crop_window(box, size, margin, min_side)
        out.append(image[top:bottom, left:right])
    return out


class TextFeatureCache:
    """LRU cache of L2-normalised text features keyed by the prompt tuple; thread-safe.

    A description's P+ is verified against every candidate of every frame, so its text features
    are computed once per description, not per frame.
    """

    def __init__(self, capacity: int) -> None:
        self._capacity = capacity
        self._items: OrderedDict[tuple[str, ...], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, prompts: Sequence[str], compute: Callable[[list[str]], np.ndarray]) -> np.ndarray:
        """Features of ``prompts`` (len(prompts), dim), from the cache or from ``compute``."""
        key = tuple(prompts)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return self._items[key]
            self.misses += 1
        # Computed outside the lock so concurrent requests for other prompts do not wait.
        features = compute(list(key))
        features.setflags(write=False)
        with self._lock:
            self._items[key] = features
            self._items.move_to_end(key)
            while len(self._items) > self._capacity:
                self._items.popitem(last=False)
        return features

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def clear(self) -> None:
        """Forget every cached entry (the hit/miss counters stay)."""
        with self._lock:
            self._items.clear()
