"""``sgnav eval``: run the paper's experiments episode by episode, resumably, and tabulate them.

Protocol (paper section 4.2): for each method's policy from each seed, ``episodes`` independent seeded
episodes per task and setting with the deterministic policy; every metric is computed per seed and
reported as mean +- sample std over the seeds. Each finished episode is written at once as its own
file (atomically), so a killed run continues with ``resume=True`` and yields the same tables.
"""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from services.errors import ConfigError
from services.files import atomic_write_text
from sgnav.evaluation import metrics as M
from sgnav.evaluation.episode_loop import DEFAULT_POLICY_FACTORY, EpisodeRunner
from sgnav.evaluation.episodes import EpisodeRecord, EpisodeStore, cell_key
from sgnav.evaluation.experiments import EXPERIMENTS, Cell, Experiment
from sgnav.evaluation.results import CSV_COLUMNS, Row, read_csv, write_csv  # noqa: F401  (re-exported)

#: Sub-folder of ``out`` holding the per-episode records.
EPISODES_DIR = "episodes"


class EvalConfig(BaseModel):
    """Everything one ``sgnav eval`` run needs (CLI flags map one to one)."""

    model_config = ConfigDict(extra="forbid")

    experiments: list[str] = Field(default_factory=lambda: ["exp1"])
    episodes: int = Field(default=100, ge=1, le=10_000, description="episodes per seed and setting")
    seeds: tuple[int, ...] = (0, 1, 2)
    out: Path = Path("runs/eval")
    resume: bool = False
    checkpoint_dir: Path | None = None
    workers: int = Field(default=1, ge=1, le=32)
    backend: Literal["lite", "hf"] = "lite"
    grounding_config: Path | None = None
    policy_factory: str = DEFAULT_POLICY_FACTORY
    #: Step limit of every episode (None: the environment's default, 600 steps = 60 s).
    max_episode_steps: int | None = Field(default=None, ge=1)
    runtime_frames: int = Field(default=1000, ge=1, description="refresh frames per task (Tasks 1, 3)")
    plots: bool = True
    gallery: bool = True
    #: Stop after this many new episodes (the rest follows with ``resume``); None: run all.
    limit: int | None = Field(default=None, ge=0)
    progress: bool = True


@dataclass(frozen=True)
class Job:
    """One episode to run: a cell (experiment-independent), a policy seed and an episode index."""

    cell: Cell
    seed: int
    index: int
    folder: str


@dataclass
class RunResult:
    """What a run produced: rows per experiment, and whether every episode is present."""

    rows: dict[str, list[Row]]
    complete: bool
    new_episodes: int
    missing: int
    out: Path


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
                variant_grounding = (
                    runner.grounding(cell.variant).model_dump(mode="json") if cell.uses_grounding else None
                )
                key = cell_key(
                    **base.episode_fields(),
                    seed=seed,
                    checkpoint=runner.checkpoint_label(cell.method, seed),
                    grounding=variant_grounding,
                    weights=runner.weights_label(cell.variant) if cell.uses_grounding else None,
                    factory=config.policy_factory,
                    env=runner.env_overrides,
                    world=runner.world_label(cell.layout, cell.distractors),
                )
                folder = (
                    f"{cell.method_id}-t{cell.task}-{cell.layout}-{cell.distractors}-"
                    f"{cell.instruction_type}-s{seed}-{key}"
                )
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
    }


def _init_worker(kwargs: dict[str, Any]) -> None:
    global _WORKER
    import torch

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


def execute(config: EvalConfig, jobs: Sequence[Job], store: EpisodeStore, runner: EpisodeRunner) -> int:
    """Run ``jobs`` (at most ``config.limit`` of them), writing each record as it finishes."""
    if config.limit is not None:
        jobs = list(jobs)[: config.limit]
    done = 0
    with _progress(config.progress, len(jobs)) as progress:
        bar = progress.add_task("", total=len(jobs))
        if config.workers == 1 or len(jobs) <= 1:
            for job in jobs:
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
                    following = next(queue, None)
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

    rows: list[Row] = []
    groups: dict[tuple[str, str, str], list[Cell]] = {}
    for cell in experiment.cells:
        groups.setdefault((str(cell.task), cell.setting, cell.method_id), []).append(cell)
        if experiment.pool_tasks:
            groups.setdefault(("all", cell.setting, cell.method_id), []).append(cell)
    for (task, setting, method_id), cells in groups.items():
        by_seed = [[e for cell in cells for e in episodes(cell, seed)] for seed in seeds]
        for metric in experiment.metrics:
            if metric in M.GROUNDING_METRICS and not cells[0].uses_grounding:
                continue  # N/A: the baselines do no language-grounded target resolution
            agg = M.compute(metric, by_seed)
            if agg.mean is not None:
                rows.append(Row(experiment.id, task, setting, method_id, metric, agg.mean, agg.std, agg.n))
    return rows


