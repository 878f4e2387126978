"""Grounding benchmark: accuracy, rejection, the description suite, real photographs and speed (issue 12).

Usage::

    python benchmarks/bench_grounding.py --seeds 20                 # every section, lite backend
    python benchmarks/bench_grounding.py --seeds 5 --section speed --backend hf

Sections (scenes are Layout A with every Exp-3 distractor, on evaluation seeds from 1,000,000 up,
which the lite models never train on):
  accuracy   per task x instruction type (paper Table 5), from the start pose and on the approach,
             on ``paper`` and ``randomised`` scenes; correct = selected box IoU >= 0.5 with the
             instructed target's truth box. Start view: the episode's start position, facing the
             target when the start heading does not show it (randomised starts may face away).
             Approach view: 30-70 % of the way to the target, facing it (+- 8 deg). Episode views
             (``--episode-every N``, default 20): every N steps of an episode the protocol's shipped
             seed-0 Oracle drives, where the target shows; the side-on, close and crowded views that
             episodes' refreshes see. Out-of-view views: the same steps with no part of the target in
             the frame; correct = no target (as STA counts them).
  rejection  descriptions of objects absent from the scene, on the start and approach views; correct =
             no target.
  suite      the public description suite (grounding_service/data/description_suite.yaml) on seeded
             randomised Exp-3 scenes: each entry on ``--suite-seeds`` scenes, seen on the approach to
             its instructed object (the task's target, or the scene objects its spec names, any one of
             them); absent entries are correct when nothing is grounded.
  realworld  ../shared/realworld/floating-buoys photographs (read in place, never copied): "the red
             buoy", "the green buoy", "the white buoy", "the black buoy" per image; precision and
             recall against the YOLO labels at IoU >= 0.5 (no target is correct where the class is
             absent). The pipeline runs with its default thresholds, chosen on renders only, and
             without a camera calibration (the photographs' camera has none).
  camera     the start and approach views again under a real camera's conditions (white-balance
             casts, exposure, haze, sensor noise, JPEG, defocus; CAMERA_CONDITIONS), all five
             wordings: how far accuracy falls from the renders as drawn. No goal; it is the part of
             the renders-to-cameras gap a render can show.
  speed      thread CPU time of a full refresh (``Grounder.ground`` on a frame not seen before) at
             640x480 and 320x240, one core, after warm-up; the load average beside it.

Everything ends in one summary table with the goals. Ground truth is read here, for scoring only;
the grounder sees pixels and words.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import track
from rich.table import Table

from services.files import atomic_write_text
from services.geometry import iou
from sim_service import seeds as seed_ranges

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT / ".." / "shared"
REALWORLD = SHARED / "realworld" / "floating-buoys"
SUITE = ROOT / "grounding_service" / "data" / "description_suite.yaml"

#: Scenes are drawn from the evaluation seed range (``sim_service.seeds.EVALUATION``), which nothing
#: trained or tuned ever sees; ``--split validation`` draws them from the validation range instead,
#: for looking into failures while developing. The suite's scenes start SUITE_SEED_OFFSET further on.
SPLITS = {"evaluation": seed_ranges.EVALUATION.start, "validation": seed_ranges.VALIDATION.start}
SUITE_SEED_OFFSET = 5_000
#: The camera section's conditions: per-channel gains of a white-balance error about 2,000 K either
#: way, exposure one stop under and about half a stop over, haze as a blend with a light grey,
#: sensor noise (sigma, 8-bit units), JPEG quality and defocus (Gaussian sigma, pixels).
CAMERA_CONDITIONS: dict[str, tuple[str, Any]] = {
    "as rendered": ("none", None),
    "cool cast (R x0.75, B x1.2)": ("gains", (0.75, 1.0, 1.2)),
    "warm cast (R x1.2, B x0.75)": ("gains", (1.2, 1.0, 0.75)),
    "under-exposed (x0.5)": ("gains", (0.5, 0.5, 0.5)),
    "over-exposed (x1.5)": ("gains", (1.5, 1.5, 1.5)),
    "haze (40 % grey 200)": ("haze", (0.4, 200.0)),
    "sensor noise (sigma 8)": ("noise", 8.0),
    "JPEG quality 40": ("jpeg", 40),
    "defocus (sigma 1.2 px)": ("blur", 1.2),
}
#: The speed section times renders of this size, and those resized to the goal's smaller size.
SPEED_FRAME = (640, 480)
SECTIONS = ("accuracy", "rejection", "suite", "realworld", "camera", "speed")
INSTRUCTION_TYPES = ("seen", "synonym", "attribute", "context", "long")
PROTOCOLS = ("paper", "randomised")
VIEWS = ("start", "approach", "episode", "out-of-view")
#: Episode views: every this many steps of an Oracle episode (the shipped seed-0 Oracle of the
#: protocol drives, so the path does not depend on what the grounder picks).
EPISODE_VIEW_EVERY = 20
TASK_TARGETS = {1: "magenta_floating_marker", 2: "large_green_buoy", 3: "yellow_patrol_boat"}
TASK_NAMES = {1: "1 magenta floating marker", 2: "2 large green buoy", 3: "3 yellow patrol boat"}
#: A view counts when the instructed object shows at least this fraction of itself.
MIN_VISIBLE = 0.5
#: Correct selection: IoU with the truth box at least this.
IOU_OK = 0.5
#: Attempts at drawing an approach viewpoint that sees the object before a seed is skipped.
POSE_TRIES = 8
#: Goals of issue 12.
GOAL_ACCURACY, GOAL_REJECTION, GOAL_SUITE = 0.97, 0.98, 0.97
GOAL_PRECISION, GOAL_RECALL = 0.9, 0.7
GOAL_SPEED_MS = {(640, 480): (5.0, 10.0), (320, 240): (3.0, None)}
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
console = Console(width=160)


@dataclass
class View:
    """One rendered 640x480 view with its truth and the scene's task wordings."""

    protocol: str
    view: str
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


