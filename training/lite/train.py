"""Reproducible training of the lite crop model on simulator renders (``sgnav models train-lite``).

Scenes are drawn over tasks, protocols (the ``paper`` placements and ``randomised`` ones), distractor
sets and training seeds (``sim_service.seeds.TRAINING``) of Layout A only: Layouts B-D are held out
for Experiment 4, and no evaluation seed is ever rendered; each scene is viewed from several
camera poses on the water at varied ranges and headings and times (traffic moves; sun, waves and
haze follow the scene seed). Renders are cut into labelled crops (:mod:`.dataset`); a held-out
set of scenes (other seeds) measures the result. Same config -> same weights.

This is the only lite module that imports the simulator; the runtime backend never does.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from grounding_service.lite.config import DEFAULT_WEIGHTS, LiteConfig
from grounding_service.vocabulary import CATEGORIES, COLOUR_CLASSES
from services.files import file_digest
from sim_service import seeds

#: Camera placement around a chosen object: range (metres) drawn log-uniform, heading offset
#: (radians) uniform within this of the bearing to the object, and clearance from obstacles (metres).
RANGE_M = (8.0, 110.0)
HEADING_JITTER_RAD = 0.6
CLEARANCE_M = 3.0
#: Time (seconds) at which a view is rendered is drawn uniformly from [0, this): traffic moves.
MAX_TIME_S = 120.0
#: Attempts to find a free camera position before falling back to the scene's start pose.
POSE_ATTEMPTS = 40
DISTRACTOR_SETS = ("none", "colour", "shape", "semantic", "all")
#: How often each distractor set is drawn: "all" most, since look-alikes beside (and overlapping
#: in view with) the targets are the hard cases.
DISTRACTOR_WEIGHTS = (0.15, 0.15, 0.15, 0.15, 0.4)
#: Share of views taken on an approach: from the scene's start pose part of the way towards a
#: target candidate or distractor (as an episode sees them); the others look from anywhere.
APPROACH_SHARE = 0.5
#: On an approach, the camera has covered this fraction of the way, and looks this far off the
#: bearing (radians, uniform).
APPROACH_PROGRESS = (0.0, 0.8)
APPROACH_HEADING_RAD = 0.3
#: The layouts the lite model may be trained on: B-D are Experiment 4's held-out layouts.
TRAINING_LAYOUTS: tuple[str, ...] = ("A",)
#: Scene protocols the training scenes alternate between.
TRAINING_PROTOCOLS: tuple[str, ...] = ("paper", "randomised")
#: Weight of the box-regression loss (offsets are small numbers: window sides).
REGRESSION_WEIGHT = 5.0


class TrainingScenes(BaseModel):
    """Which renders a lite network trains on (shared by the crop model and the detector).

    Attributes:
        seed: Seeds scene choice, camera poses, sampling, initialisation and batching.
        views_per_scene: Camera poses rendered per scene.
        layouts: Harbour layouts drawn from (only :data:`TRAINING_LAYOUTS`: the others are held out).
        protocols: Scene protocols drawn from, in turn.
    """

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(0, ge=0)
    views_per_scene: int = Field(5, ge=1, le=100)
    layouts: tuple[str, ...] = TRAINING_LAYOUTS
    protocols: tuple[Literal["paper", "randomised"], ...] = Field(TRAINING_PROTOCOLS, min_length=1)

    @field_validator("layouts")
    @classmethod
    def _training_layouts_only(cls, layouts: tuple[str, ...]) -> tuple[str, ...]:
        held_out = sorted(set(layouts) - set(TRAINING_LAYOUTS))
        if held_out or not layouts:
            raise ValueError(
                f"layouts {held_out or '()'}: the lite networks train on {list(TRAINING_LAYOUTS)} only "
                "(the other layouts are Experiment 4's held-out evaluation layouts)"
            )
        return layouts


class TrainLiteConfig(TrainingScenes):
    """Settings of one crop-model training run (and the scenes of :class:`TrainingScenes`).

    Attributes:
        frames: Rendered training frames (validation adds ``val_fraction`` of this on other scenes).
        out: Weights file written (atomically) at the end.
        epochs: Passes over the training crops.
        batch_size: Crops per optimiser step.
        learning_rate: AdamW peak learning rate (cosine decay to zero).
        weight_decay: AdamW weight decay.
        val_fraction: Validation frames as a fraction of ``frames``.
        threads: torch intra-op threads (the machine is shared: keep it small).
        cast_jitter: White-balance augmentation: each crop's channels are scaled by gains drawn
            uniformly from 1 +- this (0.12: a mild cast; 0.3 reaches a camera's 2,000 K error).
    """

    frames: int = Field(1800, ge=3)
    out: Path = DEFAULT_WEIGHTS
    epochs: int = Field(18, ge=1, le=500)
    batch_size: int = Field(256, ge=8, le=8192)
    learning_rate: float = Field(3e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(1e-4, ge=0.0, le=1.0)
    val_fraction: float = Field(0.2, gt=0.0, le=1.0)
    threads: int = Field(1, ge=1, le=64)
    cast_jitter: float = Field(0.12, ge=0.0, lt=1.0)


def run_metadata(config, started: float) -> dict:
    """What a lite network's weights file records of its training run: budget, seed, the scenes
    it was drawn from and the wall time since ``started`` (``time.perf_counter``)."""
    return {
        "frames": config.frames,
        "seed": config.seed,
        "epochs": config.epochs,
        "layouts": list(config.layouts),
        "protocols": list(config.protocols),
        "scene_seeds": f"sim_service.seeds.TRAINING [{seeds.TRAINING.start}, {seeds.TRAINING.stop})",
        "wall_time_s": round(time.perf_counter() - started, 1),
    }


def model_classes() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(category names with background last, colour names) the model is trained on."""
    from grounding_service.lite.model import BACKGROUND

    return (*CATEGORIES, BACKGROUND), tuple(COLOUR_CLASSES)


def sample_pose(scene, rng: np.random.Generator) -> tuple[tuple[float, float, float], float]:
    """A camera pose looking roughly at an object, and a render time.

    Either an approach (from the start pose part of the way towards a target candidate or
    distractor) or a free view (open water at a random range and bearing from a random object).

    Args:
        scene: a ``sim_service.world.Scene``.
        rng: seeded generator.

    Returns:
        ``((east_m, north_m, heading_rad), t_s)``; the scene's start pose if no free spot is found.
    """
    from shapely.geometry import Point

    t = float(rng.uniform(0.0, MAX_TIME_S))
    water = scene.water_polygon
    obstacles = scene.obstacles(t)
    focus = [o for o in scene.objects if o.role in ("target_candidate", "distractor")]
    if focus and rng.uniform() < APPROACH_SHARE:
        obj = focus[int(rng.integers(len(focus)))]
        oe, on = obj.position(t)
        se, sn, _ = scene.start_pose
        progress = rng.uniform(*APPROACH_PROGRESS)
        east, north = se + progress * (oe - se), sn + progress * (on - sn)
        heading = math.atan2(on - north, oe - east) + rng.uniform(-APPROACH_HEADING_RAD, APPROACH_HEADING_RAD)
        spot = Point(east, north)
        if water.contains(spot) and all(g.distance(spot) >= CLEARANCE_M for g in obstacles):
            return (east, north, heading), t
    for _ in range(POSE_ATTEMPTS):
        obj = scene.objects[int(rng.integers(len(scene.objects)))]
        oe, on = obj.position(t)
        distance = math.exp(rng.uniform(math.log(RANGE_M[0]), math.log(RANGE_M[1])))
        bearing = rng.uniform(-math.pi, math.pi)
        east, north = oe + distance * math.cos(bearing), on + distance * math.sin(bearing)
        spot = Point(east, north)
        if not water.contains(spot) or any(g.distance(spot) < CLEARANCE_M for g in obstacles):
            continue
        heading = math.atan2(on - north, oe - east) + rng.uniform(-HEADING_JITTER_RAD, HEADING_JITTER_RAD)
        return (east, north, heading), t
    return tuple(scene.start_pose), t


@dataclass(frozen=True)
class TrainingScene:
    """The ``build_scene`` arguments of one training scene."""

    task: int
    layout: str
    distractors: str
    seed: int
    protocol: str


def training_scene(config: TrainLiteConfig, scene_index: int, rng: np.random.Generator) -> TrainingScene:
    """Scene ``scene_index``: task, layout and protocol in turn; distractors and seed from ``rng``."""
    layouts, protocols = config.layouts, config.protocols
    return TrainingScene(
        task=1 + scene_index % 3,
        layout=layouts[(scene_index // 3) % len(layouts)],
        distractors=DISTRACTOR_SETS[int(rng.choice(len(DISTRACTOR_SETS), p=DISTRACTOR_WEIGHTS))],
        seed=seeds.draw_training_seed(rng),
        protocol=protocols[(scene_index // (3 * len(layouts))) % len(protocols)],
    )


def render_views(n_frames: int, split: str, config, camera=None):
    """Render ``n_frames`` views of seeded training scenes, one at a time.

    Args:
        n_frames: frames to render.
        split: "train" or "val": the two draw scene seeds from independent streams.
        config: any settings with ``seed``, ``layouts``, ``protocols`` and ``views_per_scene``.
        camera: ``sim_service.camera.CameraConfig`` of the renders (default: the onboard camera's).

    Yields:
        ``(image, labels, rng)``: the RGB render, its :class:`~.dataset.ObjectLabel` list (objects
        with a visible box) and the scene's generator, which the consumer may draw from before the
        next view.
    """
    import zlib

    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import build_scene
    from training.lite.dataset import ObjectLabel

    renderer = Renderer(camera or CameraConfig())
    stream = zlib.crc32(split.encode())
    frame = 0
    scene_index = 0
    while frame < n_frames:
        rng = np.random.default_rng([config.seed, stream, scene_index])
        spec = training_scene(config, scene_index, rng)
        scene = build_scene(spec.task, spec.layout, spec.distractors, seed=spec.seed, protocol=spec.protocol)
        for _ in range(min(config.views_per_scene, n_frames - frame)):
            pose, t = sample_pose(scene, rng)
            image, frame_truth = renderer.render(scene, pose, t)
            labels = [
                ObjectLabel(tuple(o.box), o.category, o.colour, float(o.visible_fraction))
                for o in frame_truth.objects
                if o.box is not None
            ]
            yield image, labels, rng
            frame += 1
        scene_index += 1


def training_detector(settings: LiteConfig):
    """The instance detector whose boxes the crop model trains on (the shipped one, as inference
    uses it), or None when the settings turn the detector off."""
    if not settings.detector.enabled:
        return None
    from grounding_service.lite.detector import load_detector

    return load_detector(settings.detector.weights)


def render_crops(n_frames: int, split: str, config: TrainLiteConfig, progress=None):
    """Render ``n_frames`` views of seeded scenes (:func:`render_views`) and cut them into labelled crops.

    Args:
        n_frames: frames to render.
        split: "train" or "val": the two draw scene seeds from independent streams.
        config: training settings.
        progress: optional ``(rich.progress.Progress, task_id)`` advanced once per frame.

    Returns:
        A :class:`~.dataset.CropSet`.
    """
    from training.lite.dataset import CropSet, frame_crops

    categories, colours = model_classes()
    settings = LiteConfig()
    detector = training_detector(settings)
    parts = []
    for image, labels, rng in render_views(n_frames, split, config):
        parts.append(frame_crops(image, labels, categories, colours, rng, settings, detector))
        if progress is not None:
            progress[0].advance(progress[1])
    return CropSet.concatenate(parts)


def _augment(x, generator, cast_jitter: float):
    """Jitter the RGB channels of a (N, C, S, S) batch in [0, 1] (the box mask only flips).

    Returns the batch and the (N,) bool mask of horizontally flipped crops.
    """
    import torch

    rgb, flipped = _augment_rgb(x[:, :3], generator, cast_jitter)
    mask = x[:, 3:].clone()
    mask[flipped] = mask[flipped].flip(-1)
    return torch.cat([rgb, mask], 1), flipped


def _augment_rgb(x, generator, cast_jitter: float):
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
    x = x * uniform(1.0 - cast_jitter, 1.0 + cast_jitter, 3, 1, 1)
    small = torch.rand(n, generator=generator) < 0.3
    if small.any():
        side = x.shape[-1]
        low = F.interpolate(x[small], size=(side // 2, side // 2), mode="area")
        x[small] = F.interpolate(low, size=(side, side), mode="bilinear", align_corners=False)
    x = x + torch.randn(x.shape, generator=generator) * uniform(0.0, 0.04, 1, 1, 1)
    flip = torch.rand(n, generator=generator) < 0.5
    x[flip] = x[flip].flip(-1)
    return x.clamp(0.0, 1.0), flip


def fit(train_set, config: TrainLiteConfig, progress=None):
    """Train a fresh :class:`~.model.CropNet` on a crop set; returns it in eval mode.

    Losses: cross-entropy on category (class-balanced by inverse square-root frequency) and on
    colour (objects only), binary cross-entropy of the IoU head against the crop's best IoU.
    """
    import torch
    import torch.nn.functional as F

    from grounding_service.lite.model import CropNet
    from training.lite.dataset import IGNORE

    categories, colours = model_classes()
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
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
    net.train()
    for _ in range(config.epochs):
        order = torch.randperm(len(crops), generator=generator)
        for start in range(0, len(crops), config.batch_size):
            index = order[start : start + config.batch_size]
            x, flipped = _augment(crops[index].float() / 255.0, generator, config.cast_jitter)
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
        if progress is not None:
            progress[0].advance(progress[1])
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

    table = Table(title="lite crop model: validation (held-out scenes)")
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
    return table


def train_and_save(
    config: Any,
    render: Callable[[int, str, tuple], Any],
    fit: Callable[[Any, tuple], Any],
    evaluate: Callable[[Any, Any], dict],
    table: Callable[[dict], Any],
    save: Callable[[Any, Any, Any, dict, dict], None],
    counted: Callable[[Any], str],
) -> dict:
    """Render the training and validation sets, train, validate and save, with progress bars and
    the wall time: the run both lite trainings share.

    Args:
        config: The training settings (``frames``, ``val_fraction``, ``threads``, ``out``, ...).
        render: ``(n_frames, split, (progress, task)) -> data`` for "train" and "val".
        fit: ``(train data, (progress, task)) -> net``.
        evaluate: ``(net, val data) -> metrics``.
        table: ``metrics -> rich table``.
        save: ``(net, train data, val data, metrics, metadata)``: writes ``config.out``.
        counted: ``train data -> "N units"`` for the training bar.

    Returns:
        The validation metrics.
    """
    import torch
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    torch.set_num_threads(config.threads)
    console = Console(stderr=True)
    n_val = max(1, round(config.frames * config.val_fraction))
    started = time.perf_counter()
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console) as progress:
        task = progress.add_task("render train frames", total=config.frames)
        train_data = render(config.frames, "train", (progress, task))
        task = progress.add_task("render val frames", total=n_val)
        val_data = render(n_val, "val", (progress, task))
        task = progress.add_task(f"train ({counted(train_data)})", total=config.epochs)
        net = fit(train_data, (progress, task))
    metrics = evaluate(net, val_data)
    console.print(table(metrics))
    save(net, train_data, val_data, metrics, run_metadata(config, started))
    console.print(
        f"saved {config.out} ({Path(config.out).stat().st_size / 1024:.0f} KiB) "
        f"in {time.perf_counter() - started:.0f} s"
    )
    return metrics


def run(config: TrainLiteConfig) -> dict:
    """Render, train, validate and save: the whole ``sgnav models train-lite`` command.

    Returns:
        The validation metrics (also stored in the weights file's metadata).
    """
    from grounding_service.lite.model import save_model

    def save(net, train_set, val_set, metrics: dict, metadata: dict) -> None:
        categories, colours = model_classes()
        detector = LiteConfig().detector
        metadata = {
            **metadata,
            "detector": file_digest(detector.weights) if detector.enabled else None,
            "cast_jitter": config.cast_jitter,
            "train_crops": len(train_set),
            "val_crops": len(val_set),
            "category_accuracy": metrics["category_accuracy"],
            "colour_accuracy": metrics["colour_accuracy"],
        }
        save_model(net, categories, colours, Path(config.out), metadata)

    return train_and_save(
        config,
        render=lambda n, split, bar: render_crops(n, split, config, bar),
        fit=lambda train_set, bar: fit(train_set, config, bar),
        evaluate=evaluate,
        table=report_table,
        save=save,
        counted=lambda train_set: f"{len(train_set)} crops",
    )
