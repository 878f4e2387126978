"""Reproducible training of the lite instance detector on simulator renders (``sgnav models train-detector``).

The scenes are the crop model's (:mod:`.train`): Layout A only, training-range seeds, ``paper``
and ``randomised`` placements, every distractor set, camera poses on approaches and anywhere on
the water. Half the views are rendered at the onboard camera's 640x480 and resized, as a
deployed vehicle's frames are; half at 320x240 directly, as SGNav's training frames are.

Targets come from the renderer's per-object truth (each object's visible pixel box, from the
instance id mask), CenterNet style: a Gaussian peak at every box centre on the stride-4 grid,
the box's log size and the centre's sub-cell offset there. Objects mostly hidden give no target
and no penalty around their centre. Every batch is randomised (exposure, contrast, saturation,
white balance, haze towards a random sky colour, blur, sensor noise, JPEG, mirror) so that the
network learns shapes and edges rather than the renderer's exact colours.

Runtime modules never import this one.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from pydantic import Field, field_validator

from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS, LiteConfig
from grounding_service.lite.detector import DETECTOR_SIZE, STRIDE, resize_for_detector
from services import geometry
from training.lite.train import TrainingScenes, render_views, train_and_save

#: Objects less visible than this (occlusion, image edge) are neither targets nor penalised.
MIN_VISIBLE_FRACTION = 0.35
#: Boxes with a shorter side (detector pixels) are too small to learn from; treated as hidden.
MIN_SIDE_PX = 2.0
#: Gaussian spread of a peak: this fraction of the box side, in cells, at least MIN_SIGMA_CELLS.
SIGMA_FRACTION = 1.0 / 6.0
MIN_SIGMA_CELLS = 0.5
#: Focal-loss exponents (CenterNet): hard positives, and down-weighting of negatives near a peak.
FOCAL_ALPHA = 2.0
FOCAL_BETA = 4.0
#: Loss weights of the size (log pixels) and offset (cells) terms.
SIZE_WEIGHT = 1.0
OFFSET_WEIGHT = 1.0
#: Validation: a truth box is found when a detector box has this IoU with it.
MATCH_IOU = 0.5
#: Share of batch frames re-encoded as JPEG, and the quality range.
JPEG_SHARE = 0.3
JPEG_QUALITY = (25, 90)


class TrainDetectorConfig(TrainingScenes):
    """Settings of one detector training run (and the scenes of ``TrainingScenes``); same config ->
    same weights.

    Attributes:
        frames: Rendered training frames (validation adds ``val_fraction`` of this on other scenes).
        out: Weights file written (atomically) at the end.
        epochs: Passes over the training frames.
        batch_size: Frames per optimiser step.
        learning_rate: AdamW peak learning rate (one-cycle schedule).
        weight_decay: AdamW weight decay.
        val_fraction: Validation frames as a fraction of ``frames``.
        threads: torch intra-op threads.
        fov_range_deg: Scale randomisation: the 320x240 half of the frames is rendered at
            ``fov_steps`` horizontal fields of view evenly spread over this range (degrees), so
            objects appear at other pixel sizes than the onboard camera's; None or ``()``: all at its
            80 deg. Measured on validation renders (docs/grounding/detector-fov/): recall at a 55 and
            a 115 deg camera 52 / 39 % without, 81 / 63 % with; at 80 deg 82.6 against 82.7 %.
        fov_steps: How many fields of view ``fov_range_deg`` is split into.
    """

    frames: int = Field(2400, ge=2)
    out: Path = DEFAULT_DETECTOR_WEIGHTS
    epochs: int = Field(16, ge=1, le=500)
    batch_size: int = Field(16, ge=1, le=512)
    learning_rate: float = Field(4e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(1e-4, ge=0.0, le=1.0)
    val_fraction: float = Field(0.15, gt=0.0, le=1.0)
    threads: int = Field(1, ge=1, le=64)
    fov_range_deg: tuple[float, float] | tuple[()] | None = (55.0, 115.0)
    fov_steps: int = Field(4, ge=2, le=32)

    @field_validator("fov_range_deg")
    @classmethod
    def _ordered_fov(cls, fov: tuple[float, ...] | None) -> tuple[float, float] | None:
        if not fov:
            return None
        if not 10.0 < fov[0] < fov[1] < 170.0:
            raise ValueError(f"fov_range_deg {fov}: give (low, high) degrees with 10 < low < high < 170")
        return fov


def scaled_labels(labels, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of a frame's labels in detector pixels (K x 4) and whether each is a target (K,)."""
    sx, sy = DETECTOR_SIZE[0] / width, DETECTOR_SIZE[1] / height
    boxes = np.asarray([label.box for label in labels], np.float32).reshape(-1, 4) * [sx, sy, sx, sy]
    sides = np.minimum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    visible = np.asarray([label.visible_fraction for label in labels], np.float32)
    return boxes, (visible >= MIN_VISIBLE_FRACTION) & (sides >= MIN_SIDE_PX)


