"""Per-call times of the lite grounding backend and of the whole five-stage refresh, on one core.

    .venv/bin/python benchmarks/bench_lite.py [--frames 30] [--repeats 3] [--core 0]

Frames are distinct simulator renders of the three tasks with all Exp-3 distractors present (Layout A,
evaluation seeds), seen from each scene's start pose towards its target, at 640x480 and, downscaled,
at 320x240. The process is pinned to one CPU core and torch to one thread; the grounder is warmed up
first. Every timed call sees a frame other than the previous few (the backend's per-frame memo never
hits), so each ``Grounder.ground`` is a full refresh. Prints one table: median and p95 of the calling
thread's CPU time (the figure that counts when other processes share the core) and of wall-clock
time per call, the goal where there is one, and the 1-minute load average at the start and end of
each row's measurement.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

#: Goals of issue 12 on thread CPU time: (median, p95) ms of a full refresh per resolution.
GOALS_MS = {(640, 480): (5.0, 10.0), (320, 240): (3.0, None)}
#: Evaluation seeds (sgnav.evaluation starts there); the lite models never train on them.
SEED_BASE = 1_000_000


def _frames(count: int) -> list[tuple[object, str]]:
    import math

    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import TASK_DESCRIPTIONS, build_scene

    renderer = Renderer(CameraConfig())
    frames = []
    for k in range(count):
        task = 1 + k % 3
        scene = build_scene(task, "A", "all", seed=SEED_BASE + k)
        e, n, _ = scene.start_pose
        te, tn = scene.target().position(0.0)
        image, _ = renderer.render(scene, (e, n, math.atan2(tn - n, te - e)), 0.0)
        frames.append((image, TASK_DESCRIPTIONS[task]))
    return frames


def _percentile(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--frames", type=int, default=30, help="distinct rendered frames (tasks cycle 1, 2, 3)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="passes over the frames")
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin the process to")
    args = parser.parse_args()
    os.sched_setaffinity(0, {args.core})

    import cv2
    import torch
    from rich.console import Console
    from rich.table import Table

    from grounding_service.config import GroundingConfig
    from grounding_service.lite.backend import RECENT_FRAMES, LiteBackend
    from grounding_service.parse import parse_description
    from grounding_service.pipeline import Grounder

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    config = GroundingConfig()
    backend = LiteBackend(config)
    grounder = Grounder(config, backend)
    grounder.warmup()
    base = _frames(max(args.frames, RECENT_FRAMES + 2))
    sets = {
        (640, 480): base,
        (320, 240): [(cv2.resize(i, (320, 240), interpolation=cv2.INTER_AREA), d) for i, d in base],
    }
    rows: list[tuple[str, tuple[int, int], list[float], list[float], float, float]] = []

    def measure(name: str, size: tuple[int, int], call) -> None:
        load_start = os.getloadavg()[0]
        cpu, wall = [], []
        frames = sets[size]
        for image, description in frames[:3]:  # warm-up at this size (first-call allocations)
            call(image.copy(), description)
        for _ in range(args.repeats):
            for image, description in frames:
                start, start_cpu = time.perf_counter(), time.thread_time()
                call(image, description)
                wall.append((time.perf_counter() - start) * 1e3)
                cpu.append((time.thread_time() - start_cpu) * 1e3)
        rows.append((name, size, cpu, wall, load_start, os.getloadavg()[0]))

    prompts = {d: grounder.prompts.build(parse_description(d)) for _, d in base}
    for size in sets:
        measure("Grounder.ground: full refresh", size, lambda i, d: grounder.ground(i, d, "bench"))
        measure("  backend.instances (detector)", size, lambda i, d: backend.instances(i))
        measure(
            "  backend.detect (detector + crop model)",
            size,
            lambda i, d: backend.detect(i, list(prompts[d].positive), list(prompts[d].negative)),
        )

    table = Table(title=f"lite backend, {len(base)} distinct frames x {args.repeats}, one core ({args.core})")
    for column in (
        "call",
        "frame",
        "calls",
        "CPU median ms",
        "CPU p95 ms",
        "wall median ms",
        "wall p95 ms",
        "goal (CPU)",
        "met",
        "load avg start/end",
    ):
        table.add_column(column, justify="left" if column in ("call", "frame") else "right")
    for name, size, cpu, wall, load_start, load_end in rows:
        goal, met = "-", "-"
        if name.startswith("Grounder") and size in GOALS_MS:
            median_goal, p95_goal = GOALS_MS[size]
            goal = f"median <= {median_goal:g}" + (f", p95 <= {p95_goal:g}" if p95_goal else "")
            ok = statistics.median(cpu) <= median_goal and (
                p95_goal is None or _percentile(cpu, 95) <= p95_goal
            )
            met = "yes" if ok else "NO"
        table.add_row(
            name,
            f"{size[0]}x{size[1]}",
            str(len(cpu)),
            f"{statistics.median(cpu):.2f}",
            f"{_percentile(cpu, 95):.2f}",
            f"{statistics.median(wall):.2f}",
            f"{_percentile(wall, 95):.2f}",
            goal,
            met,
            f"{load_start:.2f} / {load_end:.2f}",
        )
    Console(width=200).print(table)
    print(f"machine cores: {os.cpu_count()}; torch threads: {torch.get_num_threads()}")


if __name__ == "__main__":
    main()
