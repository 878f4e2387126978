"""Reproducible training of the lite models on simulator renders (``sgnav models train-lite``).

Stages (each seeded; the same config gives the same weights, resumed or not):

1. render: clean-split scenes (:mod:`.scenes`: Layout A, no Exp-3 distractors, training seeds
   below the evaluation seeds, both protocols), viewed from several poses and times, each frame
   domain-randomised (:mod:`.augment`) with instance truth from the id mask (:mod:`.frames`);
2. detector: the CenterNet-style instance detector on random windows of the frames
   (:mod:`.detector_train`), validated by recall and false alarms on held-out scenes;
3. crops: the crop model on crops of the detector's own boxes, jittered truth boxes, merged pairs
   and background (:mod:`.dataset`), validated on held-out scenes.

Work in progress lives in ``work_dir`` (the rendered frames and a checkpoint after every epoch of
each model); ``resume`` carries on from there after an interruption. Photographs are never read.

This is the only lite module that imports the simulator; the runtime backend never does.
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS, DEFAULT_WEIGHTS, LiteConfig
from grounding_service.vocabulary import CATEGORIES, COLOUR_CLASSES

#: Weight of the box-regression loss (offsets are small numbers: window sides).
REGRESSION_WEIGHT = 5.0
#: Detector peaks kept when cutting training crops of its boxes (lower than at run time: hard negatives).
CROP_MIN_OBJECTNESS = 0.06
#: Validation: an object counts when its shorter side reaches this (pixels) and this much of it is visible.
VAL_MIN_SIDE_PX, VAL_MIN_VISIBLE = 4.0, 0.5
#: Default folder of work in progress.
DEFAULT_WORK_DIR = Path(tempfile.gettempdir()) / "sgnav-train-lite"


class TrainLiteConfig(BaseModel):
    """Settings of one training run.

    Attributes:
        frames: Rendered training frames (validation adds ``val_fraction`` of this on other scenes).
        seed: Seeds scene choice, camera poses, randomisation, crop sampling, initialisation and batching.
        out: Crop-model weights file written (atomically) at the end.
        detector_out: Detector weights file written (atomically) at the end.
        views_per_scene: Camera poses rendered per scene.
        epochs: Passes over the training crops (crop model).
        detector_epochs: Passes over the training frames (detector).
        batch_size: Crops per optimiser step.
        detector_batch_size: Frame windows per optimiser step.
        learning_rate: AdamW peak learning rate (one-cycle schedule), both models.
        weight_decay: AdamW weight decay.
        val_fraction: Validation frames as a fraction of ``frames``.
        threads: torch intra-op threads (the machine is shared: keep it small).
        work_dir: Folder for the rendered frames and per-epoch checkpoints.
        resume: Carry on from the checkpoints in ``work_dir`` (of the same settings).
    """

    model_config = ConfigDict(extra="forbid")

    frames: int = Field(3600, ge=3)
    seed: int = Field(0, ge=0)
    out: Path = DEFAULT_WEIGHTS
    detector_out: Path = DEFAULT_DETECTOR_WEIGHTS
    views_per_scene: int = Field(4, ge=1, le=100)
    epochs: int = Field(10, ge=1, le=500)
    detector_epochs: int = Field(16, ge=1, le=500)
    batch_size: int = Field(256, ge=8, le=8192)
    detector_batch_size: int = Field(24, ge=1, le=1024)
    learning_rate: float = Field(3e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(1e-4, ge=0.0, le=1.0)
    val_fraction: float = Field(0.15, gt=0.0, le=1.0)
    threads: int = Field(1, ge=1, le=64)
    work_dir: Path = DEFAULT_WORK_DIR
    resume: bool = False

    def fingerprint(self, stage: str = "crops") -> str:
        """Hash of the settings that change a stage's result: "frames", "detector" or "crops" (each
        stage also depends on the ones before it; paths, threads and resume never count)."""
        keys = {
            "frames": ("frames", "seed", "views_per_scene", "val_fraction"),
            "detector": ("detector_epochs", "detector_batch_size", "learning_rate", "weight_decay"),
            "crops": ("epochs", "batch_size"),
        }
        stages = list(keys)[: list(keys).index(stage) + 1]
        fields = {k: getattr(self, k) for s in stages for k in keys[s]}
        return hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode()).hexdigest()[:12]


def model_classes() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(category names with background last, colour names) the crop model is trained on."""
    from grounding_service.lite.model import BACKGROUND

    return (*CATEGORIES, BACKGROUND), tuple(COLOUR_CLASSES)


