"""Per-call times of the lite grounding backend and of the whole five-stage refresh, on one core.

    .venv/bin/python benchmarks/bench_lite.py [--frames 30] [--repeats 5] [--core 0]

Frames are simulator renders (640x480) of the three tasks with all Exp-3 distractors present,
seen from each scene's start pose. The process is pinned to one CPU core and torch to one thread.
Prints a table of median / p90 / mean wall-clock milliseconds per call, and the median CPU time
of the calling thread (the figure that counts when other processes share the core).

``--batch-sizes 1,2,3,4,8`` adds a table of the instance detector's forward pass over a batch of
frames, per frame, as one call grounding the refresh frames of several training envs at once would
run it (the policies issue's batched grounding): how much one call saves against one call a frame.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time


def _frames(count: int) -> list[tuple[object, str]]:
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import TASK_DESCRIPTIONS, build_scene

    renderer = Renderer(CameraConfig())
    frames = []
    for k in range(count):
        task = 1 + k % 3
        scene = build_scene(task, "A", "all", seed=k)
        image, _ = renderer.render(scene, scene.start_pose, 0.0)
        frames.append((image, TASK_DESCRIPTIONS[task]))
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="rendered frames (tasks cycle 1, 2, 3)")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per frame")
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin the process to")
    parser.add_argument(
        "--batch-sizes", default="", help="comma list: also time the detector's forward pass at these batches"
    )
    args = parser.parse_args()
    os.sched_setaffinity(0, {args.core})

    import cv2
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from grounding_service.config import GroundingConfig
    from grounding_service.lite.backend import LiteBackend
    from grounding_service.lite.proposals import propose
    from grounding_service.parse import parse_description
    from grounding_service.pipeline import Grounder

    cv2.setNumThreads(1)
    config = GroundingConfig()
    backend = LiteBackend(config)
    grounder = Grounder(config, backend)
    grounder.warmup()
    frames = _frames(args.frames)
    times: dict[str, list[float]] = {}

    cpu_times: dict[str, list[float]] = {}

    def timed(name: str, call, *args):
        start, start_cpu = time.perf_counter(), time.thread_time()
        out = call(*args)
        times.setdefault(name, []).append((time.perf_counter() - start) * 1e3)
        cpu_times.setdefault(name, []).append((time.thread_time() - start_cpu) * 1e3)
        return out

    proposal_counts, scored_counts = [], []
    for image, description in frames:
        prompts = grounder.prompts.build(parse_description(description))
        positive, negative = list(prompts.positive), list(prompts.negative)
        for _ in range(args.repeats):
            result = timed("proposals (propose)", propose, image, backend.settings.proposals)
            proposal_counts.append(len(result.proposals))
            backend._recent.clear()  # time the crop model itself, not the per-frame memo
            scored = timed("proposals + crop model, two stages", backend.candidates, image)
            scored_counts.append(len(scored[0]))
            backend._recent.clear()
            b_pos, _ = timed("backend.detect", backend.detect, image, positive, negative)
            kept = [d.box for d in b_pos][:5]
            timed("backend.verify (<= 5 boxes, after detect)", backend.verify, image, kept, positive)
            timed("backend.embed_text (P+ and P-)", backend.embed_text, positive + negative)
            backend._recent.clear()
            out = timed("Grounder.ground: full refresh", grounder.ground, image, description, "bench")
            for stage, ms in out.timings_ms.items():
                times.setdefault(f"  stage {stage} (reported)", []).append(ms)

    table = Table(
        title=f"lite backend, {len(frames)} frames x {args.repeats}, 640x480, one core ({args.core})"
    )
    for column in ("call", "median ms", "p90 ms", "mean ms", "median CPU ms"):
        table.add_column(column, justify="left" if column == "call" else "right")
    for name, values in times.items():
        cpu = cpu_times.get(name)
        table.add_row(
            name,
            f"{statistics.median(values):.2f}",
            f"{np.percentile(values, 90):.2f}",
            f"{statistics.fmean(values):.2f}",
            f"{statistics.median(cpu):.2f}" if cpu else "-",
        )
    Console().print(table)
    print(
        f"proposals per frame: median {statistics.median(proposal_counts):.0f}, max {max(proposal_counts)}; "
        f"scored boxes (with refinements): median {statistics.median(scored_counts):.0f}, "
        f"max {max(scored_counts)}"
    )
    if args.batch_sizes:
        Console().print(_detector_batches(backend, frames, [int(b) for b in args.batch_sizes.split(",")]))
    print(f"load average during the run: {os.getloadavg()[0]:.2f} (machine cores: {os.cpu_count()})")


def _detector_batches(backend, frames, sizes: list[int], calls: int = 30):  # type: ignore[no-untyped-def]
    """Thread CPU ms of the detector network per batch and per frame, for each batch size."""
    import numpy as np
    import torch
    from rich.table import Table

    from grounding_service.lite.detector import resize_for_detector, to_input

    small = np.stack([resize_for_detector(image) for image, _ in frames])
    net = backend.detector.net
    table = Table(title=f"instance detector forward pass, batched frames ({calls} calls a size)")
    for column in ("batch", "median CPU ms a call", "median CPU ms a frame", f"a frame vs batch {sizes[0]}"):
        table.add_column(column, justify="right")
    per_frame_at_first = None
    for size in sizes:
        picks = [small[(np.arange(size) + k * size) % len(small)] for k in range(calls + 3)]
        samples = []
        with torch.inference_mode():
            for k, batch in enumerate(picks):
                tensor = to_input(batch).contiguous(memory_format=torch.channels_last)
                start = time.thread_time()
                net(tensor)
                if k >= 3:  # warm-up calls at each new shape
                    samples.append((time.thread_time() - start) * 1e3)
        per_call = statistics.median(samples)
        per_frame = per_call / size
        per_frame_at_first = per_frame if per_frame_at_first is None else per_frame_at_first
        ratio = per_frame / per_frame_at_first
        table.add_row(str(size), f"{per_call:.2f}", f"{per_frame:.2f}", f"{ratio:.2f}")
    return table


if __name__ == "__main__":
    main()
