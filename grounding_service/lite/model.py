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

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from grounding_service.lite.crops import CROP_CHANNELS, CROP_SIZE, CropOutputs
from services.errors import ModelNotFoundError
from services.files import atomic_path

#: The non-object label appended after the scene categories.
BACKGROUND = "background"
#: Conv widths of the three stride-2 stages.
CHANNELS = (16, 32, 48)
#: Width of the hidden layer of the heads.
HIDDEN = 48
#: Format version written into the weights file; bump when the layout changes.
FORMAT_VERSION = 5


class CropNet(nn.Module):
    """Three conv-BN-ReLU stages at stride 2 (24 -> 12 -> 6 -> 3), then a small MLP on the 3x3 map.

    The map is flattened, not pooled: where things are in the window (box edges, the object
    against its box) is what the IoU and regression heads need.
    """

    def __init__(self, n_categories: int, n_colours: int, channels: tuple[int, int, int] = CHANNELS):
        super().__init__()
        layers: list[nn.Module] = []
        previous = CROP_CHANNELS
        for width in channels:
            layers += [nn.Conv2d(previous, width, 3, stride=2, padding=1), nn.BatchNorm2d(width), nn.ReLU()]
            previous = width
        side = CROP_SIZE // 2 ** len(channels)
        self.features = nn.Sequential(*layers, nn.Flatten())
        self.n_categories, self.n_colours = n_categories, n_colours
        self.head = nn.Sequential(
            nn.Linear(previous * side * side, HIDDEN),
            nn.ReLU(),
            nn.Linear(HIDDEN, n_categories + n_colours + 1 + 4),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Args: x (N, CROP_CHANNELS, S, S) float in [-1, 1].

        Returns:
            (category logits (N, C), colour logits (N, K), IoU logit (N,), box deltas (N, 4)).
        """
        out = self.head(self.features(x))
        k, c = self.n_categories, self.n_colours
        return out[:, :k], out[:, k : k + c], out[:, k + c], out[:, k + c + 1 :]


def to_input(crops: np.ndarray) -> torch.Tensor:
    """(N, S, S, CROP_CHANNELS) uint8 crops -> (N, CROP_CHANNELS, S, S) float32 in [-1, 1]."""
    tensor = torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float()
    return tensor.mul_(2.0 / 255.0).sub_(1.0)


@dataclass
class LoadedModel:
    """A crop model ready for inference, with the class names its outputs mean."""

    net: CropNet
    categories: tuple[str, ...]  # scene categories, then BACKGROUND
    colours: tuple[str, ...]
    metadata: dict

    @torch.inference_mode()
    def predict(self, crops: np.ndarray) -> CropOutputs:
        """Model outputs for (N, S, S, CROP_CHANNELS) uint8 crops."""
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
    payload = {
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "categories": list(categories),
        "colours": list(colours),
        "crop_size": CROP_SIZE,
        "channels": list(CHANNELS),
        "metadata": metadata,
    }
    with atomic_path(path) as temp:
        torch.save(payload, temp)


def fold_batchnorm(sequence: nn.Sequential) -> nn.Sequential:
    """The same layers for inference: each eval-mode BatchNorm folded into the conv before it and
    dropped, each ReLU in place (same outputs, fewer ops and allocations per call)."""
    layers: list[nn.Module] = []
    for layer in sequence:
        if isinstance(layer, nn.BatchNorm2d):
            conv = layers[-1]
            assert isinstance(conv, nn.Conv2d)
            scale = layer.weight / torch.sqrt(layer.running_var + layer.eps)
            conv.weight.data *= scale[:, None, None, None]
            bias = conv.bias if conv.bias is not None else torch.zeros_like(layer.running_mean)
            conv.bias = nn.Parameter((bias - layer.running_mean) * scale + layer.bias)
        elif isinstance(layer, nn.ReLU):
            layers.append(nn.ReLU(inplace=True))
        else:
            layers.append(layer)
    return nn.Sequential(*layers)


def load_network(
    path: Path,
    what: str,
    command: str,
    format_version: int,
    build: Callable[[dict], nn.Module],
    hint: str = "",
) -> tuple[nn.Module, dict]:
    """Read a lite network file: check its format, ``build(payload)`` its net (raising ValueError
    on a foreign layout) and load its weights; the net comes back in eval mode with the payload.

    Raises:
        ModelNotFoundError: the file is missing or is not a ``what`` file of ``format_version``,
            naming the ``command`` that makes one (``hint`` adds another way out).
    """
    if not Path(path).is_file():
        raise ModelNotFoundError(
            f"lite {what} weights not found at {path}: train them with '{command} --out {path}'{hint}"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if payload.get("format_version") != format_version:
            raise ValueError(f"format_version {payload.get('format_version')!r} != {format_version}")
        net = build(payload)
        net.load_state_dict(payload["state_dict"])
    except Exception as error:  # any unreadable or foreign file: one clear message
        raise ModelNotFoundError(
            f"{path} is not a lite {what} file ({error}); retrain with '{command} --out {path}'"
        ) from None
    return net.eval(), payload


def load_model(path: Path) -> LoadedModel:
    """Load shipped or trained weights for inference (BatchNorm folded, eval mode).

    Raises:
        ModelNotFoundError: the file is missing or is not a crop-model file of this version.
    """

    def build(payload: dict) -> CropNet:
        if payload.get("crop_size") != CROP_SIZE:
            raise ValueError(f"crop_size {payload.get('crop_size')!r} != {CROP_SIZE}")
        return CropNet(len(payload["categories"]), len(payload["colours"]), tuple(payload["channels"]))

    net, payload = load_network(path, "crop-model", "sgnav models train-lite", FORMAT_VERSION, build)
    net.features = fold_batchnorm(net.features)
    return LoadedModel(
        net=net,
        categories=tuple(payload["categories"]),
        colours=tuple(payload["colours"]),
        metadata=dict(payload.get("metadata", {})),
    )