def targets(boxes: np.ndarray, learnable: np.ndarray) -> np.ndarray:
    """Training maps of one frame, (6, h, w) float32 on the stride-4 grid.

    Channels: heatmap target in [0, 1] (1 exactly at centre cells), log w, log h, offset x,
    offset y (meaningful at centre cells), and the heatmap loss weight (0 around hidden objects).
    Where two objects share a centre cell, the larger one keeps it.
    """
    columns, rows = DETECTOR_SIZE[0] // STRIDE, DETECTOR_SIZE[1] // STRIDE
    maps = np.zeros((6, rows, columns), np.float32)
    maps[5] = 1.0
    ys, xs = np.mgrid[0:rows, 0:columns].astype(np.float32)
    order = np.argsort([-(b[2] - b[0]) * (b[3] - b[1]) for b in boxes], kind="stable")
    owner_area = np.zeros((rows, columns), np.float32)
    for k in order:
        x1, y1, x2, y2 = boxes[k]
        w, h = x2 - x1, y2 - y1
        cx, cy = (x1 + x2) / 2 / STRIDE, (y1 + y2) / 2 / STRIDE
        col, row = min(int(cx), columns - 1), min(int(cy), rows - 1)
        if not learnable[k]:
            maps[5, max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2] = 0.0
            continue
        sigma_x = max(MIN_SIGMA_CELLS, w / STRIDE * SIGMA_FRACTION)
        sigma_y = max(MIN_SIGMA_CELLS, h / STRIDE * SIGMA_FRACTION)
        peak = np.exp(-(((xs - col) ** 2) / (2 * sigma_x**2) + ((ys - row) ** 2) / (2 * sigma_y**2)))
        maps[0] = np.maximum(maps[0], peak)
        if owner_area[row, col] < w * h:
            owner_area[row, col] = w * h
            maps[1:5, row, col] = (math.log(max(w, 1.0)), math.log(max(h, 1.0)), cx - col, cy - row)
    return maps


def render_frames(n_frames: int, split: str, config: TrainDetectorConfig, progress=None):
    """Render views (alternately 640x480 resized and 320x240 native) with their targets.

    Returns:
        ``(images (N, H, W, 3) uint8, maps (N, 6, h, w) float32, truth [(boxes, learnable)])``.
    """
    from sim_service.camera import CameraConfig

    images, maps, truth = [], [], []
    half = (n_frames + 1) // 2
    native = CameraConfig(width=DETECTOR_SIZE[0], height=DETECTOR_SIZE[1])
    cameras = [(None, half, "full"), (native, n_frames - half, "native")]
    if config.fov_range_deg is not None:
        low, high = config.fov_range_deg
        fovs = np.linspace(low, high, config.fov_steps)
        counts = np.diff(np.linspace(0, n_frames - half, config.fov_steps + 1).round().astype(int))
        cameras = cameras[:1] + [
            (native.model_copy(update={"hfov_deg": float(fov)}), int(count), f"native-fov{fov:.0f}")
            for fov, count in zip(fovs, counts, strict=True)
        ]
    for camera, count, name in cameras:
        for image, labels, _ in render_views(count, f"{split}-{name}", config, camera):
            height, width = image.shape[:2]
            boxes, learnable = scaled_labels(labels, width, height)
            images.append(resize_for_detector(image))
            maps.append(targets(boxes, learnable))
            truth.append((boxes, learnable))
            if progress is not None:
                progress[0].advance(progress[1])
    return np.stack(images), np.stack(maps), truth