# --------------------------------------------------------------------------- views
def _renderer(camera: Any = None):
    """A renderer for ``camera`` (a CameraConfig; None: the onboard camera's 640x480, 80 deg)."""
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer

    return Renderer(camera or CameraConfig())


def _camera(frame: str, hfov: float) -> Any:
    """The benchmark camera for ``--frame WIDTHxHEIGHT`` and ``--hfov``; a bad value is a usage error."""
    from pydantic import ValidationError

    from sim_service.camera import CameraConfig

    width, sep, height = frame.lower().partition("x")
    if not sep or not width.isdigit() or not height.isdigit():
        raise typer.BadParameter(f"--frame {frame!r}: give WIDTHxHEIGHT in pixels, e.g. 640x480")
    try:
        return CameraConfig(width=int(width), height=int(height), hfov_deg=hfov)
    except ValidationError as error:
        raise typer.BadParameter(f"--frame {frame!r} / --hfov {hfov}: {error.errors()[0]['msg']}") from error


def _visible(truth: Any, object_id: str) -> bool:
    seen = truth.get(object_id)
    return seen.box is not None and seen.visible_fraction >= MIN_VISIBLE


def approach_view(renderer, scene, object_id: str, rng: np.random.Generator):
    """A view 30-70 % of the way from the start towards ``object_id``, facing it; None if none sees it."""
    obj = scene.get(object_id)
    for _ in range(POSE_TRIES):
        t = float(rng.uniform(0.0, 20.0))
        e0, n0, _ = scene.start_pose
        te, tn = obj.position(t)
        frac = float(rng.uniform(0.3, 0.7))
        e, n = e0 + frac * (te - e0), n0 + frac * (tn - n0)
        heading = math.atan2(tn - n, te - e) + float(np.clip(rng.normal(0.0, math.radians(8)), -0.3, 0.3))
        image, truth = renderer.render(scene, (e, n, heading), t)
        if _visible(truth, object_id):
            return image, truth
    return None


def start_view(renderer, scene, object_id: str):
    """The start pose's view, turned towards ``object_id`` when the start heading does not show it."""
    image, truth = renderer.render(scene, scene.start_pose, 0.0)
    if _visible(truth, object_id):
        return image, truth
    e, n, _ = scene.start_pose
    te, tn = scene.get(object_id).position(0.0)
    image, truth = renderer.render(scene, (e, n, math.atan2(tn - n, te - e)), 0.0)
    return (image, truth) if _visible(truth, object_id) else None


