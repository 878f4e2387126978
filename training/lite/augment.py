"""Image-level domain randomisation of training renders (numpy + OpenCV), so real cameras look familiar.

Applied to a rendered frame with its id mask (object ``i`` as ``i + 1``, structures 255, water and
sky 0), each step with its own probability:

  sky and water recoloured apart (tint, brightness; dark teal lakes and grey seas), an own-vessel
  occluder (bow, rails and deck gear in the lower part of the frame, as on a real boat's camera;
  objects it covers lose those pixels from their boxes), sun glare (bloom and a lens streak),
  haze and fog towards the horizon, exposure, gamma, white balance, contrast, saturation,
  vignetting, blur (defocus or motion), resolution loss, sensor noise and JPEG compression.

Labels stay the truth of what is still visible: boxes are recomputed from the id mask where the
occluder covers pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Probabilities of the optional steps.
P_SKY, P_WATER, P_OCCLUDER, P_GLARE, P_FOG = 0.6, 0.6, 0.35, 0.3, 0.4
P_VIGNETTE, P_BLUR, P_MOTION, P_DOWNSAMPLE = 0.3, 0.35, 0.1, 0.25
#: JPEG quality range of the stored frame.
JPEG_QUALITY = (35, 95)


@dataclass(frozen=True)
class Visible:
    """An object's visible box after augmentation: scene index, box (pixels), visible fraction."""

    index: int
    box: tuple[float, float, float, float]
    visible_fraction: float


def _uniform(rng: np.random.Generator, low: float, high: float, size=None):
    return rng.uniform(low, high, size)


def _recolour(image: np.ndarray, region: np.ndarray, rng: np.random.Generator, dark: bool) -> None:
    """Tint and rescale the pixels of ``region`` in place (float32 image)."""
    if not region.any():
        return
    gains = _uniform(rng, 0.65, 1.35, 3) * _uniform(rng, 0.35 if dark else 0.7, 1.25)
    shift = _uniform(rng, -25, 25, 3)
    image[region] = image[region] * gains + shift


