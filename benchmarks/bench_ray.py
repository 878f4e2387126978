"""Evaluation throughput: the local process pool against Ray tasks, 1 and 2 workers, on this machine.

Runs the same sample of the paper's protocol with each back end: every unique cell of Exp 1-5 (the
runtime table aside) for ``--episodes`` episodes of policy seed 0 with the shipped
checkpoints, lite grounding and full-length episodes, into a fresh folder each time (the per-episode
records must be equal across back ends; the benchmark checks it). Ray's start-up (a local instance
with ``workers`` CPUs) is timed apart from the episodes. ``--workers 1`` locally is the runner's
in-process path (no pool), as ``sgnav eval --workers 1`` runs. With ``--rounds N`` every set-up is
measured N times in alternating order and the best rate kept (the machine is shared: the load average
at the start and end of each measurement is printed), and the CPU time an episode took. From these it
prints the expected
wall time of the full protocol (100 episodes x 3 seeds of every cell; 12,900 episodes for the
paper's four methods) on N nodes like this one.

    .venv/bin/python benchmarks/bench_ray.py [--episodes 2] [--workers 1,2] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path


def protocol_episodes() -> int:
    """Episodes of the paper's protocol with the experiments as they are now (README: 12,900 for the
    paper's four methods; blind baselines added to the tables add cells)."""
    from sgnav.evaluation.config import FULL_EPISODES, FULL_SEEDS, EvalConfig
    from sgnav.evaluation.episode_loop import EpisodeRunner
    from sgnav.evaluation.experiments import EXPERIMENTS
    from sgnav.evaluation.runner import plan

    config = EvalConfig(experiments=list(EXPERIMENTS), episodes=FULL_EPISODES, seeds=FULL_SEEDS)
    return len(plan(config, EpisodeRunner())[1])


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


def _ray_worker_cpu() -> float:
    """CPU seconds used so far by this process's Ray worker processes (``ray::...``, the raylet's
    children), read before the instance is shut down."""
    import psutil

    total = 0.0
    for process in psutil.Process().children(recursive=True):
        try:
            if process.cmdline()[:1] and process.cmdline()[0].startswith("ray::"):
                times = process.cpu_times()
                total += times.user + times.system
        except psutil.Error:
            continue
    return total


def measure(backend: str, workers: int, episodes: int, root: Path) -> dict:
    """One evaluation of the sample: wall time, and the CPU time its episodes took (the in-process
    runner's, the pool's workers' or Ray's workers'; start-up imports included, the driver's planning
    and writing not, except in process)."""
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
            cpu_before = _ray_worker_cpu()
            started = time.perf_counter()
            result = run(_config(out, episodes, workers), ray=RayOptions())
            elapsed = time.perf_counter() - started
            cpu = _ray_worker_cpu() - cpu_before
        finally:
            ray.shutdown()
    else:
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        own = time.process_time()
        started = time.perf_counter()
        result = run(_config(out, episodes, workers))
        elapsed = time.perf_counter() - started
        if workers == 1:  # the runner's in-process path
            cpu = time.process_time() - own
        else:  # the pool's workers, reaped when the pool closed
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime + after.ru_stime) - (children.ru_utime + children.ru_stime)
    assert result.complete
    return {
        "backend": backend,
        "workers": workers,
        "episodes": result.new_episodes,
        "seconds": elapsed,
        "startup": startup,
        "rate": result.new_episodes / elapsed,
        "cpu_per_episode": cpu / max(1, result.new_episodes),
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
    print(
        "| back end | workers | episodes | wall s | episodes/s | CPU s/episode | Ray start-up s | "
        "load (start -> end) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    best: dict[tuple[str, int], dict] = {}
    for count in workers:
        for backend in ("local", "ray"):
            r = best[(backend, count)] = max(runs[(backend, count)], key=lambda row: row["rate"])
            start = f"{r['startup']:.1f}" if backend == "ray" else "-"
            name = (
                ("local (in process)" if count == 1 else "local pool") if backend == "local" else "Ray tasks"
            )
            print(
                f"| {name} | {count} | {r['episodes']} | {r['seconds']:.1f} | {r['rate']:.2f} | "
                f"{r['cpu_per_episode']:.2f} | {start} | {r['load'][0]:.2f} -> {r['load'][1]:.2f} |"
            )
    print()
    print(f"episode records identical across back ends and rounds: {'yes' if same else 'NO'}")
    node = best[("ray", max(workers))]
    rate = node["rate"]
    # On idle nodes the episodes would get every core: the CPU time an episode takes sets the rate.
    cpu = min(r["cpu_per_episode"] for (backend, _), r in best.items() if backend == "ray")
    idle = cores / cpu
    full = protocol_episodes()
    print()
    print(
        f"Expected wall time of the full protocol ({full:,} episodes) on N nodes like this one "
        f"({cores} cores; linear scaling): 'measured' at Ray x{max(workers)}'s {rate:.2f} episodes/s a node "
        f"(this shared machine, load above), 'idle' at {cores} cores / {cpu:.2f} CPU s an episode = "
        f"{idle:.2f} episodes/s a node:"
    )
    print()
    print(
        "| nodes | CPUs | episodes/s (measured) | expected time (measured) | episodes/s (idle) | "
        "expected time (idle) |"
    )
    print("|---:|---:|---:|---|---:|---|")
    for nodes in (int(n) for n in args.nodes.split(",")):
        print(
            f"| {nodes} | {nodes * cores} | {rate * nodes:.1f} | "
            f"{_duration(full / (rate * nodes))} | {idle * nodes:.1f} | "
            f"{_duration(full / (idle * nodes))} |"
        )


if __name__ == "__main__":
    main()