# --------------------------------------------------------------------------- checkpoints
def _work_file(config: TrainLiteConfig, stage: str) -> Path:
    return Path(config.work_dir) / f"{stage}-{config.fingerprint(stage)}"


def _save_pickle(path: Path, value) -> None:
    from services.files import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temp, open(temp, "wb") as fh:
        pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)


def _load_pickle(path: Path):
    with open(path, "rb") as fh:
        return pickle.load(fh)  # our own work file, written by _save_pickle


def _save_checkpoint(path: Path, state: dict) -> None:
    import torch

    from services.files import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temp:
        torch.save(state, temp)


def _load_checkpoint(path: Path) -> dict | None:
    import torch

    if not path.is_file():
        return None
    return torch.load(path, map_location="cpu", weights_only=True)


def load_or_render(config: TrainLiteConfig, progress) -> tuple[list, list]:
    """The training and validation frames: from ``work_dir`` when resuming, else rendered (and saved)."""
    from training.lite.frames import render_frames

    path = _work_file(config, "frames").with_suffix(".pkl")
    if config.resume and path.is_file():
        return _load_pickle(path)
    n_val = max(1, round(config.frames * config.val_fraction))
    task = progress.add_task("render train frames", total=config.frames)
    train = render_frames(config.frames, "train", config.seed, config.views_per_scene, (progress, task))
    task = progress.add_task("render val frames", total=n_val)
    val = render_frames(n_val, "val", config.seed, config.views_per_scene, (progress, task))
    _save_pickle(path, (train, val))
    return train, val


def _augment(x, generator):
    """Jitter the RGB channels of a (N, C, S, S) batch in [0, 1] (the box mask only flips).

    Returns the batch and the (N,) bool mask of horizontally flipped crops.
    """
    import torch

    rgb, flipped = _augment_rgb(x[:, :3], generator)
    mask = x[:, 3:].clone()
    mask[flipped] = mask[flipped].flip(-1)
    return torch.cat([rgb, mask], 1), flipped