def views(
    seeds: int,
    layout: str,
    distractors: str,
    protocols: tuple[str, ...],
    seed_base: int,
    camera: Any = None,
) -> tuple[list[View], Counter]:
    """Start and approach views per protocol, task and seed that see the target; returns (views, skipped)."""
    from sim_service.world import build_scene

    renderer = _renderer(camera)
    out: list[View] = []
    skipped: Counter = Counter()
    jobs = [(p, task, seed) for p in protocols for task in (1, 2, 3) for seed in range(seeds)]
    for protocol, task, seed in track(jobs, description="rendering views", console=console):
        scene = build_scene(
            task, layout=layout, distractors=distractors, seed=seed_base + seed, protocol=protocol
        )
        rng = np.random.default_rng([seed, task, 3])
        for kind, got in (
            ("start", start_view(renderer, scene, scene.target_id)),
            ("approach", approach_view(renderer, scene, scene.target_id, rng)),
        ):
            if got is None:
                skipped[(protocol, kind)] += 1
                continue
            out.append(_view(protocol, kind, task, seed, scene, *got))
    return out, skipped


def _view(protocol: str, kind: str, task: int, seed: int, scene: Any, image: np.ndarray, truth: Any) -> View:
    """A benchmark view of ``scene``'s rendered frame, with the kinds of object it shows."""
    present = {(o.category, o.colour) for o in truth.objects if o.box is not None}
    return View(protocol, kind, task, seed, image, truth, dict(scene.descriptions), present)


def episode_views(
    seeds: int,
    layout: str,
    distractors: str,
    protocols: tuple[str, ...],
    seed_base: int,
    every: int,
    camera: Any = None,
) -> tuple[list[View], Counter]:
    """Views along Oracle episodes, every ``every`` steps after the start, that see the target.

    The start and approach views are two poses an episode passes; on the way the vehicle also sees
    the target from the side, close by and beside look-alikes, which is where episodes' wrong
    refreshes come from. Returns (views, episodes that ended before a view showed the target)."""
    from control_client.policies import load_policy
    from training.ppo.envs import make_env

    renderer = _renderer(camera)
    out: list[View] = []
    skipped: Counter = Counter()
    jobs = [(p, task, seed) for p in protocols for task in (1, 2, 3) for seed in range(seeds)]
    policies, envs = {}, {}
    for protocol, task, seed in track(jobs, description="episode views", console=console):
        if protocol not in envs:
            policies[protocol] = load_policy("oracle", 0, protocol=protocol)
            envs[protocol] = make_env("oracle", 0, protocol=protocol, layout=layout, distractors=distractors)
        env, policy = envs[protocol], policies[protocol]
        observation, _ = env.reset(seed=seed_base + seed, options={"task": task})
        scene, found, done, step = env.scene, 0, False, 0
        while not done:
            action, _ = policy.predict(observation, deterministic=True)
            observation, _, terminated, truncated, _ = env.step(action)
            done, step = terminated or truncated, step + 1
            if step % every == 0 and not done:
                state = env.dynamics.state
                image, truth = renderer.render(scene, state.pose, state.time_s)
                if _visible(truth, scene.target_id):
                    out.append(_view(protocol, "episode", task, seed, scene, image, truth))
                    found += 1
                elif truth.get(scene.target_id).box is None:
                    # Out of view: right iff nothing is grounded, as STA counts it (a target partly in
                    # view is neither kind).
                    out.append(_view(protocol, "out-of-view", task, seed, scene, image, truth))
        if not found:
            skipped[(protocol, "episode")] += 1
    for env in envs.values():
        env.close()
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
def bench_accuracy(grounder: Any, shots: list[View]) -> dict:
    tallies: dict[tuple[str, str, int, str], Tally] = defaultdict(Tally)
    for shot in track(shots, description="accuracy", console=console):
        truth_box = shot.truth.target().box
        for kind in INSTRUCTION_TYPES:
            result = grounder.ground(shot.image, shot.descriptions[kind])
            tally = tallies[(shot.protocol, shot.view, shot.task, kind)]
            tally.total += 1
            if truth_box is None:  # an out-of-view episode view
                ok = result.target is None
            else:
                ok = result.target is not None and iou(result.target.box, truth_box) >= IOU_OK
            tally.correct += ok
            if not ok:
                tally.picks[_pick_label(result, shot.truth)] += 1
    return tallies


