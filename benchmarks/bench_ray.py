"""Evaluation throughput: the local process pool against Ray tasks, 1 and 2 workers, on this machine.

Runs the same sample of the paper's protocol with each back end: every cell of Exp 1-5 (43 unique
cells, the runtime table aside) for ``--episodes`` episodes of policy seed 0 with the shipped
checkpoints, lite grounding and full-length episodes, into a fresh folder each time (the per-episode
records must be equal across back ends; the benchmark checks it). Ray's start-up (a local instance
with ``workers`` CPUs) is timed apart from the episodes. ``--workers 1`` locally is the runner's
in-process path (no pool), as ``sgnav eval --workers 1`` runs. With ``--rounds N`` every set-up is
measured N times in alternating order and the best rate kept (the machine is shared: the load average
at the start and end of each measurement is printed). From the measured rates it prints the expected
wall time of the full protocol (12,900 episodes) on N nodes like this one.

    .venv/bin/python benchmarks/bench_ray.py [--episodes 2] [--workers 1,2] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

PROTOCOL_EPISODES = 12_900


def _config(out: Path, episodes: int, workers: int):  # noqa: ANN202
    from sgnav.evaluation.config import EvalConfig
    from sgnav.evaluation.experiments import EXPERIMENTS

    return EvalConfig(
        experiments=list(EXPERIMENTS),
        episodes=episodes,
        seeds=(0,),
        out=out,
        workers=workers,
        plots=False,
        gallery=False,
        progress=False,
    )


def _records(out: Path) -> dict[str, bytes]:
    root = out / "episodes"
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.json"))}


def measure(backend: str, workers: int, episodes: int, root: Path) -> dict:
    from sgnav.evaluation.runner import run

    out = root / f"{backend}-{workers}"
    load_before = os.getloadavg()[0]
    startup = 0.0
    if backend == "ray":
        import ray

        from sgnav.evaluation.ray_backend import RayOptions

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        started = time.perf_counter()
        ray.init(
            address="local",
            num_cpus=workers,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
        startup = time.perf_counter() - started
        try:
            started = time.perf_counter()
            result = run(_config(out, episodes, workers), ray=RayOptions())
            elapsed = time.perf_counter() - started
        finally:
            ray.shutdown()
    else:
        started = time.perf_counter()
        result = run(_config(out, episodes, workers))
        elapsed = time.perf_counter() - started
    assert result.complete
    return {
        "backend": backend,
        "workers": workers,
        "episodes": result.new_episodes,
        "seconds": elapsed,
        "startup": startup,
        "rate": result.new_episodes / elapsed,
        "load": (load_before, os.getloadavg()[0]),
        "records": _records(out),
    }


def _duration(seconds: float) -> str:
    hours, rest = divmod(int(round(seconds)), 3600)
    return f"{hours} h {rest // 60:02d} min" if hours else f"{rest // 60} min {rest % 60:02d} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2, help="episodes per cell (seed 0)")
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    parser.add_argument(
        "--rounds", type=int, default=1, help="measure each set-up this often (order alternating); best kept"
    )
    parser.add_argument("--nodes", default="1,2,4,8,16", help="cluster sizes for the projection")
    args = parser.parse_args()
    workers = [int(w) for w in args.workers.split(",")]
    cores = os.cpu_count() or 1
    print(f"machine: {cores} CPU cores; load average at start {os.getloadavg()[0]:.2f}")
    runs: dict[tuple[str, int], list[dict]] = {}
    reference: dict[str, bytes] | None = None
    same = True
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        for round_ in range(args.rounds):
            order = ("local", "ray") if round_ % 2 == 0 else ("ray", "local")
            for count in workers:
                for backend in order:
                    row = measure(backend, count, args.episodes, Path(tmp) / f"r{round_}")
                    records = row.pop("records")
                    reference = records if reference is None else reference
                    same = same and records == reference
                    runs.setdefault((backend, count), []).append(row)
                    print(
                        f"  round {round_ + 1} {backend:5s} x{count}: {row['episodes']} episodes in "
                        f"{row['seconds']:.1f} s ({row['rate']:.2f}/s), load {row['load'][0]:.2f} -> "
                        f"{row['load'][1]:.2f}",
                        flush=True,
                    )
    print()
    print(f"best of {args.rounds} round(s) per set-up:")
    print()
    print("| back end | workers | episodes | wall s | episodes/s | Ray start-up s | load (start -> end) |")
    print("|---|---:|---:|---:|---:|---:|---|")
    best: dict[tuple[str, int], dict] = {}
    for count in workers:
        for backend in ("local", "ray"):
            r = best[(backend, count)] = max(runs[(backend, count)], key=lambda row: row["rate"])
            start = f"{r['startup']:.1f}" if backend == "ray" else "-"
            name = (
                ("local (in process)" if count == 1 else "local pool") if backend == "local" else "Ray tasks"
            )
            print(
                f"| {name} | {count} | {r['episodes']} | {r['seconds']:.1f} | {r['rate']:.2f} | {start} | "
                f"{r['load'][0]:.2f} -> {r['load'][1]:.2f} |"
            )
    print()
    print(f"episode records identical across back ends and rounds: {'yes' if same else 'NO'}")
    node = best[("ray", max(workers))]
    rate = node["rate"]
    print()
    print(
        f"Expected wall time of the full protocol ({PROTOCOL_EPISODES:,} episodes) on N nodes like this one "
        f"({cores} cores, Ray x{max(workers)} at {rate:.2f} episodes/s a node, linear scaling):"
    )
    print()
    print("| nodes | CPUs | episodes/s | expected time |")
    print("|---:|---:|---:|---|")
    for nodes in (int(n) for n in args.nodes.split(",")):
        print(
            f"| {nodes} | {nodes * max(workers)} | {rate * nodes:.1f} | "
            f"{_duration(PROTOCOL_EPISODES / (rate * nodes))} |"
        )


if __name__ == "__main__":
    main()
