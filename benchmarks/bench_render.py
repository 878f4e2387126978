"""Camera render speed (issue goal: median <= 10 ms at 640x480 and <= 3 ms at 320x240, one core).

Each row renders frames along approach paths (the ASV driving from the start pose towards each
task's target, so objects grow, get cropped and occlude one another) in every layout with all
distractors, and reports the median and 90th percentile over frames of the wall time of
``Renderer.render`` (frame and ground truth), and of ``truth_only``. OpenCV runs on one thread.
Each scene's path is rendered ``--repeats`` times: "all" columns count every call (including
waits for a core when the machine is busy), "best" columns take each frame's fastest call (its
own cost).

    .venv/bin/python benchmarks/bench_render.py [--frames 240] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from sim_service.camera import CameraConfig
from sim_service.render import Renderer
from sim_service.world import Pose, Scene, build_scene

RESOLUTIONS = ((640, 480), (320, 240), (84, 84))


def approach(scene: Scene, frames: int) -> list[Pose]:
    """Poses from the start pose to 6 m short of the target, facing it."""
    e0, n0, _ = scene.start_pose
    te, tn = scene.target().position()
    length = math.hypot(te - e0, tn - n0) - 6.0
    heading = math.atan2(tn - n0, te - e0)
    return [
        (e0 + s * math.cos(heading), n0 + s * math.sin(heading), heading + 0.15 * math.sin(s / 4))
        for s in np.linspace(0.0, length, frames)
    ]


def measure(
    width: int, height: int, frames: int, repeats: int, truth_only: bool
) -> tuple[list[float], list[float]]:
    """Wall times (s) of every call, and each frame's fastest call.

    As in an episode, one scene's frames are rendered in sequence; each scene's approach path is
    run ``repeats`` times, so a frame's repeats are spread over time.
    """
    every, best = [], []
    for layout in "ABCD":
        for task in (1, 2, 3):
            scene = build_scene(task, layout, "all", seed=task)
            renderer = Renderer(CameraConfig(width=width, height=height))
            renderer.render(scene, scene.start_pose)  # per-episode precompute, not timed
            call = renderer.truth_only if truth_only else renderer.render
            poses = approach(scene, max(frames // 12, 1))
            times = np.zeros((repeats, len(poses)))
            for r in range(repeats):
                for k, pose in enumerate(poses):
                    t0 = time.perf_counter()
                    call(scene, pose, 0.1 * k)
                    times[r, k] = time.perf_counter() - t0
            every += times.ravel().tolist()
            best += times.min(axis=0).tolist()
    return every, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=240, help="frames per resolution")
    parser.add_argument("--repeats", type=int, default=5, help="renders of each frame")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    table = Table(title="Renderer.render (frame + ground truth) and truth_only, ms per frame, one core")
    for column in ("resolution", "call", "median (all)", "p90 (all)", "median (best)", "p90 (best)", "goal"):
        table.add_column(column, justify="right")
    goals = {(640, 480): "<= 10", (320, 240): "<= 3"}
    for width, height in RESOLUTIONS:
        for truth_only in (False, True):
            every, best = measure(width, height, args.frames, args.repeats, truth_only)
            ms = [
                1000 * np.median(every),
                1000 * np.percentile(every, 90),
                1000 * np.median(best),
                1000 * np.percentile(best, 90),
            ]
            table.add_row(
                f"{width}x{height}",
                "truth_only" if truth_only else "render",
                *(f"{v:.2f}" for v in ms),
                "" if truth_only else goals.get((width, height), ""),
            )
    Console(width=120).print(table)


if __name__ == "__main__":
    main()
