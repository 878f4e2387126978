"""Pixel colour quantisation for the lite backend's proposal stage.

The crop model predicts an object's colour class; this module only sorts *pixels* into coarse
hue families, so that touching objects of different colours (a red marker beside a magenta one)
become separate proposals. Hue ranges are OpenCV's 8-bit HSV scale (hue 0-179, S and V 0-255).
"""

from __future__ import annotations

import cv2
import numpy as np

#: Chromatic hue families that split proposals: (name, lowest hue, highest hue), OpenCV hue units
#: (degrees / 2). Red wraps around 0, so it appears twice.
HUE_FAMILIES: tuple[tuple[str, int, int], ...] = (
    ("red", 0, 7),
    ("orange", 8, 19),
    ("yellow", 20, 34),
    ("green", 35, 84),
    ("blue", 85, 127),
    ("magenta", 128, 166),
    ("red", 167, 179),
)
#: Names of the chromatic families, in a fixed order (label 1..n in ``hue_family_map``; 0 = none).
FAMILY_NAMES: tuple[str, ...] = ("red", "orange", "yellow", "green", "blue", "magenta")


def _build_lut() -> np.ndarray:
    lut = np.zeros(256, dtype=np.uint8)
    for name, low, high in HUE_FAMILIES:
        lut[low : high + 1] = FAMILY_NAMES.index(name) + 1
    return lut


#: Hue byte -> family label (1..len(FAMILY_NAMES)); 0 beyond OpenCV's hue range.
_HUE_LUT = _build_lut()


def hue_family_map(hsv: np.ndarray, min_saturation: int, min_value: int) -> np.ndarray:
    """Label each pixel with its chromatic hue family.

    Args:
        hsv: HxWx3 uint8 image in OpenCV HSV (hue 0-179).
        min_saturation: a pixel is chromatic when its saturation (0-255) reaches this ...
        min_value: ... and its value (0-255) reaches this.

    Returns:
        HxW uint8 labels: 0 for achromatic pixels (grey, white, black, dim), else
        ``1 + FAMILY_NAMES.index(family)``.
    """
    labels = cv2.LUT(cv2.extractChannel(hsv, 0), _HUE_LUT)
    chromatic = cv2.inRange(hsv, (0, min_saturation, min_value), (255, 255, 255))
    return cv2.bitwise_and(labels, labels, mask=chromatic)
