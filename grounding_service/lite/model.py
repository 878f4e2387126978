"""The lite backend's crop classifier: a small CNN over square context crops.

One forward pass per crop gives four heads:
  * category logits over the scene categories plus ``background`` (water, sky, waves, clouds,
    shoreline, structures, and boxes that cover no object);
  * colour logits over the colour classes (meaningful for objects only);
  * localisation quality: the predicted IoU of the box with the object it covers, so a box that
    frames a whole vessel outranks one around its hull alone;
  * box regression: where the covered object's edges are, as offsets from the box's edges in
    units of the crop window's side (R-CNN style), so a seed on a hull grows to the whole boat
    and a box that includes the reflection shrinks to the object.

Weights are saved as a plain dict of tensors plus metadata (class names, crop size), loadable
with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from services.errors import ModelNotFoundError

#: The non-object label appended after the scene categories.
BACKGROUND = "background"
#: Crop side fed to the network, pixels.
CROP_SIZE = 32
#: Smallest crop window, pixels of the input image (tiny distant objects keep some context).
MIN_WINDOW_PX = 8
#: Where the box bottom sits in its crop window, as a fraction of the window height from the top.
WINDOW_BOTTOM_ANCHOR = 0.8
#: Conv widths of the three stride-2 stages and the final stage.
CHANNELS = (16, 32, 64)
#: Format version written into the weights file; bump when the layout changes.
FORMAT_VERSION = 2


class CropNet(nn.Module):
    """Conv-BN-ReLU stages at stride 2 (32 -> 16 -> 8 -> 4), one more conv, global pooling, heads."""

    def __init__(self, n_categories: int, n_colours: int, channels: tuple[int, int, int] = CHANNELS):
        super().__init__()
        layers: list[nn.Module] = []
        previous = 3
        for width in channels:
            layers += [nn.Conv2d(previous, width, 3, stride=2, padding=1), nn.BatchNorm2d(width), nn.ReLU()]
            previous = width
        layers += [nn.Conv2d(previous, previous, 3, padding=1), nn.BatchNorm2d(previous), nn.ReLU()]
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.n_categories, self.n_colours = n_categories, n_colours
        self.head = nn.Linear(previous, n_categories + n_colours + 1 + 4)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Args: x (N, 3, S, S) float in [-1, 1].

        Returns:
            (category logits (N, C), colour logits (N, K), IoU logit (N,), box deltas (N, 4)).
        """
        out = self.head(self.features(x))
        k, c = self.n_categories, self.n_colours
        return out[:, :k], out[:, k : k + c], out[:, k + c], out[:, k + c + 1 :]


def to_input(crops: np.ndarray) -> torch.Tensor:
    """(N, S, S, 3) uint8 RGB crops -> (N, 3, S, S) float32 in [-1, 1]."""
    tensor = torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float()
    return tensor.mul_(2.0 / 255.0).sub_(1.0)


def crop_window(box: tuple[float, float, float, float], context: float) -> tuple[int, int, int, int]:
    """Square window around a box, pixels: side = context x the longer box side (>= MIN_WINDOW_PX).

    Centred horizontally; vertically the box bottom sits at WINDOW_BOTTOM_ANCHOR of the window
    height (but the box stays inside), because objects rise from the water: a seed on a hull
    needs the room above it where the cabin and mast are.
    """
    x1, y1, x2, y2 = box
    side = max(MIN_WINDOW_PX, context * max(x2 - x1, y2 - y1))
    top = min(y2 - WINDOW_BOTTOM_ANCHOR * side, (y1 + y2) / 2 - side / 2)
    left = (x1 + x2) / 2 - side / 2
    left_px, top_px, size = int(round(left)), int(round(top)), int(round(side))
    return left_px, top_px, left_px + size, top_px + size


