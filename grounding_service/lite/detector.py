"""The lite backend's instance detector: a small CenterNet-style network over the whole frame.

Colour regions merge touching objects of one colour into one proposal; this network, trained on
renders with per-object truth (``sgnav models train-detector``), gives each object its own box.
One pass over the frame resized to :data:`DETECTOR_SIZE`'s width, its aspect kept
(:func:`input_size`), gives, per cell of a stride-4 grid:
  * an objectness heatmap: the likelihood that an object's box centre lies in the cell;
  * the box size there (log width and log height, detector pixels);
  * the centre's offset inside the cell (fractions of a cell).
Boxes are the heatmap's local maxima (3x3) above a score, strongest first. The detector is
class-agnostic: the crop model names each box's category and colour afterwards.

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

from grounding_service.lite.model import fold_batchnorm, load_network
from services.files import atomic_path
from services.geometry import Box

#: (width, height) a 4:3 frame is resized to before detection: the grounding resolution of training.
DETECTOR_SIZE: tuple[int, int] = (320, 240)
#: Output cells are this many detector pixels on a side.
STRIDE = 4
#: The network's coarsest stride: its input sides are multiples of this.
INPUT_MULTIPLE = 16
#: Conv widths at strides 2, 4, 8 and 16.
CHANNELS: tuple[int, int, int, int] = (8, 16, 32, 64)
#: Width of the prediction head.
HEAD = 16
#: Output maps: heatmap logit, log width, log height, x offset, y offset.
OUTPUTS = 5
#: Format version written into the weights file; bump when the layout changes.
FORMAT_VERSION = 1
#: A box centre is a heatmap cell that is the maximum of its 3x3 neighbourhood.
_PEAK_WINDOW = np.ones((3, 3), np.uint8)


class OneDnnConv2d(nn.Conv2d):
    """A Conv2d that always runs oneDNN's kernel (inference only).

    PyTorch sends a one-image convolution with a small input (the 15x20 stride-16 layer) or a 1x1
    kernel on one thread to its generic im2col path, which on these layers takes about twice as
    long; the result differs only in float32 rounding (another summation order).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.mkldnn_convolution(
            x, self.weight, self.bias, self.padding, self.stride, self.dilation, self.groups
        )


def _conv(inputs: int, outputs: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(inputs, outputs, 3, stride=stride, padding=1), nn.BatchNorm2d(outputs), nn.ReLU()]