def camera_condition(image: np.ndarray, condition: str, rng: np.random.Generator) -> np.ndarray:
    """``image`` as a camera in ``condition`` (a CAMERA_CONDITIONS key) would have taken it."""
    import cv2

    kind, value = CAMERA_CONDITIONS[condition]
    if kind == "none":
        return image
    if kind == "gains":
        return np.clip(image * np.asarray(value, np.float32), 0, 255).astype(np.uint8)
    if kind == "haze":
        amount, grey = value
        return np.clip((1.0 - amount) * image + amount * grey, 0, 255).astype(np.uint8)
    if kind == "noise":
        return np.clip(image + rng.normal(0.0, value, image.shape), 0, 255).astype(np.uint8)
    if kind == "jpeg":
        _, data = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, value])
        return np.ascontiguousarray(cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1])
    return cv2.GaussianBlur(image, (0, 0), value)


def bench_camera(grounder: Any, shots: list[View]) -> dict[str, dict[tuple[str, int], Tally]]:
    """Accuracy of the start and approach views under each camera condition, per protocol and task."""
    rng = np.random.default_rng(0)
    out: dict[str, dict[tuple[str, int], Tally]] = {}
    jobs = [(condition, shot) for condition in CAMERA_CONDITIONS for shot in shots]
    for condition, shot in track(jobs, description="camera conditions", console=console):
        image = camera_condition(shot.image, condition, rng)
        truth_box = shot.truth.target().box
        tally = out.setdefault(condition, defaultdict(Tally))[(shot.protocol, shot.task)]
        for kind in INSTRUCTION_TYPES:
            result = grounder.ground(image, shot.descriptions[kind])
            tally.total += 1
            tally.correct += result.target is not None and iou(result.target.box, truth_box) >= IOU_OK
    return out


def camera_table(results: dict[str, dict[tuple[str, int], Tally]], protocols: tuple[str, ...]) -> Table:
    columns = [f"{p} task {t}" for p in protocols for t in (1, 2, 3)]
    table = Table(
        "camera condition", *columns, "all", title="accuracy under camera conditions (start, approach)"
    )
    for condition, tallies in results.items():
        cells = [tallies[(p, t)] for p in protocols for t in (1, 2, 3)]
        total = Tally(sum(c.correct for c in cells), sum(c.total for c in cells))
        table.add_row(condition, *(f"{c.rate:.1%}" for c in cells), f"{total.rate:.1%}")
    return table


def bench_rejection(grounder: Any, shots: list[View]) -> Tally:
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


def suite_objects(entry: dict, scene: Any) -> list[str]:
    """Ids of the scene objects a suite entry instructs: the task's target, else those its spec names."""
    from grounding_service.vocabulary import category_matches

    if entry.get("task"):
        return [TASK_TARGETS[int(entry["task"])]]
    want = entry["expect"]
    hits = [
        o
        for o in scene.objects
        if category_matches(o.category, want.get("category")) and want.get("colour") in (None, o.colour)
    ]
    if want.get("size") in ("large", "small") and hits:
        extreme = (max if want["size"] == "large" else min)(o.size_m for o in hits)
        hits = [o for o in hits if abs(o.size_m - extreme) <= 0.01 * extreme]
    return [o.id for o in hits]


def bench_suite(grounder: Any, seeds: int, layout: str, seed_base: int, camera: Any = None) -> dict:
    """The description suite end to end on seeded randomised Exp-3 scenes; tallies per kind."""
    import yaml

    from sim_service.world import build_scene

    entries = yaml.safe_load(SUITE.read_text(encoding="utf-8"))["descriptions"]
    renderer = _renderer(camera)
    tallies: dict[str, Tally] = defaultdict(Tally)
    misses: list[str] = []
    no_object = 0
    jobs = [(i, j) for j in range(seeds) for i in range(len(entries))]
    scenes: dict[tuple[int, int], Any] = {}
    for i, j in track(jobs, description="description suite", console=console):
        entry = entries[i]
        task = int(entry.get("task") or 1)
        key = (task, j)
        if key not in scenes:
            scenes[key] = build_scene(
                task,
                layout=layout,
                distractors="all",
                seed=seed_base + SUITE_SEED_OFFSET + j,
                protocol="randomised",
            )
        scene = scenes[key]
        rng = np.random.default_rng([i, j, 17])
        absent = entry["expect"] == "none"
        wanted = [] if absent else suite_objects(entry, scene)
        if not absent and not wanted:
            no_object += 1
            continue
        got = approach_view(renderer, scene, wanted[0] if wanted else scene.target_id, rng)
        if got is None:
            no_object += 1
            continue
        image, truth = got
        result = grounder.ground(image, entry["text"])
        tally = tallies[entry["kind"]]
        tally.total += 1
        if absent:
            ok = result.target is None
        else:
            boxes = [truth.get(w).box for w in wanted if truth.get(w).box is not None]
            ok = result.target is not None and max(iou(result.target.box, b) for b in boxes) >= IOU_OK
        tally.correct += ok
        if not ok:
            misses.append(f"[{entry['kind']}] {entry['text']!r} -> {_pick_label(result, truth)}")
    return {"tallies": tallies, "misses": misses, "skipped": no_object}