def _augment_rgb(x, generator):
    """Photometric and geometric jitter of a (N, 3, S, S) batch in [0, 1], so real cameras are less foreign.

    Returns the batch and the (N,) bool mask of horizontally flipped crops.

    Brightness, contrast, saturation, a mild white-balance cast, blur by down-up sampling (distant
    objects), sensor noise and horizontal flips. Hue is not rotated: it is the colour label.
    """
    import torch
    import torch.nn.functional as F

    n = x.shape[0]

    def uniform(low: float, high: float, *shape: int):
        return torch.rand((n, *shape), generator=generator) * (high - low) + low

    x = x * uniform(0.55, 1.45, 1, 1, 1)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * uniform(0.6, 1.4, 1, 1, 1) + mean
    grey = x.mean(dim=1, keepdim=True)
    x = (x - grey) * uniform(0.5, 1.4, 1, 1, 1) + grey
    x = x * uniform(0.88, 1.12, 3, 1, 1)
    small = torch.rand(n, generator=generator) < 0.3
    if small.any():
        side = x.shape[-1]
        low = F.interpolate(x[small], size=(side // 2, side // 2), mode="area")
        x[small] = F.interpolate(low, size=(side, side), mode="bilinear", align_corners=False)
    x = x + torch.randn(x.shape, generator=generator) * uniform(0.0, 0.04, 1, 1, 1)
    flip = torch.rand(n, generator=generator) < 0.5
    x[flip] = x[flip].flip(-1)
    return x.clamp(0.0, 1.0), flip


# --------------------------------------------------------------------------- detector
def _frame_arrays(frames: list, settings: LiteConfig) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each frame shrunk to the detector's input, with its boxes (input pixels) and visible fractions."""
    from training.lite.augment import decode_jpeg
    from training.lite.detector_train import shrink

    out = []
    for frame in frames:
        small, factor = shrink(
            decode_jpeg(frame.jpeg), settings.detector.input_scale, settings.detector.max_input_side
        )
        boxes = np.asarray([label.box for label in frame.labels], np.float32).reshape(-1, 4) * factor
        visible = np.asarray([label.visible_fraction for label in frame.labels], np.float32)
        out.append((small, boxes, visible))
    return out


def _detector_batch(arrays: list, index: np.ndarray, rng: np.random.Generator):
    import torch

    from training.lite.detector_train import sample_window, targets

    images, heats, weights, regressions, centres = [], [], [], [], []
    for k in index.tolist():
        small, boxes, visible = arrays[k]
        window, moved = sample_window(small, boxes, rng)
        heat, weight, regression, centre = targets(moved, visible, window.shape[0], window.shape[1])
        images.append(window)
        heats.append(heat)
        weights.append(weight)
        regressions.append(regression)
        centres.append(centre)
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
    gain = torch.from_numpy(rng.uniform(0.75, 1.25, (len(index), 1, 1, 1)).astype(np.float32))
    tint = torch.from_numpy(rng.uniform(0.92, 1.08, (len(index), 3, 1, 1)).astype(np.float32))
    x = (x * gain * tint).clamp(0.0, 1.0) * 2.0 - 1.0
    return (
        x,
        torch.from_numpy(np.stack(heats)),
        torch.from_numpy(np.stack(weights)),
        torch.from_numpy(np.stack(regressions)),
        torch.from_numpy(np.stack(centres)),
    )


def fit_detector(frames: list, config: TrainLiteConfig, progress=None):
    """Train the instance detector (checkpointed every epoch); returns it in eval mode."""
    import torch

    from grounding_service.lite.detector import DetectorNet
    from training.lite.detector_train import OFFSET_WEIGHT, SIZE_WEIGHT, focal_loss

    settings = LiteConfig()
    arrays = _frame_arrays(frames, settings)
    torch.manual_seed(config.seed)
    net = DetectorNet()
    steps_per_epoch = math.ceil(len(arrays) / config.detector_batch_size)
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser,
        max_lr=config.learning_rate,
        total_steps=config.detector_epochs * steps_per_epoch,
        pct_start=0.15,
    )
    path = _work_file(config, "detector").with_suffix(".ckpt")
    start = 0
    state = _load_checkpoint(path) if config.resume else None
    if state is not None:
        net.load_state_dict(state["net"])
        optimiser.load_state_dict(state["optimiser"])
        schedule.load_state_dict(state["schedule"])
        start = int(state["epoch"])
    task = (
        progress[0].add_task("train detector", total=config.detector_epochs, completed=start)
        if progress
        else None
    )
    net.train()
    for epoch in range(start, config.detector_epochs):
        rng = np.random.default_rng([config.seed, 11, epoch])
        order = rng.permutation(len(arrays))
        for begin in range(0, len(order), config.detector_batch_size):
            x, heat, weight, regression, centres = _detector_batch(
                arrays, order[begin : begin + config.detector_batch_size], rng
            )
            out = net(x)
            focal, count = focal_loss(out[:, 0], heat, weight)
            loss = focal / count.clamp(min=1)
            if count > 0:
                mask = centres[:, None].expand(-1, 2, -1, -1)
                offset = torch.sigmoid(out[:, 1:3])[mask]
                size = out[:, 3:5][mask]
                loss = loss + OFFSET_WEIGHT * torch.abs(offset - regression[:, 0:2][mask]).mean()
                loss = loss + SIZE_WEIGHT * torch.abs(size - regression[:, 2:4][mask]).mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
        _save_checkpoint(
            path,
            {
                "net": net.state_dict(),
                "optimiser": optimiser.state_dict(),
                "schedule": schedule.state_dict(),
                "epoch": epoch + 1,
            },
        )
        if progress:
            progress[0].advance(task)
    return net.eval()


def _inference_detector(net):
    """A BatchNorm-folded copy of a trained detector, as the backend runs it."""
    import copy

    from grounding_service.lite.detector import LoadedDetector, fold_batchnorm

    folded = copy.deepcopy(net).eval()
    fold_batchnorm(folded)
    return LoadedDetector(net=folded, metadata={})


def evaluate_detector(net, frames: list) -> dict:
    """Recall (IoU >= 0.5 and >= 0.3) of clear objects and false peaks per frame, on held-out frames."""
    from services.geometry import iou_matrix
    from training.lite.augment import decode_jpeg

    detector, settings = _inference_detector(net), LiteConfig().detector
    found50 = found30 = total = false = peaks = 0
    for frame in frames:
        image = decode_jpeg(frame.jpeg)
        boxes, _ = detector.detect(
            image,
            settings.input_scale,
            settings.max_input_side,
            settings.min_objectness,
            settings.max_instances,
        )
        truth = np.asarray([label.box for label in frame.labels], np.float64).reshape(-1, 4)
        clear = np.asarray(
            [
                min(b[2] - b[0], b[3] - b[1]) >= VAL_MIN_SIDE_PX and label.visible_fraction >= VAL_MIN_VISIBLE
                for b, label in zip(truth, frame.labels, strict=True)
            ],
            bool,
        )
        overlaps = (
            iou_matrix(truth, boxes) if len(boxes) and len(truth) else np.zeros((len(truth), len(boxes)))
        )
        best = overlaps.max(axis=1) if len(boxes) else np.zeros(len(truth))
        found50 += int((best[clear] >= 0.5).sum())
        found30 += int((best[clear] >= 0.3).sum())
        total += int(clear.sum())
        peaks += len(boxes)
        false += int((overlaps.max(axis=0) < 0.1).sum()) if len(truth) else len(boxes)
    return {
        "objects": total,
        "recall50": found50 / max(total, 1),
        "recall30": found30 / max(total, 1),
        "false_per_frame": false / max(len(frames), 1),
        "peaks_per_frame": peaks / max(len(frames), 1),
    }


# --------------------------------------------------------------------------- crop model
def cut_crops(frames: list, net, config: TrainLiteConfig, stream: int, progress=None):
    """Labelled crops of every frame: the detector's boxes, jittered truth, merged pairs, background."""
    from training.lite.augment import decode_jpeg
    from training.lite.dataset import CropSet, frame_crops

    categories, colours = model_classes()
    settings = LiteConfig()
    detector = _inference_detector(net)
    task = progress[0].add_task(f"cut crops ({len(frames)} frames)", total=len(frames)) if progress else None
    parts = []
    for k, frame in enumerate(frames):
        image = decode_jpeg(frame.jpeg)
        boxes, _ = detector.detect(
            image,
            settings.detector.input_scale,
            settings.detector.max_input_side,
            CROP_MIN_OBJECTNESS,
            settings.detector.max_instances,
        )
        rng = np.random.default_rng([config.seed, stream, k])
        parts.append(
            frame_crops(
                image, list(frame.labels), categories, colours, rng, settings, list(map(tuple, boxes))
            )
        )
        if progress:
            progress[0].advance(task)
    return CropSet.concatenate(parts)


def fit(train_set, config: TrainLiteConfig, progress=None):
    """Train a fresh :class:`~.model.CropNet` (checkpointed every epoch); returns it in eval mode.

    Losses: cross-entropy on category (class-balanced by inverse square-root frequency) and on
    colour (objects only), binary cross-entropy of the IoU head against the crop's best IoU,
    smooth L1 on the box regression.
    """
    import torch
    import torch.nn.functional as F

    from grounding_service.lite.model import CropNet
    from training.lite.dataset import IGNORE

    categories, colours = model_classes()
    torch.manual_seed(config.seed)
    net = CropNet(len(categories), len(colours))
    crops = torch.from_numpy(train_set.crops).permute(0, 3, 1, 2).contiguous()
    category = torch.from_numpy(train_set.category)
    colour = torch.from_numpy(train_set.colour)
    iou = torch.from_numpy(train_set.iou)
    deltas = torch.from_numpy(train_set.deltas)
    counts = torch.bincount(category[category != IGNORE], minlength=len(categories)).float()
    weights = (counts.sum() / counts.clamp(min=1.0)).sqrt()
    weights = weights / weights[counts > 0].mean()
    steps_per_epoch = math.ceil(len(crops) / config.batch_size)
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=config.learning_rate, total_steps=config.epochs * steps_per_epoch, pct_start=0.15
    )
    path = _work_file(config, "crops").with_suffix(".ckpt")
    start = 0
    state = _load_checkpoint(path) if config.resume else None
    if state is not None:
        net.load_state_dict(state["net"])
        optimiser.load_state_dict(state["optimiser"])
        schedule.load_state_dict(state["schedule"])
        start = int(state["epoch"])
    task = (
        progress[0].add_task(f"train crop model ({len(crops)} crops)", total=config.epochs, completed=start)
        if progress
        else None
    )
    net.train()
    for epoch in range(start, config.epochs):
        generator = torch.Generator().manual_seed(config.seed * 1000 + epoch)
        order = torch.randperm(len(crops), generator=generator)
        for begin in range(0, len(crops), config.batch_size):
            index = order[begin : begin + config.batch_size]
            x, flipped = _augment(crops[index].float() / 255.0, generator)
            x = x * 2.0 - 1.0
            target_deltas = deltas[index]
            # A mirrored crop mirrors its x offsets: x1' = -x2, x2' = -x1.
            mirrored = torch.stack(
                [-target_deltas[:, 2], target_deltas[:, 1], -target_deltas[:, 0], target_deltas[:, 3]], 1
            )
            target_deltas = torch.where(flipped[:, None], mirrored, target_deltas)
            category_logits, colour_logits, iou_logit, delta_out = net(x)
            loss = F.cross_entropy(category_logits, category[index], weight=weights, ignore_index=IGNORE)
            if (colour[index] != IGNORE).any():
                loss = loss + F.cross_entropy(colour_logits, colour[index], ignore_index=IGNORE)
            loss = loss + F.binary_cross_entropy_with_logits(iou_logit, iou[index])
            has_target = ~torch.isnan(target_deltas[:, 0])
            if has_target.any():
                loss = loss + REGRESSION_WEIGHT * F.smooth_l1_loss(
                    delta_out[has_target], target_deltas[has_target], beta=0.02
                )
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
        _save_checkpoint(
            path,
            {
                "net": net.state_dict(),
                "optimiser": optimiser.state_dict(),
                "schedule": schedule.state_dict(),
                "epoch": epoch + 1,
            },
        )
        if progress:
            progress[0].advance(task)
    return net.eval()


