"""``sgnav eval --ray``: evaluation episodes as Ray tasks, on a local Ray instance or a cluster.

The plan is the runner's (same jobs, same cell keys, same episode seeds); only where an episode runs
changes. Consecutive jobs are grouped into chunks, and each chunk is one Ray task (``num_cpus=1``) that
runs its episodes in a worker process with a cached :class:`EpisodeRunner` (policies, grounders and
environments load once per worker, as in the local pool) and returns their records. The driver writes
every record through the run's :class:`EpisodeStore` (one file per episode, atomically) as its chunk
finishes, so:

* a Ray run's tables equal a local run's with the same seeds, and ``--resume`` works across local and
  Ray runs (they share the store);
* a worker killed mid-task has its chunk retried by Ray (``max_retries``); the killed attempt wrote
  nothing, so no episode is lost or counted twice;
* nothing needs a shared filesystem: workers on other nodes send their records back to the driver.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.ray_cluster import RaySettings, cluster_cpus, completed, ray_session
from sgnav.evaluation.config import Job
from sgnav.evaluation.episode_loop import EpisodeRunner
from sgnav.evaluation.episodes import EpisodeRecord

#: Upper bound of episodes in one task: a killed task repeats at most this many, and progress
#: moves in steps of at most this many.
MAX_CHUNK = 10
#: Aim for this many tasks per CPU of the cluster, so the last ones do not leave CPUs idle for long.
TASKS_PER_CPU = 4


@dataclass(frozen=True)
class RayOptions:
    """``sgnav eval --ray``'s settings.

    Attributes:
        settings: Where to run (address, dashboard, retries).
        chunk: Episodes per Ray task (None: chosen from the plan's size and the cluster's CPUs).
        grounding_actor: With the hf backend, ground through one shared GPU actor (see
            :mod:`sgnav.evaluation.ray_grounding`) instead of a model per worker.
    """

    settings: RaySettings = field(default_factory=RaySettings)
    chunk: int | None = None
    grounding_actor: bool = True


def chunk_size(jobs: int, cpus: int, requested: int | None = None) -> int:
    """Episodes per task: ``requested``, else about :data:`TASKS_PER_CPU` tasks per CPU, at most
    :data:`MAX_CHUNK`."""
    if requested is not None:
        return max(1, int(requested))
    return max(1, min(MAX_CHUNK, math.ceil(jobs / (TASKS_PER_CPU * max(1, cpus)))))


def chunks(jobs: Sequence[Job], size: int) -> list[list[Job]]:
    """``jobs`` in plan order, ``size`` at a time (a chunk mostly holds episodes of one cell)."""
    return [list(jobs[i : i + size]) for i in range(0, len(jobs), size)]


# --------------------------------------------------------------------------- worker side
_RUNNERS: dict[str, EpisodeRunner] = {}


def _worker_runner(runner_kwargs: dict[str, Any], grounding: Any) -> EpisodeRunner:
    """This worker process's runner for ``runner_kwargs`` (built once, like the pool's initializer)."""
    key = json.dumps(runner_kwargs, sort_keys=True, default=str) + (grounding.token if grounding else "")
    runner = _RUNNERS.get(key)
    if runner is None:
        import cv2
        import torch

        torch.set_num_threads(1)
        cv2.setNumThreads(1)
        for old in _RUNNERS.values():
            old.close()
        _RUNNERS.clear()
        if grounding is not None:
            from sgnav.evaluation.ray_grounding import RemoteGroundingRunner

            runner = RemoteGroundingRunner(grounding, **runner_kwargs)
        else:
            runner = EpisodeRunner(**runner_kwargs)
        _RUNNERS[key] = runner
    return runner


def run_chunk(runner_kwargs: dict[str, Any], jobs: list[Job], grounding: Any = None) -> list[EpisodeRecord]:
    """The Ray task: run ``jobs`` in this worker and return their records (written by the driver)."""
    runner = _worker_runner(runner_kwargs, grounding)
    return [runner.run(j.cell, j.seed, j.index, key=f"{j.folder}/{j.index}").record for j in jobs]


# --------------------------------------------------------------------------- driver side
def run_jobs(
    options: RayOptions, jobs: Sequence[Job], runner_kwargs: dict[str, Any], local_cpus: int
) -> Iterator[tuple[Job, EpisodeRecord]]:
    """Run ``jobs`` as Ray tasks; yields ``(job, record)`` as each task finishes, for the caller to
    write through its store.

    Args:
        options: Where and how to run.
        jobs: The episodes still missing, in plan order.
        runner_kwargs: :class:`EpisodeRunner` arguments (the run's backend, checkpoints, step limit).
        local_cpus: CPUs of a local Ray instance started for the run (``--workers``).
    """
    if not jobs:
        return
    # workers may run elsewhere than the driver's folder: give them absolute paths
    runner_kwargs = {
        k: Path(v).resolve() if isinstance(v, Path) and Path(v).exists() else v
        for k, v in runner_kwargs.items()
    }
    pooled = runner_kwargs.get("backend") == "hf" and options.grounding_actor
    # a local instance gets a CPU more for the grounding actor, so --workers N still runs N episodes
    with ray_session(options.settings, num_cpus=local_cpus + int(pooled)) as ray:
        size = chunk_size(len(jobs), cluster_cpus(ray), options.chunk)
        task = ray.remote(run_chunk).options(
            num_cpus=1,
            max_retries=options.settings.max_retries,
            retry_exceptions=False,  # an error in an episode is a bug or a bad config: report it at once
            name="sgnav-eval-episodes",
        )
        grounding = None
        if pooled:
            from sgnav.evaluation.ray_grounding import start_grounding_pool

            grounding = start_grounding_pool(ray, runner_kwargs, options.settings)
        try:
            kwargs_ref = ray.put(runner_kwargs)
            pending = {task.remote(kwargs_ref, chunk, grounding): chunk for chunk in chunks(jobs, size)}
            for chunk, records in completed(ray, pending):
                if len(records) != len(chunk):
                    raise RuntimeError(
                        f"a Ray task returned {len(records)} records for {len(chunk)} episodes"
                    )
                for job, record in zip(chunk, records, strict=True):
                    if (record.policy_seed, record.episode_index) != (job.seed, job.index):
                        raise RuntimeError(
                            f"a Ray task returned episode {record.key} for {job.folder}/{job.index}"
                        )
                    yield job, record
        finally:
            if grounding is not None:
                from sgnav.evaluation.ray_grounding import stop_grounding_pool

                stop_grounding_pool(ray, grounding)
