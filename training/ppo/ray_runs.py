"""``sgnav train --all --ray``: every (method, seed) training run as one Ray task.

Each run is a task declaring the CPUs it uses (1 with the ``dummy`` vector env, ``n_envs`` with
``subproc``). The task trains exactly as :func:`training.ppo.train.run_training` does locally (same
seeds, same weights), into a scratch folder of its worker, and returns the final zip and the run record;
the driver writes both into ``out`` atomically, where a local run would have written them, so nothing
needs a shared filesystem and ``write_manifest`` sees local and Ray runs alike.

Periodic checkpoints (``--resume``) go to ``runs_dir`` on the worker's node, resolved to an absolute
path on the driver: on one machine, or a cluster sharing that path, ``--resume`` continues any run.
A worker killed mid-run is retried by Ray (``max_retries``) from the start of that run, so a retried run
still gives the weights of an uninterrupted one.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from services.files import atomic_write_bytes
from services.ray_cluster import RaySettings, completed, ray_session
from training.ppo.callbacks import write_json_atomic
from training.ppo.config import TrainConfig


def run_cpus(config: TrainConfig) -> int:
    """CPUs one run keeps busy: its env processes with ``subproc``, else one."""
    return int(config.n_envs) if config.vec_env == "subproc" else 1


def train_task(config_json: str, resume: bool) -> dict[str, Any]:
    """The Ray task: one training run in a scratch ``out``; returns its record and final zip bytes."""
    import cv2

    from training.ppo.train import run_training

    cv2.setNumThreads(1)
    config = TrainConfig.model_validate_json(config_json)
    with tempfile.TemporaryDirectory(prefix=f"sgnav-{config.run_name}-") as scratch:
        local = config.model_copy(update={"out": Path(scratch), "progress_bar": False})
        record = run_training(local, resume=resume)
        data = (Path(scratch) / f"{config.run_name}.zip").read_bytes()
    return {"record": record, "zip": data}


def store_run(config: TrainConfig, result: dict[str, Any]) -> dict[str, Any]:
    """Write a finished run's zip and record into ``config.out`` (atomically); returns the record."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / f"{config.run_name}.zip", result["zip"], fsync=True)
    write_json_atomic(out / f"{config.run_name}.json", result["record"])
    return result["record"]


def train_on_ray(
    configs: Sequence[TrainConfig],
    resume: bool,
    settings: RaySettings,
    local_cpus: int,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``configs`` as Ray tasks; each finished run is stored at once and passed to ``on_done``.

    Args:
        configs: The runs (validated).
        resume: Continue each run from its newest periodic checkpoint.
        settings: Where to run.
        local_cpus: CPUs of a local Ray instance started for the run.
        on_done: Called with each run's record as it is stored (progress, logging).
    """
    records: list[dict[str, Any]] = []
    if not configs:
        return records
    configs = [c.model_copy(update={"runs_dir": Path(c.runs_dir).resolve()}) for c in configs]
    with ray_session(settings, num_cpus=local_cpus) as ray:
        task = ray.remote(train_task)
        pending = {
            task.options(
                num_cpus=run_cpus(config),
                max_retries=settings.max_retries,
                retry_exceptions=False,
                name=f"sgnav-train-{config.run_name}",
            ).remote(config.model_dump_json(), resume): config
            for config in configs
        }
        for config, result in completed(ray, pending):
            record = store_run(config, result)
            records.append(record)
            if on_done is not None:
                on_done(record)
    return records