def _jpeg(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Re-encode a share of (N, H, W, 3) uint8 frames as JPEG at random qualities."""
    out = images.copy()
    for i in np.flatnonzero(rng.uniform(size=len(images)) < JPEG_SHARE):
        quality = int(rng.integers(JPEG_QUALITY[0], JPEG_QUALITY[1] + 1))
        ok, data = cv2.imencode(
            ".jpg", cv2.cvtColor(out[i], cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        if ok:
            out[i] = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return out


def augment(x, maps, generator):
    """Photometric randomisation and mirroring of a (N, 3, H, W) batch in [0, 1] and its targets.

    Exposure, contrast, saturation, white balance and haze are all affine in the colour, so they
    are composed into one 3x3 matrix and offset per frame and applied in one batched product.
    Hue is not rotated (colours are what the crop model reads afterwards), but white balance,
    exposure, haze, blur and noise vary widely.
    """
    import torch
    import torch.nn.functional as F

    n, _, height, width = x.shape

    def uniform(low: float, high: float, *shape: int):
        return torch.rand((n, *shape), generator=generator) * (high - low) + low

    gain, contrast, saturation = uniform(0.5, 1.5), uniform(0.6, 1.4), uniform(0.4, 1.4)
    balance = uniform(0.85, 1.15, 3)
    haze = uniform(0.0, 0.45) * (torch.rand(n, generator=generator) < 0.4)
    sky = uniform(0.55, 0.95, 3)
    # x -> gain x; contrast about the frame mean; saturation about each pixel's grey; balance; haze.
    grey = torch.full((3, 3), 1.0 / 3.0)
    mix = saturation[:, None, None] * torch.eye(3) + (1 - saturation)[:, None, None] * grey
    matrix = ((1 - haze) * contrast * gain)[:, None, None] * balance[:, :, None] * mix
    frame_mean = x.mean(dim=(1, 2, 3))
    offset = ((1 - haze) * (1 - contrast) * gain * frame_mean)[:, None] * balance + haze[:, None] * sky
    x = torch.bmm(matrix, x.reshape(n, 3, -1)).reshape(n, 3, height, width) + offset[:, :, None, None]
    blurred = torch.rand(n, generator=generator) < 0.3
    if blurred.any():
        low = F.interpolate(x[blurred], size=(height // 2, width // 2), mode="area")
        x[blurred] = F.interpolate(low, size=(height, width), mode="bilinear", align_corners=False)
    noisy = torch.rand(n, generator=generator) < 0.5
    if noisy.any():
        spread = uniform(0.0, 0.05)[noisy]
        x[noisy] += torch.randn(x[noisy].shape, generator=generator) * spread[:, None, None, None]
    flip = torch.rand(n, generator=generator) < 0.5
    if flip.any():
        x[flip] = x[flip].flip(-1)
        mirrored = maps[flip].flip(-1)
        centres = mirrored[:, 0] == 1.0
        mirrored[:, 3] = torch.where(centres, 1.0 - mirrored[:, 3], mirrored[:, 3])
        maps = maps.clone()
        maps[flip] = mirrored
    return x.clamp(0.0, 1.0), maps


def loss_terms(outputs, maps):
    """(heatmap focal loss, size L1, offset L1) of a batch; the caller weights and sums them."""
    import torch
    import torch.nn.functional as F

    logits, target, weight = outputs[:, 0], maps[:, 0], maps[:, 5]
    probability = torch.sigmoid(logits)
    centres = target == 1.0
    positives = centres.sum().clamp(min=1.0)
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)
    positive_loss = ((1 - probability) ** FOCAL_ALPHA * log_p)[centres].sum()
    negative_loss = (weight * (1 - target) ** FOCAL_BETA * probability**FOCAL_ALPHA * log_not_p)[
        ~centres
    ].sum()
    heat = -(positive_loss + negative_loss) / positives
    mask = centres[:, None].expand(-1, 2, -1, -1)
    size = F.l1_loss(outputs[:, 1:3][mask], maps[:, 1:3][mask], reduction="sum") / positives
    offset = F.l1_loss(outputs[:, 3:5][mask], maps[:, 3:5][mask], reduction="sum") / positives
    return heat, size, offset


def fit(images: np.ndarray, maps: np.ndarray, config: TrainDetectorConfig, progress=None):
    """Train a fresh :class:`~grounding_service.lite.detector.DetectorNet`; returns it in eval mode."""
    import torch

    from grounding_service.lite.detector import DetectorNet

    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    net = DetectorNet()
    target_maps = torch.from_numpy(maps)
    steps_per_epoch = math.ceil(len(images) / config.batch_size)
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=config.learning_rate, total_steps=config.epochs * steps_per_epoch, pct_start=0.15
    )
    net.train()
    for _ in range(config.epochs):
        order = torch.randperm(len(images), generator=generator).numpy()
        for start in range(0, len(images), config.batch_size):
            index = order[start : start + config.batch_size]
            batch = torch.from_numpy(_jpeg(images[index], rng)).permute(0, 3, 1, 2).float() / 255.0
            x, batch_maps = augment(batch, target_maps[index], generator)
            heat, size, offset = loss_terms(net(x * 2.0 - 1.0), batch_maps)
            loss = heat + SIZE_WEIGHT * size + OFFSET_WEIGHT * offset
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
        if progress is not None:
            progress[0].advance(progress[1])
    return net.eval()


def evaluate(net, images: np.ndarray, truth, settings: LiteConfig | None = None) -> dict:
    """Recall and precision of the detector's boxes on held-out frames, beside the colour proposals'.

    A target object (visible, large enough) is found when a box has IoU >= MATCH_IOU with it; a
    detector box is correct when it matches any object with a box (hidden ones included).
    """
    import torch

    from grounding_service.lite.detector import decode, to_input
    from grounding_service.lite.proposals import propose

    settings = settings or LiteConfig()
    found = {"detector": 0, "proposals": 0, "either": 0}
    targets_total, boxes_total, boxes_correct = 0, 0, 0
    with torch.inference_mode():
        for image, (truth_boxes, learnable) in zip(images, truth, strict=True):
            outputs = net(to_input(image[None]))[0]
            detected = [
                box
                for box, _ in decode(
                    outputs, settings.detector.min_score, settings.detector.max_boxes, DETECTOR_SIZE
                )
            ]
            proposed = [p.box for p in propose(image, settings.proposals).proposals]
            for k in np.flatnonzero(learnable):
                truth_box = tuple(float(v) for v in truth_boxes[k])
                hit_d = any(geometry.iou(box, truth_box) >= MATCH_IOU for box in detected)
                hit_p = any(geometry.iou(box, truth_box) >= MATCH_IOU for box in proposed)
                found["detector"] += hit_d
                found["proposals"] += hit_p
                found["either"] += hit_d or hit_p
                targets_total += 1
            for box in detected:
                boxes_total += 1
                boxes_correct += any(
                    geometry.iou(box, tuple(float(v) for v in t)) >= MATCH_IOU for t in truth_boxes
                )
    return {
        "objects": targets_total,
        "recall_detector": found["detector"] / max(targets_total, 1),
        "recall_proposals": found["proposals"] / max(targets_total, 1),
        "recall_either": found["either"] / max(targets_total, 1),
        "detector_boxes": boxes_total,
        "precision_detector": boxes_correct / max(boxes_total, 1),
    }


def report_table(metrics: dict):
    """A rich table of :func:`evaluate`'s metrics."""
    from rich.table import Table

    table = Table(title=f"lite detector: validation (held-out scenes, {metrics['objects']} objects)")
    table.add_column("measure")
    table.add_column("value", justify="right")
    table.add_row(f"recall at IoU >= {MATCH_IOU}: detector", f"{metrics['recall_detector']:.1%}")
    table.add_row("recall: colour proposals", f"{metrics['recall_proposals']:.1%}")
    table.add_row("recall: either", f"{metrics['recall_either']:.1%}")
    table.add_row(
        f"precision: detector ({metrics['detector_boxes']} boxes)", f"{metrics['precision_detector']:.1%}"
    )
    return table


def run(config: TrainDetectorConfig) -> dict:
    """Render, train, validate and save: the whole ``sgnav models train-detector`` command.

    Returns:
        The validation metrics (also stored in the weights file's metadata).
    """
    from grounding_service.lite.detector import save_detector

    def save(net, _train, _val, metrics: dict, metadata: dict) -> None:
        fov = list(config.fov_range_deg) if config.fov_range_deg else None
        metadata = {
            **metadata,
            "fov_range_deg": fov,
            "fov_steps": config.fov_steps if fov else None,
            "parameters": sum(p.numel() for p in net.parameters()),
            **metrics,
        }
        save_detector(net, Path(config.out), metadata)

    return train_and_save(
        config,
        render=lambda n, split, bar: render_frames(n, split, config, bar),
        fit=lambda frames, bar: fit(frames[0], frames[1], config, bar),
        evaluate=lambda net, frames: evaluate(net, frames[0], frames[2]),
        table=report_table,
        save=save,
        counted=lambda frames: f"{len(frames[0])} frames",
    )