def run(config: EvalConfig, runner: EpisodeRunner | None = None, command: str | None = None) -> RunResult:
    """Run (or resume) the configured experiments; once every episode is present, write their CSVs,
    ``run.json``, figures, gallery and ``results.md`` under ``config.out``.

    Args:
        config: The run.
        runner: Episode runner to use (one is built from ``config`` if None).
        command: The command line to record in ``run.json`` and ``results.md``.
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
    new = 0
    try:
        new = execute(config, pending, store, runner) if pending else 0
    finally:  # a run stopped by limit, error or Ctrl-C still counts its time
        counted = time.monotonic() - started
        _add_wall_time(config, counted, episodes=new)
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
        totals = _add_wall_time(config, time.monotonic() - started - counted)
        protocol = {"episodes": FULL_EPISODES, "seeds": FULL_SEEDS, "experiments": list(EXPERIMENTS)}
        full = len(plan(config.model_copy(update=protocol), runner)[1])
        _write_meta(config, result, command, totals, len(jobs), full)
        from sgnav.evaluation.report import write_outputs

        write_outputs(config, result, store, per_experiment, runner)
    return result


#: The paper's protocol; a run that departs from it is reported as reduced.
FULL_EPISODES = 100
FULL_SEEDS = (0, 1, 2)
FULL_RUNTIME_FRAMES = 1000


def reductions(config: EvalConfig) -> str:
    """How ``config`` departs from the paper's protocol, in words ("" for the full protocol)."""
    notes = []
    if config.episodes < FULL_EPISODES:
        notes.append(f"{config.episodes} episodes per seed and setting (paper: {FULL_EPISODES})")
    if tuple(config.seeds) != FULL_SEEDS:
        notes.append(f"policy seeds {', '.join(map(str, config.seeds))} (paper: 3 seeds)")
    if "runtime" in config.experiments and config.runtime_frames < FULL_RUNTIME_FRAMES:
        notes.append(f"{config.runtime_frames} runtime frames per task (paper: {FULL_RUNTIME_FRAMES})")
    if config.max_episode_steps is not None:
        notes.append(f"episodes limited to {config.max_episode_steps} steps")
    missing = [e for e in [*EXPERIMENTS, "runtime"] if e not in config.experiments]
    if missing:
        notes.append(f"not run: {', '.join(missing)}")
    return "; ".join(notes)


def _commit() -> str:
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    changed = sorted({line[3:].split("/")[0] for line in dirty.stdout.splitlines() if line.strip()})
    if not changed:
        return out.stdout.strip()
    # Name where the changes are: a run's own --docs output left from an earlier command is not code.
    return f"{out.stdout.strip()} (with uncommitted changes in {', '.join(changed)})"


def run_invocations(meta: dict) -> list[dict]:
    """The ``commands`` of an earlier run.json as ``{"command", "commit", "new_episodes"}`` entries
    (older files list bare command strings; the last of them ran at the file's ``commit``)."""
    entries = meta.get("commands") or ([meta["command"]] if "command" in meta else [])
    out = []
    for index, entry in enumerate(entries):
        if isinstance(entry, str):
            last = index == len(entries) - 1
            entry = {"command": entry, "commit": meta.get("commit") if last else None, "new_episodes": None}
        out.append(entry)
    return out


#: Accumulated wall time of a run and its resumptions (seconds).
WALL_TIME_FILE = "wall_time.json"


def _add_wall_time(config: EvalConfig, seconds: float, episodes: int = 0) -> dict[str, float]:
    """Add ``seconds`` (of which running ``episodes`` new episodes, if any) to the run's totals; a
    fresh run starts from zero. Returns ``{"seconds", "episode_seconds", "episodes"}``."""

    path = config.out / WALL_TIME_FILE
    totals = {"seconds": 0.0, "episode_seconds": 0.0, "episodes": 0.0}
    if path.is_file():
        totals.update(json.loads(path.read_text(encoding="utf-8")))
    totals["seconds"] += seconds
    if episodes:
        totals["episode_seconds"] += seconds
        totals["episodes"] += episodes
    atomic_write_text(path, json.dumps(totals))
    return totals


def _write_meta(
    config: EvalConfig,
    result: RunResult,
    command: str | None,
    totals: dict[str, float],
    episodes: int,
    full_protocol_episodes: int,
) -> None:
    import datetime

    path = config.out / "run.json"
    command = command or "sgnav eval"
    commit = _commit()
    # A resumed run keeps the commands (and commits) that made its earlier episodes.
    earlier = []
    if config.resume and path.is_file():
        earlier = run_invocations(json.loads(path.read_text(encoding="utf-8")))
    this = {"command": command, "commit": commit, "new_episodes": result.new_episodes}
    meta = {
        "config": config.model_dump(mode="json"),
        "experiments": sorted(result.rows),
        "command": command,
        "commands": [*earlier, this],
        "commit": commit,
        "finished": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "wall_time_s": totals["seconds"],
        "episodes": episodes,
        "episodes_timed": int(totals["episodes"]),
        "episode_seconds": totals["episode_seconds"],
        "full_protocol_episodes": full_protocol_episodes,
        "reduced": reductions(config),
    }
    atomic_write_text(path, json.dumps(meta, indent=2))