def bench_speed(grounder: Any, shots: list[View], repeats: int = 2) -> dict:
    """Thread CPU time (ms) of full refreshes on frames not seen just before, at 640x480 and 320x240."""
    import cv2

    frames = [(shot.image, shot.descriptions["seen"]) for shot in shots[:30]]
    out = {}
    for size in GOAL_SPEED_MS:
        batch = [
            (img if img.shape[1] == size[0] else cv2.resize(img, size, interpolation=cv2.INTER_AREA), d)
            for img, d in frames
        ]
        for img, d in batch[:3]:
            grounder.ground(img.copy(), d)
        load_start = os.getloadavg()[0]
        cpu = []
        for _ in range(repeats):
            for img, d in batch:
                start = time.thread_time()
                grounder.ground(img, d, "speed")
                cpu.append((time.thread_time() - start) * 1e3)
        out[size] = {
            "median": float(np.median(cpu)),
            "p95": float(np.percentile(cpu, 95)),
            "calls": len(cpu),
            "load": (load_start, os.getloadavg()[0]),
        }
    return out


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


#: Where a labelled real-photo object is lost, in pipeline order (``bench_realworld``'s losses).
REALWORLD_LOSSES = (
    "found (the grounding's box)",
    "no candidate box at IoU >= 0.5",
    "best candidate called background",
    "best candidate given another colour",
    "best candidate named right, not chosen",
)


def _realworld_loss(grounder: Any, image: np.ndarray, box: Any, colour: str, chosen: Any, seen: dict) -> str:
    """Which of REALWORLD_LOSSES one labelled object falls under (the lite backend's candidates)."""
    if chosen is not None and iou(chosen.box, box) >= IOU_OK:
        return REALWORLD_LOSSES[0]
    if "candidates" not in seen:
        seen["candidates"] = grounder.backend.candidates(image)
    boxes, _, outputs, _ = seen["candidates"]
    overlaps = [iou(candidate, box) for candidate in boxes]
    if not overlaps or max(overlaps) < IOU_OK:
        return REALWORLD_LOSSES[1]
    best = int(np.argmax(overlaps))
    backend = grounder.backend
    if int(outputs.p_category[best].argmax()) == len(backend.model.categories) - 1:
        return REALWORLD_LOSSES[2]
    if backend.model.colours[int(outputs.p_colour[best].argmax())] != colour:
        return REALWORLD_LOSSES[3]
    return REALWORLD_LOSSES[4]


def bench_realworld(grounder: Any) -> tuple[dict[str, Counter], Counter | None] | str:
    import cv2

    images_dir, labels_dir = REALWORLD / "images", REALWORLD / "labels"
    if not images_dir.is_dir() or not labels_dir.is_dir():
        return f"skipped: {REALWORLD.resolve()} is absent"
    counts: dict[str, Counter] = {q: Counter() for q in REAL_QUERIES}
    # Per labelled object, where it was lost; the stages are the lite backend's.
    losses: Counter | None = Counter() if hasattr(grounder.backend, "candidates") else None
    files = sorted(images_dir.glob("*.jpg")) + sorted(images_dir.glob("*.png"))
    for path in track(files, description="real photographs", console=console):
        image = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        label = labels_dir / f"{path.stem}.txt"
        boxes = _yolo_boxes(label, image.shape[1], image.shape[0]) if label.is_file() else []
        seen: dict = {}
        for query, cls in REAL_QUERIES.items():
            wanted = [b for c, b in boxes if c == cls]
            result = grounder.ground(image, query)
            if losses is not None:
                colour = query.split()[1]  # "the red buoy" -> red
                for box in wanted:
                    losses[_realworld_loss(grounder, image, box, colour, result.target, seen)] += 1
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
    return counts, losses