class DetectorNet(nn.Module):
    """A four-stage encoder (strides 2-16) and one top-down merge back to stride 4.

    The stride-16 stage sees whole vessels at close range; the merge brings that context to the
    stride-4 grid, where a distant buoy of a few pixels still has a cell of its own.
    """

    def __init__(self, channels: tuple[int, int, int, int] = CHANNELS, head: int = HEAD) -> None:
        super().__init__()
        c2, c4, c8, c16 = channels
        self.stride2 = nn.Sequential(*_conv(3, c2, 2))
        self.stride4 = nn.Sequential(*_conv(c2, c4, 2), *_conv(c4, c4, 1))
        self.stride8 = nn.Sequential(*_conv(c4, c8, 2), *_conv(c8, c8, 1))
        self.stride16 = nn.Sequential(*_conv(c8, c16, 2), *_conv(c16, c16, 1))
        self.lateral16 = nn.Conv2d(c16, c8, 1)
        self.merge8 = nn.Sequential(*_conv(c8, c4, 1))
        self.head = nn.Sequential(*_conv(c4, head, 1), nn.Conv2d(head, OUTPUTS, 1))
        # Start the heatmap near the object prior (most cells are empty): stable focal-loss training.
        nn.init.constant_(self.head[-1].bias[:1], -4.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args: x (N, 3, H, W) float in [-1, 1], H and W multiples of 16.

        Returns:
            (N, OUTPUTS, H / STRIDE, W / STRIDE): heatmap logit, log w, log h, offset x, offset y.
        """
        s4 = self.stride4(self.stride2(x))
        s8 = self.stride8(s4)
        s16 = self.stride16(s8)
        m8 = self.merge8(s8 + F.interpolate(self.lateral16(s16), size=s8.shape[-2:], mode="nearest"))
        return self.head(s4 + F.interpolate(m8, size=s4.shape[-2:], mode="nearest"))


def to_input(images: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) uint8 frames at an :func:`input_size` -> (N, 3, H, W) float32 in [-1, 1]."""
    tensor = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
    return tensor.mul_(2.0 / 255.0).sub_(1.0)


def input_size(width: int, height: int) -> tuple[int, int]:
    """(width, height) the detector reads a frame of this size at: the frame's aspect kept, its
    width scaled to DETECTOR_SIZE's, sides rounded to INPUT_MULTIPLE (so DETECTOR_SIZE for 4:3).

    The network is convolutional, so any such size runs. Training frames all come from one
    horizontal field of view, so scaling by width keeps objects at the pixel size training showed
    them for any camera with a similar one; squeezing a wide or portrait frame into 4:3 instead
    flattens or thins every object (validation renders, portrait 480x640, paper scenes: Task 3 start
    views 19 % squeezed against 81 % by width; by pixel count, aspect kept, 16 %).
    """
    scale = DETECTOR_SIZE[0] / width

    def side(pixels: int) -> int:
        return max(INPUT_MULTIPLE, round(pixels * scale / INPUT_MULTIPLE) * INPUT_MULTIPLE)

    return side(width), side(height)


def resize_for_detector(image: np.ndarray) -> np.ndarray:
    """An RGB frame of any size at its :func:`input_size` (area averaging when shrinking)."""
    height, width = image.shape[:2]
    size = input_size(width, height)
    if (width, height) == size:
        return image
    shrink = width > size[0] or height > size[1]
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def decode(
    outputs: torch.Tensor,
    min_score: float,
    max_boxes: int,
    frame_size: tuple[int, int],
    read_size: tuple[int, int] = DETECTOR_SIZE,
) -> list[tuple[Box, float]]:
    """Boxes of one frame from the network's raw output.

    Args:
        outputs: (OUTPUTS, h, w) raw maps of one frame.
        min_score: heatmap peaks below this are no object.
        max_boxes: at most this many boxes, strongest first.
        frame_size: (width, height) of the frame the boxes are returned in (pixels).
        read_size: (width, height) the network read the frame at (its :func:`input_size`).

    Returns:
        ``[(box, score)]``, boxes in frame pixels, clipped to the frame.
    """
    heat = torch.sigmoid(outputs[0])
    # A 3x3 dilation is the 3x3 max filter (borders count as -inf, as max_pool2d's padding does):
    # the same peaks as a max_pool2d, at a fraction of its cost on one small map.
    heat_map = np.ascontiguousarray(heat.numpy())
    local_max = cv2.dilate(heat_map, _PEAK_WINDOW, borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
    peaks = heat_map == local_max
    scores = torch.from_numpy(np.where(peaks & (heat_map >= min_score), heat_map, np.float32(0.0)).ravel())
    count = min(int(max_boxes), int(torch.count_nonzero(scores)))
    if count == 0:
        return []
    best = torch.topk(scores, count)
    top = best.indices.numpy()
    columns = outputs.shape[-1]
    rows_, cols_ = top // columns, top % columns
    maps = outputs[1:].numpy()[:, rows_, cols_].astype(np.float64)
    sx, sy = frame_size[0] / read_size[0], frame_size[1] / read_size[1]
    cx = (cols_ + maps[2]) * STRIDE * sx
    cy = (rows_ + maps[3]) * STRIDE * sy
    w, h = np.exp(maps[0]) * sx, np.exp(maps[1]) * sy
    # fmax / fmin: clipped to the frame; a NaN edge takes the frame's edge.
    x1, y1 = np.fmax(0.0, cx - w / 2), np.fmax(0.0, cy - h / 2)
    x2, y2 = np.fmin(float(frame_size[0]), cx + w / 2), np.fmin(float(frame_size[1]), cy + h / 2)
    found = (x2 > x1) & (y2 > y1)
    corners = np.stack([x1, y1, x2, y2], 1)[found].tolist()
    scores_found = best.values.numpy()[found].tolist()
    return [(tuple(box), score) for box, score in zip(corners, scores_found, strict=True)]


@dataclass
class LoadedDetector:
    """A detector ready for inference."""

    net: DetectorNet
    metadata: dict

    @torch.inference_mode()
    def boxes(
        self, image: np.ndarray, min_score: float, max_boxes: int, reduced: np.ndarray | None = None
    ) -> list[tuple[Box, float]]:
        """Object boxes of an HxWx3 uint8 RGB frame, in its pixels, strongest first.

        ``reduced``: the frame already shrunk by area averaging (the proposals' frame). When it is
        the detector's input size it is the detector's input as it stands: one resize instead of two.
        """
        height, width = image.shape[:2]
        size = input_size(width, height)
        at_size = reduced is not None and reduced.shape[1::-1] == size
        resized = reduced if at_size else resize_for_detector(image)
        batch = to_input(resized[None]).contiguous(memory_format=torch.channels_last)
        outputs = self.net(batch)[0].contiguous()
        return decode(outputs, min_score, max_boxes, (width, height), size)


def save_detector(net: DetectorNet, path: Path, metadata: dict) -> None:
    """Write weights and metadata atomically (temp file in the same folder, then ``os.replace``)."""
    payload = {
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "channels": list(CHANNELS),
        "head": HEAD,
        "input_size": list(DETECTOR_SIZE),
        "stride": STRIDE,
        "metadata": metadata,
    }
    with atomic_path(path) as temp:
        torch.save(payload, temp)


def load_detector(path: Path) -> LoadedDetector:
    """Load trained detector weights for inference (BatchNorm folded, eval mode).

    Raises:
        ModelNotFoundError: the file is missing or is not a detector file of this version.
    """

    def build(payload: dict) -> DetectorNet:
        if tuple(payload.get("input_size", ())) != DETECTOR_SIZE or payload.get("stride") != STRIDE:
            raise ValueError(f"input size / stride {payload.get('input_size')} / {payload.get('stride')}")
        return DetectorNet(tuple(payload["channels"]), int(payload["head"]))

    net, payload = load_network(
        path,
        "detector",
        "sgnav models train-detector",
        FORMAT_VERSION,
        build,
        hint=", or set lite.detector.enabled to false",
    )
    for name in ("stride2", "stride4", "stride8", "stride16", "merge8", "head"):
        setattr(net, name, fold_batchnorm(getattr(net, name)))
    # Channels-last convolutions of these narrow layers run about 30 % faster on one CPU core.
    net = net.to(memory_format=torch.channels_last)
    if torch.backends.mkldnn.is_available():
        for module in net.modules():
            if isinstance(module, nn.Conv2d):
                module.__class__ = OneDnnConv2d  # same parameters; only the kernel choice differs
    return LoadedDetector(net=net, metadata=dict(payload.get("metadata", {})))