def evaluate(net, val_set) -> dict:
    """Validation accuracy per category (background included), colour accuracy, IoU error.

    Returns:
        ``{"categories": {name: (correct, total)}, "colour": (correct, total), "iou_mae": float,
        "category_accuracy": float, "colour_accuracy": float}``.
    """
    import torch

    from grounding_service.lite.crops import crop_window
    from grounding_service.lite.model import to_input
    from services import geometry
    from training.lite.dataset import IGNORE

    categories, _ = model_classes()
    with torch.inference_mode():
        outputs = [net(to_input(val_set.crops[i : i + 1024])) for i in range(0, len(val_set), 1024)]
    predicted = torch.cat([o[0] for o in outputs]).argmax(1).numpy()
    colour_predicted = torch.cat([o[1] for o in outputs]).argmax(1).numpy()
    iou_predicted = torch.sigmoid(torch.cat([o[2] for o in outputs])).numpy()
    delta_predicted = torch.cat([o[3] for o in outputs]).numpy()
    with_target = ~np.isnan(val_set.deltas[:, 0])
    sides = np.array([crop_window(tuple(b), LiteConfig().crop_context) for b in val_set.boxes], np.float32)
    sides = (sides[:, 2] - sides[:, 0])[:, None]
    truth_boxes = val_set.boxes + val_set.deltas * sides
    refined = val_set.boxes + delta_predicted * sides
    before = np.array(
        [
            geometry.iou(tuple(a), tuple(b))
            for a, b in zip(val_set.boxes[with_target], truth_boxes[with_target], strict=True)
        ]
    )
    after = np.array(
        [
            geometry.iou(tuple(a), tuple(b))
            for a, b in zip(refined[with_target], truth_boxes[with_target], strict=True)
        ]
    )
    per_category = {}
    for k, name in enumerate(categories):
        members = val_set.category == k
        per_category[name] = (int((predicted[members] == k).sum()), int(members.sum()))
    labelled = val_set.category != IGNORE
    objects = val_set.colour != IGNORE
    return {
        "categories": per_category,
        "category_accuracy": float((predicted[labelled] == val_set.category[labelled]).mean()),
        "colour": (int((colour_predicted[objects] == val_set.colour[objects]).sum()), int(objects.sum())),
        "colour_accuracy": float((colour_predicted[objects] == val_set.colour[objects]).mean()),
        "iou_mae": float(np.abs(iou_predicted - val_set.iou).mean()),
        "regression": {
            "boxes": int(with_target.sum()),
            "iou50_before": float((before >= 0.5).mean()) if len(before) else 0.0,
            "iou50_after": float((after >= 0.5).mean()) if len(after) else 0.0,
            "mean_iou_before": float(before.mean()) if len(before) else 0.0,
            "mean_iou_after": float(after.mean()) if len(after) else 0.0,
        },
    }