def realworld_loss_table(losses: Counter) -> Table:
    table = Table("stage", "objects", "share", title="where the real photographs' labelled objects are lost")
    total = sum(losses.values())
    for stage in REALWORLD_LOSSES:
        table.add_row(stage, str(losses[stage]), f"{losses[stage] / total:.1%}" if total else "-")
    return table


# --------------------------------------------------------------------------- report
def accuracy_table(tallies: dict, protocol: str, view: str) -> Table:
    table = Table("task", *INSTRUCTION_TYPES, "all", title=f"accuracy: {protocol} scenes, {view} views")
    for task in (1, 2, 3):
        cells = [tallies[(protocol, view, task, k)] for k in INSTRUCTION_TYPES]
        total = Tally(sum(c.correct for c in cells), sum(c.total for c in cells))
        table.add_row(TASK_NAMES[task], *(f"{c.rate:.1%} ({c.total})" for c in cells), f"{total.rate:.1%}")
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


def _met(ok: bool | None) -> str:
    return "-" if ok is None else ("yes" if ok else "NO")


def summary_table(report: dict, tallies: dict | None, load: tuple[float, float]) -> Table:
    """Every figure in one table, with its goal."""
    table = Table("measure", "value", "goal", "met", title="grounding benchmark: summary")
    if tallies:
        for protocol in PROTOCOLS:
            for view in VIEWS:
                for task in (1, 2, 3):
                    cells = [tallies[(protocol, view, task, k)] for k in INSTRUCTION_TYPES]
                    if not any(c.total for c in cells):
                        continue
                    worst = min((c.rate, k) for c, k in zip(cells, INSTRUCTION_TYPES, strict=True) if c.total)
                    total = Tally(sum(c.correct for c in cells), sum(c.total for c in cells))
                    weakest = f" (weakest: {worst[1]} {worst[0]:.1%})" if worst[0] < 1.0 else ""
                    table.add_row(
                        f"accuracy {protocol} {view}, task {TASK_NAMES[task]}",
                        f"{total.rate:.1%} of {total.total}{weakest}",
                        f">= {GOAL_ACCURACY:.0%} each type",
                        _met(worst[0] >= GOAL_ACCURACY),
                    )
    if "rejection" in report:
        correct, total = report["rejection"]
        rate = correct / total if total else float("nan")
        table.add_row(
            "absent-object rejection",
            f"{rate:.1%} of {total}",
            f">= {GOAL_REJECTION:.0%}",
            _met(rate >= GOAL_REJECTION),
        )
    if "suite" in report:
        correct, total = report["suite"]["all"]
        rate = correct / total if total else float("nan")
        table.add_row(
            "description suite (randomised Exp-3)",
            f"{rate:.1%} of {total}",
            f">= {GOAL_SUITE:.0%}",
            _met(rate >= GOAL_SUITE),
        )
    real = report.get("realworld")
    if isinstance(real, str):
        table.add_row("real photographs", real, f"P >= {GOAL_PRECISION}, R >= {GOAL_RECALL}", "-")
    elif real:
        c = Counter()
        for counts in real.values():
            c.update(counts)
        fp = c["fp_wrong"] + c["fp_absent"]
        precision = c["tp"] / (c["tp"] + fp) if c["tp"] + fp else float("nan")
        recall = c["tp"] / c["present"] if c["present"] else float("nan")
        table.add_row(
            f"real photographs ({REALWORLD.name}), precision / recall",
            f"{precision:.2f} / {recall:.2f}",
            f"P >= {GOAL_PRECISION}, R >= {GOAL_RECALL}",
            _met(precision >= GOAL_PRECISION and recall >= GOAL_RECALL),
        )
    camera = report.get("camera")
    if camera:
        rates = {c: correct / total for c, (correct, total) in camera.items() if total}
        worst = min(rates, key=rates.get)
        table.add_row(
            "camera conditions (start, approach): as rendered / worst",
            f"{rates['as rendered']:.1%} / {rates[worst]:.1%} ({worst})",
            "(no goal)",
            "-",
        )
    for size, figures in (report.get("speed_ms") or {}).items():
        median_goal, p95_goal = GOAL_SPEED_MS[tuple(int(v) for v in size.split("x"))]
        ok = figures["median"] <= median_goal and (p95_goal is None or figures["p95"] <= p95_goal)
        table.add_row(
            f"full refresh {size}, thread CPU (load avg {figures['load'][0]:.2f} / {figures['load'][1]:.2f})",
            f"median {figures['median']:.2f} ms, p95 {figures['p95']:.2f} ms",
            f"median <= {median_goal:g} ms" + (f", p95 <= {p95_goal:g} ms" if p95_goal else ""),
            _met(ok),
        )
    cores = os.cpu_count()
    table.caption = (
        f"load average (1 min) at start / end of the run: {load[0]:.2f} / {load[1]:.2f}; {cores} cores"
    )
    return table