def extract_crops(
    image: np.ndarray, boxes: list[tuple[float, float, float, float]], context: float
) -> np.ndarray:
    """Square context crops of ``boxes``, resized to CROP_SIZE; parts beyond the image edge replicate it.

    Args:
        image: HxWx3 uint8 RGB.
        boxes: ``(x1, y1, x2, y2)`` pixels.
        context: window side over the box's longer side.

    Returns:
        (N, CROP_SIZE, CROP_SIZE, 3) uint8.
    """
    height, width = image.shape[:2]
    out = np.empty((len(boxes), CROP_SIZE, CROP_SIZE, 3), np.uint8)
    for i, box in enumerate(boxes):
        left, top, right, bottom = crop_window(box, context)
        x1, y1 = min(max(0, left), width - 1), min(max(0, top), height - 1)
        x2, y2 = max(min(width, right), x1 + 1), max(min(height, bottom), y1 + 1)
        # Decimate big windows first: INTER_AREA over hundreds of pixels per output pixel is slow.
        step = max(1, (right - left) // (2 * CROP_SIZE))
        patch = image[y1:y2:step, x1:x2:step]
        pads = [max(0, v) // step for v in (y1 - top, bottom - y2, x1 - left, right - x2)]
        if any(pads):
            patch = cv2.copyMakeBorder(patch, *pads, cv2.BORDER_REPLICATE)
        out[i] = cv2.resize(patch, (CROP_SIZE, CROP_SIZE), interpolation=cv2.INTER_AREA)
    return out


@dataclass(frozen=True)
class CropOutputs:
    """Crop-model outputs for N crops (float32 arrays).

    Attributes:
        p_category: (N, C) probabilities; the last column is background.
        p_colour: (N, K) probabilities.
        iou: (N,) predicted IoU of each box with the object it covers.
        deltas: (N, 4) predicted object-edge offsets (x1, y1, x2, y2) in crop-window sides.
    """

    p_category: np.ndarray
    p_colour: np.ndarray
    iou: np.ndarray
    deltas: np.ndarray

    @staticmethod
    def empty(n_categories: int, n_colours: int) -> CropOutputs:
        return CropOutputs(
            np.zeros((0, n_categories), np.float32),
            np.zeros((0, n_colours), np.float32),
            np.zeros(0, np.float32),
            np.zeros((0, 4), np.float32),
        )

    def take(self, index: list[int] | np.ndarray) -> CropOutputs:
        """The rows ``index``."""
        return CropOutputs(self.p_category[index], self.p_colour[index], self.iou[index], self.deltas[index])

    @staticmethod
    def stack(parts: list[CropOutputs]) -> CropOutputs:
        return CropOutputs(
            *(
                np.concatenate([getattr(p, f) for p in parts])
                for f in ("p_category", "p_colour", "iou", "deltas")
            )
        )


def regression_targets(
    box: tuple[float, float, float, float], target: tuple[float, float, float, float], context: float
) -> np.ndarray:
    """Offsets of ``target``'s edges from ``box``'s, in units of ``box``'s crop-window side, (4,)."""
    left, _, right, _ = crop_window(box, context)
    side = float(right - left)
    return (np.asarray(target, np.float32) - np.asarray(box, np.float32)) / side


def apply_deltas(
    box: tuple[float, float, float, float], deltas: np.ndarray, context: float
) -> tuple[float, ...]:
    """The box that ``deltas`` (from :func:`regression_targets`' units) describe, pixels."""
    left, _, right, _ = crop_window(box, context)
    refined = np.asarray(box, np.float64) + np.asarray(deltas, np.float64) * float(right - left)
    x1, x2 = sorted((refined[0], refined[2]))
    y1, y2 = sorted((refined[1], refined[3]))
    return (float(x1), float(y1), float(max(x2, x1 + 1.0)), float(max(y2, y1 + 1.0)))


@dataclass
class LoadedModel:
    """A crop model ready for inference, with the class names its outputs mean."""

    net: CropNet
    categories: tuple[str, ...]  # scene categories, then BACKGROUND
    colours: tuple[str, ...]
    metadata: dict

    @torch.inference_mode()
    def predict(self, crops: np.ndarray) -> CropOutputs:
        """Model outputs for (N, S, S, 3) uint8 crops."""
        if len(crops) == 0:
            return CropOutputs.empty(len(self.categories), len(self.colours))
        category, colour, iou, deltas = self.net(to_input(crops))
        return CropOutputs(
            p_category=torch.softmax(category, 1).numpy(),
            p_colour=torch.softmax(colour, 1).numpy(),
            iou=torch.sigmoid(iou).numpy(),
            deltas=deltas.numpy(),
        )


def save_model(
    net: CropNet, categories: tuple[str, ...], colours: tuple[str, ...], path: Path, metadata: dict
) -> None:
    """Write weights and metadata atomically (temp file in the same folder, then ``os.replace``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "categories": list(categories),
        "colours": list(colours),
        "crop_size": CROP_SIZE,
        "channels": list(CHANNELS),
        "metadata": metadata,
    }
    handle, temp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(handle)
    try:
        torch.save(payload, temp)
        os.replace(temp, path)
    finally:
        if os.path.exists(temp):
            os.unlink(temp)


def _fold_batchnorm(net: CropNet) -> None:
    """Fold each eval-mode BatchNorm into the conv before it (same outputs, fewer ops per call)."""
    layers = list(net.features)
    for i, layer in enumerate(layers):
        if isinstance(layer, nn.BatchNorm2d):
            conv = layers[i - 1]
            assert isinstance(conv, nn.Conv2d)
            scale = layer.weight / torch.sqrt(layer.running_var + layer.eps)
            conv.weight.data *= scale[:, None, None, None]
            bias = conv.bias if conv.bias is not None else torch.zeros_like(layer.running_mean)
            conv.bias = nn.Parameter((bias - layer.running_mean) * scale + layer.bias)
            layers[i] = nn.Identity()
    net.features = nn.Sequential(*layers)


def load_model(path: Path) -> LoadedModel:
    """Load shipped or trained weights for inference (BatchNorm folded, eval mode).

    Raises:
        ModelNotFoundError: the file is missing or is not a crop-model file of this version.
    """
    if not Path(path).is_file():
        raise ModelNotFoundError(
            f"lite crop-model weights not found at {path}: "
            f"train them with 'sgnav models train-lite --out {path}'"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if payload.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"format_version {payload.get('format_version')!r} != {FORMAT_VERSION}")
        categories, colours = tuple(payload["categories"]), tuple(payload["colours"])
        net = CropNet(len(categories), len(colours), tuple(payload["channels"]))
        net.load_state_dict(payload["state_dict"])
    except Exception as error:  # any unreadable or foreign file: one clear message
        raise ModelNotFoundError(
            f"{path} is not a lite crop-model file ({error}); "
            f"retrain with 'sgnav models train-lite --out {path}'"
        ) from None
    net.eval()
    _fold_batchnorm(net)
    return LoadedModel(
        net=net, categories=categories, colours=colours, metadata=dict(payload.get("metadata", {}))
    )