def report_table(metrics: dict):
    """A rich table of :func:`evaluate`'s metrics."""
    from rich.table import Table

    table = Table(title="lite models: validation (held-out scenes)")
    table.add_column("class")
    table.add_column("crops", justify="right")
    table.add_column("accuracy", justify="right")
    for name, (correct, total) in metrics["categories"].items():
        table.add_row(name, str(total), f"{correct / total:.1%}" if total else "-")
    correct, total = metrics["colour"]
    table.add_row("[b]all categories[/b]", "", f"{metrics['category_accuracy']:.1%}")
    table.add_row("[b]colour (objects)[/b]", str(total), f"{metrics['colour_accuracy']:.1%}")
    table.add_row("[b]IoU head, mean abs error[/b]", "", f"{metrics['iou_mae']:.3f}")
    r = metrics["regression"]
    table.add_row(
        "[b]box regression: IoU >= 0.5 before -> after[/b]",
        str(r["boxes"]),
        f"{r['iou50_before']:.1%} -> {r['iou50_after']:.1%}",
    )
    table.add_row(
        "[b]box regression: mean IoU before -> after[/b]",
        "",
        f"{r['mean_iou_before']:.2f} -> {r['mean_iou_after']:.2f}",
    )
    d = metrics.get("detector")
    if d:
        table.add_row(
            "[b]detector: recall at IoU 0.5 / 0.3[/b]",
            str(d["objects"]),
            f"{d['recall50']:.1%} / {d['recall30']:.1%}",
        )
        table.add_row("[b]detector: false peaks per frame[/b]", "", f"{d['false_per_frame']:.2f}")
    return table


