"""The whole Experiment-1 training set (4 methods x 3 seeds) and the checkpoint manifest."""

from __future__ import annotations

import datetime as dt
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from control_client.methods import METHODS
from training.ppo.callbacks import write_json_atomic
from training.ppo.train import TrainConfig, build_config, git_commit, run_training

#: Seeds of the paper's protocol.
SEEDS: tuple[int, ...] = (0, 1, 2)
MANIFEST = "manifest.json"


def _train_quietly(config: TrainConfig, resume: bool) -> dict[str, Any]:
    """Worker of a parallel run: one training, no live progress bar (several would interleave)."""
    return run_training(config.model_copy(update={"progress_bar": False}), resume=resume)


def run_all(
    preset: str,
    base: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    methods: tuple[str, ...] = METHODS,
    seeds: tuple[int, ...] = SEEDS,
    parallel: int = 1,
    resume: bool = False,
    ray: Any = None,
) -> dict[str, Any]:
    """Train every (method, seed) into one output directory; then write the manifest there.

    Args:
        preset: Budget preset (with its per-method changes, ``training.METHOD_PRESETS``).
        base: A config file's settings, shared by all runs.
        overrides: CLI settings, shared by all runs (method and seed are set per run).
        methods: Methods to train, in this order (SGNav first: grounding in the loop is the slowest).
        seeds: Seeds per method.
        parallel: 1 trains one run at a time; 2 runs two processes side by side.
        resume: Continue each run from its newest periodic checkpoint.
        ray: ``services.ray_cluster.RaySettings`` to run every training as a Ray task (a local Ray
            instance gets ``parallel`` runs' CPUs); None trains here.
    """
    from rich.console import Console
    from rich.progress import Progress

    console = Console(stderr=True)
    shared = {k: v for k, v in (overrides or {}).items() if k not in ("method", "seed")}
    configs = [build_config(preset, base, **shared, method=m, seed=s) for m in methods for s in seeds]
    if ray is not None:
        from training.ppo.ray_runs import run_cpus, train_on_ray

        with Progress(console=console) as progress:
            bar = progress.add_task(f"Exp-1 training on {ray.describe()}", total=len(configs))

            def done(record: dict[str, Any]) -> None:
                progress.console.log(_summary(record))
                progress.advance(bar)

            cpus = parallel * max(run_cpus(c) for c in configs)
            train_on_ray(configs, resume, ray, local_cpus=cpus, on_done=done)
    elif parallel <= 1:
        for config in configs:
            record = run_training(config, resume=resume)
            console.log(_summary(record))
    else:
        with (
            ProcessPoolExecutor(max_workers=parallel, mp_context=get_context("spawn")) as pool,
            Progress(console=console) as progress,
        ):
            bar = progress.add_task(f"Exp-1 training ({parallel} at a time)", total=len(configs))
            futures = {pool.submit(_train_quietly, config, resume): config for config in configs}
            for future in as_completed(futures):
                progress.console.log(_summary(future.result()))
                progress.advance(bar)
    return write_manifest(configs[0].out)


def _summary(record: dict[str, Any]) -> str:
    evaluation = record.get("eval", {})
    rates = " ".join(
        f"T{key[-1]} {value['success_rate']:.0%}"
        for key, value in evaluation.items()
        if key.startswith("task")
    )
    return (
        f"{record['method']} seed {record['seed']}: {record['timesteps']} steps, "
        f"{record['episodes']} episodes, {record['wall_s']:.0f} s; quick eval {rates or 'n/a'}"
    )


def write_manifest(directory: Path) -> dict[str, Any]:
    """Collect every run record in ``directory`` into ``manifest.json`` (atomically); returns it."""
    directory = Path(directory)
    entries = []
    for record_path in sorted(directory.glob("*_seed*.json")):
        record = json.loads(record_path.read_text(encoding="utf-8"))
        zip_path = record_path.with_suffix(".zip")
        if not zip_path.is_file():
            continue
        entries.append(
            {
                "file": zip_path.name,
                "bytes": zip_path.stat().st_size,
                **{k: record.get(k) for k in ("method", "seed", "preset", "timesteps", "episodes", "wall_s")},
                "protocol": record.get("protocol") or (record.get("env") or {}).get("protocol", "paper"),
                "budget": record.get("budget"),
                "commit": record.get("commit") or git_commit(),
                "date": record.get("date")
                or dt.datetime.fromtimestamp(zip_path.stat().st_mtime, dt.UTC).isoformat(timespec="seconds"),
                "train_success_rate_last100": record.get("train_success_rate_last100"),
                "eval": record.get("eval"),
                "selection": record.get("selection", "final checkpoint of the run"),
                # A run continued from a finished one (--continue-from) trained in several stages.
                "stages": len(record.get("stages") or []) or 1,
            }
        )
    manifest = {"checkpoints": entries, "written": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}
    write_json_atomic(directory / MANIFEST, manifest)
    return manifest


def manifest_table(manifest: dict[str, Any]) -> str:
    """Markdown table of the quick evaluation in ``manifest``: success rate per task, mean over seeds
    with each seed's figure in brackets."""
    by_method: dict[str, list[dict[str, Any]]] = {}
    for entry in manifest["checkpoints"]:
        by_method.setdefault(entry["method"], []).append(entry)
    lines = [
        "| method | steps a seed | episodes a seed | Task 1 SR | Task 2 SR | Task 3 SR |",
        "|---|---|---|---|---|---|",
    ]
    for method in [m for m in METHODS if m in by_method]:
        entries = sorted(by_method[method], key=lambda e: e["seed"])
        cells = []
        for task in ("task1", "task2", "task3"):
            rates = [100 * e["eval"][task]["success_rate"] for e in entries if e.get("eval")]
            mean = sum(rates) / len(rates) if rates else float("nan")
            cells.append(f"{mean:.0f} % ({' / '.join(f'{r:.0f}' for r in rates)})")
        steps = sorted({e["timesteps"] for e in entries})
        episodes = [e["episodes"] for e in entries]
        lines.append(
            f"| {method} | {'/'.join(f'{s:,}' for s in steps)} | {min(episodes)}-{max(episodes)} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)
