"""Grounding benchmark: accuracy, rejection, real photographs and per-stage latency (issue 3).

Usage::

    python benchmarks/bench_grounding.py --seeds 20            # all four sections, lite backend
    python benchmarks/bench_grounding.py --seeds 5 --section latency --backend hf

Sections:
  accuracy   simulator snapshots per task x instruction type (paper Table 5), Exp-3 distractors
             present; correct = selected box IoU >= 0.5 with the instructed target's truth box.
  rejection  descriptions of objects absent from the scene; correct = no target.
  realworld  ../shared/realworld/floating-buoys photographs (read in place, never copied): "the red
             buoy", "the green buoy", "the white buoy", "the black buoy" per image; precision and
             recall against the YOLO labels (no target is correct where the class is absent).
  latency    per-stage time of the grounder at 640x480 (median and p90, ms) over the snapshots.

Ground truth is read here, for scoring only; the grounder sees pixels and words.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import track
from rich.table import Table

from services.geometry import iou

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT / ".." / "shared"
REALWORLD = SHARED / "realworld" / "floating-buoys"

INSTRUCTION_TYPES = ("seen", "synonym", "attribute", "context", "long")
#: A snapshot counts when the instructed target shows at least this fraction of itself.
MIN_VISIBLE = 0.5
#: Correct selection: IoU with the truth box at least this.
IOU_OK = 0.5
#: Attempts at drawing a viewpoint that sees the target before a seed is skipped.
POSE_TRIES = 8
#: Absent-object descriptions; each is used only where no scene object matches it.
ABSENT_DESCRIPTIONS = (
    "the blue tanker",
    "the orange cylinder marker",
    "go to the black patrol boat",
    "the white floating marker",
    "the blue buoy",
    "approach the orange tugboat",
    "the magenta container ship",
    "the black cylinder marker",
    "navigate to the blue floating ball",
    "the grey safe water buoy",
    "the white tanker",
    "go to the lighthouse",
)
#: Real-photo descriptions -> YOLO class index (classes.txt of floating-buoys).
REAL_QUERIES = {"the red buoy": 0, "the green buoy": 1, "the white buoy": 2, "the black buoy": 5}
console = Console(width=150)


@dataclass
class Snapshot:
    task: int
    seed: int
    image: np.ndarray
    truth: Any
    descriptions: dict[str, str]
    present: set[tuple[str, str]]


@dataclass
class Tally:
    correct: int = 0
    total: int = 0
    picks: Counter = field(default_factory=Counter)

    @property
    def rate(self) -> float:
        return self.correct / self.total if self.total else float("nan")


# --------------------------------------------------------------------------- snapshots
def snapshots(seeds: int, layout: str, distractors: str) -> tuple[list[Snapshot], int]:
    """One rendered 640x480 view per task and seed that sees the target; returns (snapshots, skipped)."""
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import build_scene

    renderer = Renderer(CameraConfig(width=640, height=480))
    out: list[Snapshot] = []
    skipped = 0
    jobs = [(task, seed) for task in (1, 2, 3) for seed in range(seeds)]
    for task, seed in track(jobs, description="rendering snapshots", console=console):
        scene = build_scene(task, layout=layout, distractors=distractors, seed=seed)
        rng = np.random.default_rng([seed, task, 3])
        target = scene.target()
        for _ in range(POSE_TRIES):
            t = float(rng.uniform(0.0, 20.0))
            e0, n0, _ = scene.start_pose
            te, tn = target.position(t)
            frac = float(rng.uniform(0.0, 0.6))
            e, n = e0 + frac * (te - e0), n0 + frac * (tn - n0)
            heading = math.atan2(tn - n, te - e) + float(
                np.clip(rng.normal(0.0, math.radians(12)), -0.45, 0.45)
            )
            image, truth = renderer.render(scene, (e, n, heading), t)
            seen = truth.target()
            if seen.box is not None and seen.visible_fraction >= MIN_VISIBLE:
                present = {(o.category, o.colour) for o in truth.objects if o.box is not None}
                out.append(Snapshot(task, seed, image, truth, dict(scene.descriptions), present))
                break
        else:
            skipped += 1
    return out, skipped


def _pick_label(result: Any, truth: Any) -> str:
    """What the grounder picked, named by the truth object it overlaps most (for the confusion column)."""
    if result.target is None:
        return "none"
    best, name = 0.0, "background"
    for obj in truth.objects:
        if obj.box is not None:
            overlap = iou(result.target.box, obj.box)
            if overlap > best:
                best, name = overlap, f"{obj.colour} {obj.category}"
    return name if best >= IOU_OK else "background"


# --------------------------------------------------------------------------- sections
def bench_accuracy(grounder: Any, shots: list[Snapshot]) -> tuple[dict, list[dict]]:
    tallies: dict[tuple[int, str], Tally] = defaultdict(Tally)
    timings: list[dict] = []
    for shot in track(shots, description="accuracy", console=console):
        truth_box = shot.truth.target().box
        for kind in INSTRUCTION_TYPES:
            result = grounder.ground(shot.image, shot.descriptions[kind])
            timings.append(result.timings_ms)
            tally = tallies[(shot.task, kind)]
            tally.total += 1
            ok = result.target is not None and iou(result.target.box, truth_box) >= IOU_OK
            tally.correct += ok
            if not ok:
                tally.picks[_pick_label(result, shot.truth)] += 1
    return tallies, timings


def bench_rejection(grounder: Any, shots: list[Snapshot]) -> Tally:
    from grounding_service.parse import parse_description
    from grounding_service.vocabulary import category_matches

    tally = Tally()
    for shot in track(shots, description="rejection", console=console):
        for text in ABSENT_DESCRIPTIONS:
            spec = parse_description(text)
            if any(category_matches(cat, spec.category) and col == spec.colour for cat, col in shot.present):
                continue
            result = grounder.ground(shot.image, text)
            tally.total += 1
            tally.correct += result.target is None
            if result.target is not None:
                tally.picks[f"{text} -> {_pick_label(result, shot.truth)}"] += 1
    return tally


def _yolo_boxes(path: Path, width: int, height: int) -> list[tuple[int, tuple[float, float, float, float]]]:
    boxes = []
    for line in path.read_text().split("\n"):
        parts = line.split()
        if len(parts) == 5:
            cls, cx, cy, w, h = int(parts[0]), *map(float, parts[1:])
            boxes.append(
                (
                    cls,
                    (
                        (cx - w / 2) * width,
                        (cy - h / 2) * height,
                        (cx + w / 2) * width,
                        (cy + h / 2) * height,
                    ),
                )
            )
    return boxes


def bench_realworld(grounder: Any) -> dict[str, Counter] | str:
    import cv2

    images_dir, labels_dir = REALWORLD / "images", REALWORLD / "labels"
    if not images_dir.is_dir() or not labels_dir.is_dir():
        return f"skipped: {REALWORLD.resolve()} is absent"
    counts: dict[str, Counter] = {q: Counter() for q in REAL_QUERIES}
    files = sorted(images_dir.glob("*.jpg")) + sorted(images_dir.glob("*.png"))
    for path in track(files, description="real photographs", console=console):
        image = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        label = labels_dir / f"{path.stem}.txt"
        boxes = _yolo_boxes(label, image.shape[1], image.shape[0]) if label.is_file() else []
        for query, cls in REAL_QUERIES.items():
            wanted = [b for c, b in boxes if c == cls]
            result = grounder.ground(image, query)
            c = counts[query]
            if not wanted:
                c["absent"] += 1
                c["tn" if result.target is None else "fp_absent"] += 1
            else:
                c["present"] += 1
                if result.target is None:
                    c["fn"] += 1
                elif max(iou(result.target.box, b) for b in wanted) >= IOU_OK:
                    c["tp"] += 1
                else:
                    c["fp_wrong"] += 1
    return counts


def latency_table(timings: list[dict]) -> Table:
    table = Table("stage", "median (ms)", "p90 (ms)", title=f"latency at 640x480 ({len(timings)} calls)")
    for stage in ("prompts", "detect", "filter", "verify", "state", "total"):
        values = np.array([t[stage] for t in timings])
        table.add_row(stage, f"{np.median(values):.3f}", f"{np.percentile(values, 90):.3f}")
    return table


# --------------------------------------------------------------------------- report
def accuracy_table(tallies: dict, title: str) -> Table:
    table = Table("task", *INSTRUCTION_TYPES, "all", title=title)
    names = {1: "1 magenta floating marker", 2: "2 large green buoy", 3: "3 yellow patrol boat"}
    for task in (1, 2, 3):
        cells = [tallies[(task, k)] for k in INSTRUCTION_TYPES]
        total = Tally(sum(c.correct for c in cells), sum(c.total for c in cells))
        table.add_row(names[task], *(f"{c.rate:.1%} ({c.total})" for c in cells), f"{total.rate:.1%}")
    per_type = [
        Tally(sum(tallies[(t, k)].correct for t in (1, 2, 3)), sum(tallies[(t, k)].total for t in (1, 2, 3)))
        for k in INSTRUCTION_TYPES
    ]
    table.add_row("all tasks", *(f"{c.rate:.1%}" for c in per_type), "", style="bold")
    return table


def realworld_table(counts: dict[str, Counter]) -> Table:
    table = Table(
        "description",
        "present",
        "TP",
        "FP (wrong box)",
        "FN",
        "absent",
        "FP (absent)",
        "precision",
        "recall",
        title=f"real photographs ({REALWORLD.name}, IoU >= {IOU_OK})",
    )
    total: Counter = Counter()
    for query, c in [*counts.items(), ("all", None)]:
        c = total if c is None else c
        if query != "all":
            total.update(c)
        fp = c["fp_wrong"] + c["fp_absent"]
        precision = c["tp"] / (c["tp"] + fp) if c["tp"] + fp else float("nan")
        recall = c["tp"] / c["present"] if c["present"] else float("nan")
        table.add_row(
            query,
            str(c["present"]),
            str(c["tp"]),
            str(c["fp_wrong"]),
            str(c["fn"]),
            str(c["absent"]),
            str(c["fp_absent"]),
            f"{precision:.1%}",
            f"{recall:.1%}",
        )
    return table


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, indent=2, default=str)
    os.replace(tmp, path)


def main(
    seeds: Annotated[int, typer.Option(min=1, help="Seeds per task (>= 20 for the reported figures).")] = 20,
    backend: Annotated[str, typer.Option(help="lite or hf.")] = "lite",
    config: Annotated[Path | None, typer.Option(help="GroundingConfig YAML/JSON.")] = None,
    layout: Annotated[str, typer.Option(help="Scene layout.")] = "A",
    distractors: Annotated[
        str, typer.Option(help="Exp-3 distractor set: none|colour|shape|semantic|all.")
    ] = "all",
    section: Annotated[
        list[str] | None, typer.Option(help="accuracy|rejection|realworld|latency (repeatable).")
    ] = None,
    filtering: Annotated[bool, typer.Option(help="Harbour-aware filtering (Exp-5 ablation switch).")] = True,
    verification: Annotated[bool, typer.Option(help="Semantic verification (Exp-5 ablation switch).")] = True,
    out: Annotated[Path | None, typer.Option(help="Also write the figures as JSON here.")] = None,
    show_misses: Annotated[bool, typer.Option(help="List what was picked instead, per cell.")] = False,
) -> None:
    """Run the grounding benchmark and print its tables."""
    import torch

    from grounding_service.cli import build_config
    from grounding_service.pipeline import Grounder

    torch.set_num_threads(1)
    sections = set(section or ("accuracy", "rejection", "realworld", "latency"))
    cfg = build_config(config, backend)
    cfg = cfg.model_copy(update={"filtering": filtering, "semantic_verification": verification})
    grounder = Grounder(cfg)
    grounder.warmup()
    report: dict[str, Any] = {
        "backend": backend,
        "seeds": seeds,
        "layout": layout,
        "distractors": distractors,
        "filtering": filtering,
        "semantic_verification": verification,
    }
    timings: list[dict] = []
    if sections & {"accuracy", "rejection", "latency"}:
        shots, skipped = snapshots(seeds, layout, distractors)
        report["snapshots"], report["skipped_seeds"] = len(shots), skipped
        if "accuracy" in sections or "latency" in sections:
            tallies, timings = bench_accuracy(grounder, shots)
            title = (
                f"grounding accuracy, {backend}, layout {layout}, distractors {distractors}, "
                f"{len(shots)} snapshots ({skipped} seeds without a view of the target)"
            )
            console.print(accuracy_table(tallies, title))
            report["accuracy"] = {f"{t}/{k}": [v.correct, v.total] for (t, k), v in tallies.items()}
            if show_misses:
                for (task, kind), tally in sorted(tallies.items()):
                    if tally.picks:
                        console.print(
                            f"task {task} {kind}: "
                            + ", ".join(f"{n} x{c}" for n, c in tally.picks.most_common())
                        )
        if "rejection" in sections:
            rej = bench_rejection(grounder, shots)
            table = Table(
                "descriptions", "no target", "rate", title="rejection of absent objects (goal >= 95 %)"
            )
            table.add_row(str(rej.total), str(rej.correct), f"{rej.rate:.1%}")
            console.print(table)
            report["rejection"] = [rej.correct, rej.total]
            if show_misses and rej.picks:
                console.print(", ".join(f"{n} x{c}" for n, c in rej.picks.most_common()))
    if "realworld" in sections:
        counts = bench_realworld(grounder)
        if isinstance(counts, str):
            console.print(f"real photographs: {counts}")
            report["realworld"] = counts
        else:
            console.print(realworld_table(counts))
            report["realworld"] = {q: dict(c) for q, c in counts.items()}
    if "latency" in sections and timings:
        console.print(latency_table(timings))
        report["latency_ms"] = {
            s: {
                "median": float(np.median([t[s] for t in timings])),
                "p90": float(np.percentile([t[s] for t in timings], 90)),
            }
            for s in timings[0]
        }
    if out is not None:
        _write_json(out, report)


if __name__ == "__main__":
    from services.errors import SGNavError

    try:
        typer.run(main)
    except SGNavError as error:
        console.print(f"[red]error:[/] {error}")
        sys.exit(2)
