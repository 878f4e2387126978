"""``sgnav eval``: run the paper's experiments episode by episode, resumably, and tabulate them.

Protocol (paper section 4.2): for each method's policy from each seed, ``episodes`` independent seeded
episodes per task and setting with the deterministic policy; every metric is computed per seed and
reported as mean +- sample std over the seeds. Each finished episode is written at once as its own
file (atomically), so a killed run continues with ``resume=True`` and yields the same tables.
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import replace
from typing import Any

from services.errors import ConfigError
from sgnav.evaluation.config import EPISODES_DIR, FULL_EPISODES, FULL_SEEDS, EvalConfig, Job, RunResult
from sgnav.evaluation.episode_loop import EpisodeRunner
from sgnav.evaluation.episodes import EpisodeRecord, EpisodeStore
from sgnav.evaluation.experiments import EXPERIMENTS, Cell, Experiment
from sgnav.evaluation.report import write_outputs
from sgnav.evaluation.results import Row, experiment_rows, write_csv
from sgnav.evaluation.run_meta import WALL_TIME_FILE, add_wall_time, start_invocation, write_meta


# --------------------------------------------------------------------------- planning
def _episode_cell(cell: Cell) -> Cell:
    """``cell`` without its table placement, so experiments that share episodes share a folder."""
    return replace(cell, experiment="", setting="")


def plan(config: EvalConfig, runner: EpisodeRunner) -> tuple[dict[str, list[Job]], list[Job]]:
    """Jobs per experiment, and the de-duplicated list of all jobs, in run order."""
    per_experiment: dict[str, list[Job]] = {}
    unique: dict[tuple[str, int], Job] = {}
    for name in config.experiments:
        if name == "runtime":
            continue
        jobs: list[Job] = []
        for cell in EXPERIMENTS[name].cells:
            base = _episode_cell(cell)
            for seed in config.seeds:
                folder = runner.cell_folder(base, seed)
                for index in range(config.episodes):
                    job = Job(base, seed, index, folder)
                    jobs.append(job)
                    unique.setdefault((folder, index), job)
        per_experiment[name] = jobs
    return per_experiment, list(unique.values())


# --------------------------------------------------------------------------- running
_WORKER: EpisodeRunner | None = None


def _runner_kwargs(config: EvalConfig) -> dict[str, Any]:
    return {
        "backend": config.backend,
        "grounding_config": config.grounding_config,
        "checkpoint_dir": config.checkpoint_dir,
        "policy_factory": config.policy_factory,
        "max_episode_steps": config.max_episode_steps,
        "protocol": config.protocol,
    }


def _init_worker(kwargs: dict[str, Any]) -> None:
    global _WORKER
    import signal

    import torch

    # Ctrl-C reaches the whole process group: the driver stops submitting and lets the episodes in
    # flight finish, so a worker must not die of it mid-episode.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    torch.set_num_threads(1)
    _WORKER = EpisodeRunner(**kwargs)


def _run_job(job: Job) -> EpisodeRecord:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.run(job.cell, job.seed, job.index, key=f"{job.folder}/{job.index}").record


def _progress(enabled: bool, total: int) -> Any:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]episodes"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.description}"),
        disable=not enabled,
    )


def execute(
    config: EvalConfig,
    jobs: Sequence[Job],
    store: EpisodeStore,
    runner: EpisodeRunner,
    ray: Any = None,
    stop: threading.Event | None = None,
) -> int:
    """Run ``jobs`` (at most ``config.limit`` of them), writing each record as it finishes; with ``ray``
    (``sgnav.evaluation.ray_backend.RayOptions``) the episodes run as Ray tasks. Once ``stop`` is set
    no further episode starts; those already running finish and are stored."""
    if config.limit is not None:
        jobs = list(jobs)[: config.limit]
    stop = stop or threading.Event()
    done = 0
    with _progress(config.progress, len(jobs)) as progress:
        bar = progress.add_task("", total=len(jobs))
        if ray is not None:
            from sgnav.evaluation.ray_backend import run_jobs

            for job, record in run_jobs(ray, jobs, _runner_kwargs(config), local_cpus=config.workers):
                store.write(job.folder, record)
                done += 1
                progress.update(bar, advance=1, description=job.folder.rsplit("-", 1)[0])
                if stop.is_set():
                    break
            return done
        if config.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                if stop.is_set():
                    break
                progress.update(bar, description=job.folder.rsplit("-", 1)[0])
                record = runner.run(job.cell, job.seed, job.index, key=f"{job.folder}/{job.index}").record
                store.write(job.folder, record)
                done += 1
                progress.advance(bar)
            return done
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            config.workers, mp_context=context, initializer=_init_worker, initargs=(_runner_kwargs(config),)
        ) as pool:
            pending: dict[Future, Job] = {}
            queue = iter(jobs)
            for job in queue:  # keep a few jobs per worker in flight, not the whole plan
                pending[pool.submit(_run_job, job)] = job
                if len(pending) >= 2 * config.workers:
                    break
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    job = pending.pop(future)
                    store.write(job.folder, future.result())
                    done += 1
                    progress.update(bar, advance=1, description=job.folder.rsplit("-", 1)[0])
                    following = None if stop.is_set() else next(queue, None)
                    if following is not None:
                        pending[pool.submit(_run_job, following)] = following
    return done


# --------------------------------------------------------------------------- tabulating
def _rows_for(
    experiment: Experiment, jobs: Sequence[Job], store: EpisodeStore, seeds: Sequence[int]
) -> list[Row]:
    folders: dict[tuple[Cell, int], str] = {}
    for job in jobs:
        folders[(job.cell, job.seed)] = job.folder
    indices = sorted({job.index for job in jobs})

    def episodes(cell: Cell, seed: int) -> list[EpisodeRecord]:
        return store.read_many(folders[(_episode_cell(cell), seed)], seed, indices)

    return experiment_rows(experiment, episodes, seeds)


def run(
    config: EvalConfig,
    runner: EpisodeRunner | None = None,
    command: str | None = None,
    ray: Any = None,
    stop: threading.Event | None = None,
) -> RunResult:
    """Run (or resume) the configured experiments; once every episode is present, write their CSVs,
    ``run.json``, figures, gallery and ``results.md`` under ``config.out``.

    Args:
        config: The run.
        runner: Episode runner to use (one is built from ``config`` if None).
        command: The command line to record in ``run.json`` and ``results.md``.
        ray: ``sgnav.evaluation.ray_backend.RayOptions`` to run the episodes as Ray tasks (None: here).
        stop: Set it (the CLI does on SIGINT / SIGTERM) to end the run after the episodes in flight.
    """
    import time

    started = time.monotonic()
    unknown = [e for e in config.experiments if e not in EXPERIMENTS and e != "runtime"]
    if unknown:
        raise ConfigError(f"experiments {unknown} are unknown: use exp1..exp5 or runtime")
    runner = runner or EpisodeRunner(**_runner_kwargs(config))
    store = EpisodeStore(config.out / EPISODES_DIR)
    per_experiment, jobs = plan(config, runner)
    present = [job for job in jobs if store.has(job.folder, job.seed, job.index)]
    if present and not config.resume:
        raise ConfigError(
            f"{store.root} already holds {len(present)} of this run's episodes: pass --resume to continue "
            f"it, or choose another --out"
        )
    if not config.resume:
        (config.out / WALL_TIME_FILE).unlink(missing_ok=True)
    pending = [job for job in jobs if not store.has(job.folder, job.seed, job.index)]
    start_invocation(config, command, len(jobs) - len(pending))
    new = 0
    try:
        new = execute(config, pending, store, runner, ray, stop) if pending else 0
    finally:  # a run stopped by limit, error or Ctrl-C still counts its time and its records
        counted = time.monotonic() - started
        stored = sum(store.has(job.folder, job.seed, job.index) for job in pending)
        add_wall_time(config, counted, episodes=stored)
    missing = len(pending) - new
    rows: dict[str, list[Row]] = {}
    if missing == 0:
        for name, experiment_jobs in per_experiment.items():
            rows[name] = _rows_for(EXPERIMENTS[name], experiment_jobs, store, config.seeds)
            write_csv(config.out / f"{name}.csv", rows[name])
        if "runtime" in config.experiments:
            from sgnav.evaluation.runtime import measure

            rows["runtime"] = measure(config, runner)
            write_csv(config.out / "runtime.csv", rows["runtime"])
    result = RunResult(rows, missing == 0, new, missing, config.out)
    if missing == 0:
        totals = add_wall_time(config, time.monotonic() - started - counted)
        protocol = {"episodes": FULL_EPISODES, "seeds": FULL_SEEDS, "experiments": list(EXPERIMENTS)}
        full = len(plan(config.model_copy(update=protocol), runner)[1])
        write_meta(config, result, command, totals, len(jobs), full)
        write_outputs(config, result, store, per_experiment, runner)
    return result