def run(config: TrainLiteConfig) -> dict:
    """Render, train both models, validate and save: the whole ``sgnav models train-lite`` command.

    Returns:
        The validation metrics of the crop model, with the detector's under ``"detector"`` (also
        stored in the weights files' metadata).
    """
    import torch
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from grounding_service.lite.detector import save_detector
    from grounding_service.lite.model import save_model

    torch.set_num_threads(config.threads)
    console = Console(stderr=True)
    started = time.perf_counter()
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console) as progress:
        train_frames, val_frames = load_or_render(config, progress)
        detector = fit_detector(train_frames, config, (progress, None))
        train_set = cut_crops(train_frames, detector, config, 21, (progress, None))
        val_set = cut_crops(val_frames, detector, config, 22, (progress, None))
        net = fit(train_set, config, (progress, None))
    detector_metrics = evaluate_detector(detector, val_frames)
    metrics = evaluate(net, val_set)
    metrics["detector"] = detector_metrics
    console.print(report_table(metrics))
    categories, colours = model_classes()
    wall_s = time.perf_counter() - started
    common = {
        "frames": config.frames,
        "seed": config.seed,
        "split": "layout A, distractors none, protocols paper+randomised, scene seeds [10000, 1000000)",
        "wall_time_s": round(wall_s, 1),
    }
    save_detector(
        detector, Path(config.detector_out), {**common, "epochs": config.detector_epochs, **detector_metrics}
    )
    save_model(
        net,
        categories,
        colours,
        Path(config.out),
        {
            **common,
            "epochs": config.epochs,
            "train_crops": len(train_set),
            "val_crops": len(val_set),
            "category_accuracy": metrics["category_accuracy"],
            "colour_accuracy": metrics["colour_accuracy"],
        },
    )
    size_kib = (Path(config.out).stat().st_size + Path(config.detector_out).stat().st_size) / 1024
    console.print(
        f"saved {config.out} and {config.detector_out} ({size_kib:.0f} KiB together); "
        f"wall time {wall_s:.0f} s (resumed: {config.resume})"
    )
    return metrics
