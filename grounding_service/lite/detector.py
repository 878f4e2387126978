"""The lite backend's instance detector: a small single-stage, anchor-free (CenterNet-style) CNN.

The frame is shrunk (``input_scale``, the longer side capped at ``max_input_side``) and passed once
through a light backbone (stride-2 conv stages to 1/16; the 1/16 map upsampled and fused into the
1/8 map, that into the 1/4 map: a small feature pyramid top-down). At every cell of the 1/4 map
(4 input pixels, 8 frame pixels at the default half size) the heads predict:

  * ``objectness``: a logit of "the centre of an object lies in this cell" (class-agnostic: buoys,
    markers and vessels; water, sky, waves, clouds, glare, shore and quays are background). Trained
    as a Gaussian centre heatmap (focal loss), so two overlapping objects of one colour have two
    peaks, one per centre, where a colour region would have merged them;
  * ``offset``: where in the cell the centre lies (two logits, sigmoid: fraction of the cell);
  * ``size``: the box width and height as ``log(side / STRIDE)`` in detector-input pixels.

Peaks of the objectness map (3x3 local maxima above a threshold) are the instances; each gives one
box in full-resolution pixels. Category and colour come per instance from the crop model
(:mod:`.model`), which also refines each box at full resolution.

Weights are a plain dict of tensors plus metadata, loadable with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from services.errors import ModelNotFoundError
from services.files import atomic_path

#: Output stride of the heads, in detector-input pixels.
STRIDE = 4
#: Widths of the stride-2, stride-4, stride-8 and stride-16 stages.
CHANNELS = (8, 16, 32, 48)
#: Head outputs per cell: objectness, offset x, offset y, log width, log height.
OUTPUTS = 5
#: Format version written into the weights file; bump when the layout changes.
FORMAT_VERSION = 2
#: Largest ``log(side / STRIDE)`` the size head may give (a box of e^4.6 x 4 ~ 400 input pixels).
MAX_LOG_SIZE = 4.6


def _conv(inputs: int, outputs: int, stride: int = 1, kernel: int = 3) -> list[nn.Module]:
    return [
        nn.Conv2d(inputs, outputs, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(outputs),
        nn.ReLU(inplace=True),
    ]


class DetectorNet(nn.Module):
    """Backbone to 1/16, fused top-down into 1/8 and 1/4, heads at 1/4 (see the module doc)."""

    def __init__(self, channels: tuple[int, int, int, int] = CHANNELS):
        super().__init__()
        c2, c4, c8, c16 = channels
        self.stem = nn.Sequential(*_conv(3, c2, 2), *_conv(c2, c4, 2), *_conv(c4, c4))
        self.down8 = nn.Sequential(*_conv(c4, c8, 2), *_conv(c8, c8))
        self.down16 = nn.Sequential(*_conv(c8, c16, 2), *_conv(c16, c16))
        self.fuse = nn.Sequential(*_conv(c8 + c16, c8, 1, 1), *_conv(c8, c8))
        self.fuse4 = nn.Sequential(*_conv(c4 + c8, c4, 1, 1), *_conv(c4, c4))
        self.head = nn.Conv2d(c4, OUTPUTS, 1)
        with torch.no_grad():  # start with a low objectness everywhere (focal-loss practice)
            self.head.bias.zero_()
            self.head.bias[0] = -4.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args: x (N, 3, H, W) float in [-1, 1]. Returns (N, OUTPUTS, ceil(H/4), ceil(W/4)) raw outputs."""
        f4 = self.stem(x)
        f8 = self.down8(f4)
        f16 = self.down16(f8)
        g8 = self.fuse(torch.cat([f8, F.interpolate(f16, size=f8.shape[-2:], mode="nearest")], 1))
        return self.head(
            self.fuse4(torch.cat([f4, F.interpolate(g8, size=f4.shape[-2:], mode="nearest")], 1))
        )


def input_scale(width: int, height: int, scale: float, max_side: int) -> float:
    """The factor a frame is shrunk by: ``scale``, less if the longer side would exceed ``max_side``."""
    return min(scale, max_side / max(width, height))


def shrink(image: np.ndarray, factor: float) -> np.ndarray:
    """HxWx3 uint8 RGB at ``factor`` of its size (area resize), as the detector sees it."""
    height, width = image.shape[:2]
    size = (max(8, int(round(width * factor))), max(8, int(round(height * factor))))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA) if size != (width, height) else image


def to_input(image: np.ndarray, factor: float = 1.0) -> torch.Tensor:
    """HxWx3 uint8 RGB -> (1, 3, h, w) float32 in [-1, 1] at ``factor`` of the frame's size (area resize)."""
    small = shrink(image, factor)
    tensor = torch.from_numpy(np.ascontiguousarray(small)).permute(2, 0, 1)[None].float()
    # NHWC in memory: small convolutions run about twice as fast on the CPU in channels-last.
    return tensor.mul_(2.0 / 255.0).sub_(1.0).contiguous(memory_format=torch.channels_last)