def main(
    seeds: Annotated[
        int, typer.Option(min=1, help="Seeds per task and protocol (>= 20 for reported figures).")
    ] = 20,
    suite_seeds: Annotated[int, typer.Option(min=1, help="Scenes per description-suite entry.")] = 2,
    backend: Annotated[str, typer.Option(help="lite or hf.")] = "lite",
    config: Annotated[Path | None, typer.Option(help="GroundingConfig YAML/JSON.")] = None,
    layout: Annotated[str, typer.Option(help="Scene layout.")] = "A",
    distractors: Annotated[
        str, typer.Option(help="Exp-3 distractor set: none|colour|shape|semantic|all.")
    ] = "all",
    protocol: Annotated[
        list[str] | None, typer.Option(help="paper|randomised (repeatable; default both).")
    ] = None,
    section: Annotated[
        list[str] | None,
        typer.Option(help="accuracy|rejection|suite|realworld|camera|speed (repeatable; default all)."),
    ] = None,
    filtering: Annotated[bool, typer.Option(help="Harbour-aware filtering (Exp-5 ablation switch).")] = True,
    verification: Annotated[bool, typer.Option(help="Semantic verification (Exp-5 ablation switch).")] = True,
    core: Annotated[int | None, typer.Option(help="Pin the benchmark to this CPU core (speed figures).")] = 0,
    out: Annotated[Path | None, typer.Option(help="Also write the figures as JSON here.")] = None,
    show_misses: Annotated[bool, typer.Option(help="List what was picked instead, per cell.")] = False,
    split: Annotated[
        str, typer.Option(help="Scene seeds: evaluation (reported figures) or validation (development).")
    ] = "evaluation",
    episode_every: Annotated[
        int,
        typer.Option(
            min=0, help="Accuracy also on views every N steps of Oracle episodes (0: start, approach only)."
        ),
    ] = EPISODE_VIEW_EVERY,
    frame: Annotated[
        str,
        typer.Option(
            help="Rendered frame WIDTHxHEIGHT for the accuracy, rejection and suite sections (another "
            "camera's aspect: 640x360, 480x640); speed always times 640x480 and 320x240 frames."
        ),
    ] = "640x480",
    hfov: Annotated[
        float, typer.Option(help="Horizontal field of view of the rendered frames (deg).")
    ] = 80.0,
) -> None:
    """Run the grounding benchmark and print its tables, then one summary table."""
    import cv2
    import torch

    from grounding_service.cli import build_config
    from grounding_service.pipeline import Grounder

    if core is not None:
        os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    load_start = os.getloadavg()[0]
    if split not in SPLITS:
        raise typer.BadParameter(f"--split {split!r}: use one of {', '.join(SPLITS)}")
    seed_base = SPLITS[split]
    camera = _camera(frame, hfov)
    sections = set(section or SECTIONS)
    if sections - set(SECTIONS):
        raise typer.BadParameter(f"--section {sorted(sections - set(SECTIONS))}: use {', '.join(SECTIONS)}")
    protocols = tuple(protocol or PROTOCOLS)
    cfg = build_config(config, backend)
    cfg = cfg.model_copy(update={"filtering": filtering, "semantic_verification": verification})
    if cfg.camera is not None:  # the renders' camera is calibrated: its field of view is --hfov
        cfg = cfg.model_copy(update={"camera": cfg.camera.model_copy(update={"hfov_deg": camera.hfov_deg})})
    grounder = Grounder(cfg)
    grounder.warmup()
    report: dict[str, Any] = {
        "backend": backend,
        "seeds": seeds,
        "split": split,
        "seed_base": seed_base,
        "layout": layout,
        "distractors": distractors,
        "protocols": list(protocols),
        "filtering": filtering,
        "semantic_verification": verification,
        "frame": [camera.width, camera.height],
        "hfov_deg": camera.hfov_deg,
    }
    tallies = None
    shots: list[View] = []
    if sections & {"accuracy", "rejection", "camera", "speed"}:
        shots, skipped = views(seeds, layout, distractors, protocols, seed_base, camera)
        report["views"], report["skipped_views"] = (
            len(shots),
            {f"{p}/{v}": n for (p, v), n in skipped.items()},
        )
        console.print(f"{len(shots)} views; without a view of the target: {dict(skipped) or 'none'}")
    if "accuracy" in sections:
        accuracy_shots = shots
        if episode_every:
            along, missed = episode_views(
                seeds, layout, distractors, protocols, seed_base, episode_every, camera
            )
            accuracy_shots = shots + along
            report["episode_views"], report["episodes_without_a_view"] = (
                len(along),
                {f"{p}/{v}": n for (p, v), n in missed.items()},
            )
            console.print(f"{len(along)} episode views; episodes without one: {dict(missed) or 'none'}")
        tallies = bench_accuracy(grounder, accuracy_shots)
        for p in protocols:
            for v in VIEWS:
                console.print(accuracy_table(tallies, p, v))
        report["accuracy"] = {"/".join(map(str, k)): [t.correct, t.total] for k, t in tallies.items()}
        if show_misses:
            for key, tally in sorted(tallies.items()):
                if tally.picks:
                    console.print(f"{key}: " + ", ".join(f"{n} x{c}" for n, c in tally.picks.most_common()))
    if "rejection" in sections:
        rej = bench_rejection(grounder, shots)
        report["rejection"] = [rej.correct, rej.total]
        if show_misses and rej.picks:
            console.print("rejection misses: " + ", ".join(f"{n} x{c}" for n, c in rej.picks.most_common()))
    if "suite" in sections:
        suite = bench_suite(grounder, suite_seeds, layout, seed_base, camera)
        table = Table(
            "kind", "correct", "rate", title=f"description suite, {suite_seeds} randomised Exp-3 scenes each"
        )
        for kind, t in sorted(suite["tallies"].items()):
            table.add_row(kind, f"{t.correct}/{t.total}", f"{t.rate:.1%}")
        console.print(table)
        total = Tally(
            sum(t.correct for t in suite["tallies"].values()), sum(t.total for t in suite["tallies"].values())
        )
        report["suite"] = {
            "all": [total.correct, total.total],
            "kinds": {k: [t.correct, t.total] for k, t in suite["tallies"].items()},
            "skipped": suite["skipped"],
        }
        if show_misses:
            console.print("suite misses:\n" + "\n".join(suite["misses"]))
    if "realworld" in sections:
        # The photographs' camera is not calibrated: sizes are compared along the estimated horizon.
        real = bench_realworld(Grounder(cfg.model_copy(update={"camera": None}), grounder.backend))
        if isinstance(real, str):
            report["realworld"] = real
        else:
            counts, losses = real
            console.print(realworld_table(counts))
            report["realworld"] = {q: dict(c) for q, c in counts.items()}
            if losses is not None:
                console.print(realworld_loss_table(losses))
                report["realworld_losses"] = {stage: losses[stage] for stage in REALWORLD_LOSSES}
    if "camera" in sections:
        conditions = bench_camera(grounder, [shot for shot in shots if shot.view in ("start", "approach")])
        console.print(camera_table(conditions, protocols))
        report["camera"] = {
            condition: [sum(t.correct for t in tallies.values()), sum(t.total for t in tallies.values())]
            for condition, tallies in conditions.items()
        }
        report["camera_cells"] = {
            condition: {f"{p}/{t}": [c.correct, c.total] for (p, t), c in tallies.items()}
            for condition, tallies in conditions.items()
        }
    if "speed" in sections and (camera.width, camera.height) != SPEED_FRAME:
        width, height = SPEED_FRAME
        console.print(f"speed skipped: it times {width}x{height} renders, not --frame {frame}")
    elif "speed" in sections and shots:
        speed = bench_speed(grounder, shots)
        report["speed_ms"] = {f"{w}x{h}": v for (w, h), v in speed.items()}
    console.print(summary_table(report, tallies, (load_start, os.getloadavg()[0])))
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(report, indent=2, default=str))


if __name__ == "__main__":
    from services.errors import SGNavError

    try:
        typer.run(main)
    except SGNavError as error:
        console.print(f"[red]error:[/] {error}")
        sys.exit(2)