def _occluder(height: int, width: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An own-vessel occluder: (mask HxW bool, RGB image HxWx3 float32) of bow, rails and gear."""
    mask = np.zeros((height, width), np.uint8)
    base = _uniform(rng, 30, 200)
    colour = np.clip(base + _uniform(rng, -15, 25, 3), 0, 255)
    top = int(height * _uniform(rng, 0.62, 0.92))
    n = int(rng.integers(3, 7))
    xs = np.sort(_uniform(rng, -0.1 * width, 1.1 * width, n))
    ys = _uniform(rng, top, height, n)
    polygon = np.array([[xs[0], height], *zip(xs, ys, strict=True), [xs[-1], height]], np.int32)
    cv2.fillPoly(mask, [polygon], 1)
    for _ in range(int(rng.integers(0, 4))):  # rails, cables and posts
        x0, x1 = _uniform(rng, 0, width, 2)
        y0, y1 = _uniform(rng, top - 0.1 * height, height, 2)
        cv2.line(mask, (int(x0), int(y0)), (int(x1), int(y1)), 1, int(rng.integers(1, 6)))
    ramp = np.linspace(_uniform(rng, 0.7, 1.1), _uniform(rng, 0.5, 1.3), width, dtype=np.float32)
    rgb = np.empty((height, width, 3), np.float32)
    rgb[:] = colour[None, None, :] * ramp[None, :, None]
    return mask.astype(bool), rgb


def _glare(image: np.ndarray, horizon: float, rng: np.random.Generator) -> None:
    """Add a sun bloom (and sometimes a lens streak) in place."""
    height, width = image.shape[:2]
    cx, cy = _uniform(rng, -0.1, 1.1) * width, _uniform(rng, -0.2, 1.0) * max(horizon, 1.0)
    radius = _uniform(rng, 20, 220)
    yy, xx = np.ogrid[:height, :width]
    bloom = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * radius * radius)).astype(np.float32)
    image += _uniform(rng, 60, 255) * bloom[:, :, None] * np.array([1.0, 0.97, 0.9], np.float32)
    if rng.uniform() < 0.5:
        streak = np.zeros((height, width), np.float32)
        angle = _uniform(rng, 0, np.pi)
        dx, dy = np.cos(angle) * 2 * width, np.sin(angle) * 2 * width
        cv2.line(
            streak, (int(cx - dx), int(cy - dy)), (int(cx + dx), int(cy + dy)), 1.0, int(rng.integers(1, 4))
        )
        streak = cv2.GaussianBlur(streak, (0, 0), 2.0) * bloom**0.3
        image += _uniform(rng, 40, 160) * streak[:, :, None]


def _fog(image: np.ndarray, horizon: float, rng: np.random.Generator) -> None:
    """Blend towards a fog colour, most at the horizon, in place."""
    height = image.shape[0]
    fog = np.clip(_uniform(rng, 150, 235) + _uniform(rng, -15, 15, 3), 0, 255).astype(np.float32)
    strength = _uniform(rng, 0.1, 0.6)
    spread = _uniform(rng, 0.05, 0.5) * height
    rows = np.arange(height, dtype=np.float32)
    weight = strength * np.exp(-np.abs(rows - horizon) / spread) + _uniform(rng, 0.0, 0.2)
    weight = np.clip(weight, 0.0, 0.85)[:, None, None]
    image *= 1.0 - weight
    image += weight * fog


def augment(
    image: np.ndarray, mask: np.ndarray, horizon: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray | None]:
    """Domain-randomise one rendered frame.

    Args:
        image: HxWx3 uint8 RGB render.
        mask: HxW uint8 id mask of the render.
        horizon: the horizon row of the render's camera, pixels.
        rng: seeded generator.

    Returns:
        ``(image, occluder)``: the randomised HxWx3 uint8 RGB frame and the HxW bool mask of the
        own-vessel occluder drawn over it (None when none was drawn).
    """
    height, width = image.shape[:2]
    out = image.astype(np.float32)
    empty = mask == 0
    rows = np.arange(height)[:, None]
    if rng.uniform() < P_SKY:
        _recolour(out, empty & (rows < horizon), rng, dark=False)
    if rng.uniform() < P_WATER:
        _recolour(out, empty & (rows >= horizon), rng, dark=True)
    if rng.uniform() < P_FOG:
        _fog(out, horizon, rng)
    if rng.uniform() < P_GLARE:
        _glare(out, horizon, rng)
    occluder = None
    if rng.uniform() < P_OCCLUDER:
        occluder, rgb = _occluder(height, width, rng)
        out[occluder] = rgb[occluder]
    # Exposure, white balance, contrast, saturation, gamma.
    out *= _uniform(rng, 0.45, 1.5) * _uniform(rng, 0.86, 1.14, 3)
    mean = out.mean()
    out = (out - mean) * _uniform(rng, 0.6, 1.35) + mean
    grey = out.mean(axis=2, keepdims=True)
    out = (out - grey) * _uniform(rng, 0.4, 1.4) + grey
    out = np.clip(out, 0, 255)
    gamma = _uniform(rng, 0.7, 1.5)
    out = 255.0 * (out / 255.0) ** gamma
    if rng.uniform() < P_VIGNETTE:
        yy, xx = np.ogrid[:height, :width]
        r2 = ((xx - width / 2) / (width / 2)) ** 2 + ((yy - height / 2) / (height / 2)) ** 2
        out *= (1.0 - _uniform(rng, 0.1, 0.5) * np.clip(r2 / 2, 0, 1)).astype(np.float32)[:, :, None]
    if rng.uniform() < P_BLUR:
        out = cv2.GaussianBlur(out, (0, 0), _uniform(rng, 0.4, 1.4))
    if rng.uniform() < P_MOTION:
        length = int(rng.integers(3, 8))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2] = 1.0 / length
        rotation = cv2.getRotationMatrix2D((length / 2 - 0.5, length / 2 - 0.5), _uniform(rng, 0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, rotation, (length, length))
        out = cv2.filter2D(out, -1, kernel / max(kernel.sum(), 1e-6))
    if rng.uniform() < P_DOWNSAMPLE:
        factor = _uniform(rng, 0.45, 0.8)
        small = cv2.resize(out, (int(width * factor), int(height * factor)), interpolation=cv2.INTER_AREA)
        out = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    out += rng.normal(0.0, _uniform(rng, 0.0, 9.0), out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8), occluder


def visible_boxes(mask: np.ndarray, occluder: np.ndarray | None, truth_objects: list) -> list[Visible]:
    """Every object's box after the occluder: from the id mask's pixels that the occluder left.

    Args:
        mask: HxW uint8 id mask (object ``i`` as ``i + 1``).
        occluder: HxW bool occluder mask, or None.
        truth_objects: the frame's ``ObjectTruth`` list, in scene order (index ``i`` is id ``i + 1``).

    Returns:
        One :class:`Visible` per object with pixels left, in scene order.
    """
    out = []
    for i, obj in enumerate(truth_objects):
        if obj.box is None:
            continue
        if occluder is None:
            out.append(Visible(i, tuple(float(v) for v in obj.box), float(obj.visible_fraction)))
            continue
        x1, y1, x2, y2 = obj.box
        hit = mask[y1:y2, x1:x2] == i + 1
        before = int(np.count_nonzero(hit))
        hit &= ~occluder[y1:y2, x1:x2]
        after = int(np.count_nonzero(hit))
        if after == 0:
            continue
        rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
        box = (x1 + int(cols[0]), y1 + int(rows[0]), x1 + int(cols[-1]) + 1, y1 + int(rows[-1]) + 1)
        fraction = float(obj.visible_fraction) * after / max(before, 1)
        out.append(Visible(i, tuple(float(v) for v in box), fraction))
    return out


def encode_jpeg(image: np.ndarray, rng: np.random.Generator) -> bytes:
    """The RGB frame as JPEG bytes at a drawn quality (its artefacts are part of the randomisation)."""
    quality = int(rng.integers(JPEG_QUALITY[0], JPEG_QUALITY[1] + 1))
    ok, data = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    return data.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> HxWx3 uint8 RGB."""
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