def decode(
    outputs: np.ndarray, factor: float, threshold: float, max_instances: int
) -> tuple[np.ndarray, np.ndarray]:
    """Instances of one frame from the raw head outputs.

    Args:
        outputs: (OUTPUTS, h, w) raw outputs of one frame.
        factor: detector-input size over frame size.
        threshold: smallest peak objectness (probability).
        max_instances: at most this many, the most confident first.

    Returns:
        ``(boxes (K, 4) float64 full-resolution pixels x1 y1 x2 y2, objectness (K,) float32)``.
    """
    logits = outputs[0]
    # 3x3 local maxima of the logit map (same peaks as of the probability map), only where the
    # objectness clears the threshold; the 3x3 maximum is separable (rows, then columns).
    floor = float(np.log(threshold / (1.0 - threshold)))
    rows, cols = np.nonzero(logits >= floor)
    if len(rows) == 0:
        return np.zeros((0, 4)), np.zeros(0, np.float32)
    padded = np.pad(logits, 1, constant_values=-np.inf)
    across = np.maximum(np.maximum(padded[:, :-2], padded[:, 1:-1]), padded[:, 2:])
    neighbours = np.maximum(np.maximum(across[:-2], across[1:-1]), across[2:])
    peak = logits[rows, cols] >= neighbours[rows, cols]
    rows, cols = rows[peak], cols[peak]
    if len(rows) == 0:
        return np.zeros((0, 4)), np.zeros(0, np.float32)
    order = np.argsort(-logits[rows, cols], kind="stable")[:max_instances]
    rows, cols = rows[order], cols[order]
    score = 1.0 / (1.0 + np.exp(-logits[rows, cols]))
    offset_x = 1.0 / (1.0 + np.exp(-outputs[1, rows, cols]))
    offset_y = 1.0 / (1.0 + np.exp(-outputs[2, rows, cols]))
    size_w = np.exp(np.clip(outputs[3, rows, cols], -3.0, MAX_LOG_SIZE)) * STRIDE
    size_h = np.exp(np.clip(outputs[4, rows, cols], -3.0, MAX_LOG_SIZE)) * STRIDE
    cx, cy = (cols + offset_x) * STRIDE, (rows + offset_y) * STRIDE
    boxes = np.stack([cx - size_w / 2, cy - size_h / 2, cx + size_w / 2, cy + size_h / 2], 1) / factor
    return boxes.astype(np.float64), score.astype(np.float32)


@dataclass
class LoadedDetector:
    """A detector ready for inference (BatchNorm folded, eval mode)."""

    net: DetectorNet
    metadata: dict

    @torch.inference_mode()
    def raw(self, image: np.ndarray, factor: float) -> np.ndarray:
        """Raw head outputs (OUTPUTS, h, w) of one HxWx3 uint8 RGB frame at ``factor``."""
        return self.net(to_input(image, factor))[0].numpy()

    def detect(
        self, image: np.ndarray, scale: float, max_side: int, threshold: float, max_instances: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Instance boxes (full-resolution pixels) and objectness of one frame; see :func:`decode`."""
        factor = input_scale(image.shape[1], image.shape[0], scale, max_side)
        return decode(self.raw(image, factor), factor, threshold, max_instances)

    def detect_shrunk(
        self, small: np.ndarray, factor: float, threshold: float, max_instances: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`detect` of a frame already shrunk by ``factor`` (:func:`shrink`)."""
        return decode(self.raw(small, 1.0), factor, threshold, max_instances)


def save_detector(net: DetectorNet, path: Path, metadata: dict) -> None:
    """Write weights and metadata atomically (temp file in the same folder, then ``os.replace``)."""
    payload = {
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "channels": list(CHANNELS),
        "stride": STRIDE,
        "metadata": metadata,
    }
    with atomic_path(path) as temp:
        torch.save(payload, temp)


def fold_batchnorm(module: nn.Module) -> None:
    """Fold every eval-mode BatchNorm of ``module``'s Sequentials into the conv before it (in place)."""
    for child in list(module.children()):
        if isinstance(child, nn.Sequential):
            layers = list(child)
            for i, layer in enumerate(layers):
                if isinstance(layer, nn.BatchNorm2d) and i > 0 and isinstance(layers[i - 1], nn.Conv2d):
                    conv = layers[i - 1]
                    scale = layer.weight / torch.sqrt(layer.running_var + layer.eps)
                    conv.weight.data *= scale[:, None, None, None]
                    bias = conv.bias if conv.bias is not None else torch.zeros_like(layer.running_mean)
                    conv.bias = nn.Parameter((bias - layer.running_mean) * scale + layer.bias)
                    layers[i] = nn.Identity()
            for i, layer in enumerate(layers):
                child[i] = layer
        else:
            fold_batchnorm(child)


def prepare_for_inference(net: DetectorNet) -> DetectorNet:
    """Eval mode, BatchNorm folded, weights in channels-last layout (as :func:`to_input` makes inputs)."""
    net.eval()
    fold_batchnorm(net)
    return net.to(memory_format=torch.channels_last)


def load_detector(path: Path) -> LoadedDetector:
    """Load shipped or trained detector weights for inference.

    Raises:
        ModelNotFoundError: the file is missing or is not a detector file of this version.
    """
    if not Path(path).is_file():
        raise ModelNotFoundError(
            f"lite detector weights not found at {path}: train them with 'sgnav models train-lite'"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if payload.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"format_version {payload.get('format_version')!r} != {FORMAT_VERSION}")
        if payload.get("stride") != STRIDE:
            raise ValueError(f"stride {payload.get('stride')!r} != {STRIDE}")
        net = DetectorNet(tuple(payload["channels"]))
        net.load_state_dict(payload["state_dict"])
    except Exception as error:  # any unreadable or foreign file: one clear message
        raise ModelNotFoundError(
            f"{path} is not a lite detector file ({error}); retrain with 'sgnav models train-lite'"
        ) from None
    return LoadedDetector(net=prepare_for_inference(net), metadata=dict(payload.get("metadata", {})))
