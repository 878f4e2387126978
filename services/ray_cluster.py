"""Connecting to Ray for the offline work that runs as Ray tasks (``sgnav eval --ray``, ``sgnav train --all
--ray``): which cluster, how a local instance is started, and waiting on tasks in completion order.

Ray is an optional dependency (``pip install -e '.[ray]'``); it is imported only here, inside functions,
so nothing imports it unless ``--ray`` was given.

Where the tasks run (:attr:`RaySettings.address`):

* ``None``: the cluster named by ``RAY_ADDRESS`` when that is set (``ray job submit`` sets it for the
  job's driver), else a local Ray instance started for the run (``num_cpus`` CPUs) and stopped after it;
* ``"local"``: always a new local instance;
* ``"auto"``: the cluster this machine belongs to (``ray start --head`` / ``ray start --address``);
* ``"ray://host:10001"``: a remote cluster through Ray Client.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from services.errors import ConfigError, SGNavError

#: Retries of a task whose worker process died (killed, out of memory, node lost). A retried task runs
#: again from its start; results reach the store only from a finished task, so none is counted twice.
DEFAULT_MAX_RETRIES = 3


@dataclass(frozen=True)
class RaySettings:
    """How one run uses Ray (the CLI's ``--ray``, ``--ray-address``, ``--ray-dashboard``)."""

    address: str | None = None
    #: Start the dashboard with a local instance (off by default: it costs a process and a port).
    dashboard: bool = False
    max_retries: int = DEFAULT_MAX_RETRIES

    def describe(self) -> str:
        address = self.address or os.environ.get("RAY_ADDRESS") or "local"
        return f"Ray ({address})"


def require_ray() -> Any:
    """The ``ray`` module, or a one-line ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--ray needs Ray: install the optional extra with pip install -e '.[ray]'"
        ) from None
    return ray


def _target(settings: RaySettings) -> str | None:
    """The address to connect to, or None to start a local instance."""
    address = settings.address if settings.address is not None else os.environ.get("RAY_ADDRESS")
    if address in (None, "", "local"):
        return None
    if address != "auto" and not address.startswith("ray://") and ":" not in address:
        raise ConfigError(f"--ray-address {address!r}: use auto, ray://HOST:10001, HOST:6379 or local")
    return address


@contextmanager
def ray_session(settings: RaySettings, num_cpus: int, num_gpus: int | None = None) -> Iterator[Any]:
    """Ray, connected as ``settings`` say, for the duration of the block.

    A Ray already initialised in this process (a test's, a notebook's) is used as it is and left running;
    otherwise the connection (or the local instance started for the run) is shut down afterwards.

    Args:
        settings: Where to run.
        num_cpus: CPUs of a local instance (ignored when connecting to a cluster: its nodes decide).
        num_gpus: GPUs of a local instance (None: Ray detects them).
    """
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    address = _target(settings)
    if address is None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        ray.init(
            address="local",
            num_cpus=int(num_cpus),
            num_gpus=num_gpus,
            include_dashboard=settings.dashboard,
            log_to_driver=False,
            configure_logging=False,
        )
    elif address.startswith("ray://"):
        ray.init(address=address)
    else:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus(ray: Any) -> int:
    """CPUs of the connected cluster (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def cluster_gpus(ray: Any) -> float:
    """GPUs of the connected cluster (0 without any)."""
    return float(ray.cluster_resources().get("GPU", 0.0))


def completed(ray: Any, pending: dict[Any, Any]) -> Iterator[tuple[Any, Any]]:
    """``(tag, result)`` of each object ref of ``pending`` (ref -> tag) as its task finishes.

    A task that failed for good (its retries spent, or an exception in the task) raises here; a
    project error raised in a task (a missing checkpoint, a bad config) is raised as itself, so the CLI
    reports it in one line. When the caller stops early (an error, Ctrl-C, ``break``) the tasks not yet
    finished are cancelled.
    """
    from ray.exceptions import RayTaskError

    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                tag = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except RayTaskError as error:
                    cause = getattr(error, "cause", None)
                    if isinstance(cause, SGNavError):
                        raise cause from None
                    raise
                yield tag, result
    finally:
        for ref in pending:
            try:
                ray.cancel(ref)
            except Exception:  # noqa: BLE001 - best effort: the session is going away
                pass
