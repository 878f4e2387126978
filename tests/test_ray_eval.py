"""``sgnav eval --ray``: the same episodes and tables as a local run, resume across the two, a worker
killed mid-task retried without an episode lost or counted twice.

One local Ray instance (2 CPUs, no dashboard) serves the module and is shut down after it; the
shipped checkpoints run short episodes (``STEPS``) of every Exp-1 cell (2 episodes each, seed 0).
"""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

import psutil  # noqa: E402

from services.errors import ConfigError  # noqa: E402
from services.ray_cluster import RaySettings, _target  # noqa: E402
from sgnav.evaluation.config import EPISODES_DIR, EvalConfig  # noqa: E402
from sgnav.evaluation.episodes import EpisodeStore  # noqa: E402
from sgnav.evaluation.ray_backend import RayOptions, chunk_size, chunks  # noqa: E402
from sgnav.evaluation.runner import run  # noqa: E402
from tests.conftest import wait_until  # noqa: E402

#: Short episodes keep the module fast; the protocol's episodes have 600 steps.
STEPS = 80
#: The name of an episode task's worker process while it runs one (``ray::<task name>``).
TASK_TITLE = "ray::sgnav-eval-episodes"


@pytest.fixture(scope="module")
def local_ray():
    ray.init(
        address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False
    )
    yield ray
    ray.shutdown()


def _config(out: Path, **kw) -> EvalConfig:
    fields = dict(
        experiments=["exp1"],
        episodes=2,
        seeds=(0,),
        out=out,
        max_episode_steps=STEPS,
        plots=False,
        gallery=False,
        progress=False,
    )
    fields.update(kw)
    return EvalConfig(**fields)


def _episodes(out: Path) -> dict[str, bytes]:
    root = out / EPISODES_DIR
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    """A local run in this process (no Ray): the reference every Ray run must equal."""
    out = tmp_path_factory.mktemp("local") / "B"
    result = run(_config(out))
    assert result.complete and result.new_episodes == len(_episodes(out)) >= 24  # 12+ cells x 2
    return out


def _total(clean: Path) -> int:
    return len(_episodes(clean))


def _invoke(args: list[str]) -> None:
    from typer.testing import CliRunner

    from sgnav.cli import build_app

    result = CliRunner().invoke(build_app(), args)
    assert result.exit_code == 0, result.output + repr(result.exception)


def test_ray_run_writes_the_same_rows_as_a_local_run(local_ray, clean, tmp_path):
    # The check, through the CLI: `sgnav eval --experiment 1 --episodes 2 --seeds 0 --ray --out A`
    # (this process's Ray is the local instance) against the same command without --ray (`clean`).
    out = tmp_path / "A"
    common = ["--experiment", "1", "--episodes", "2", "--seeds", "0", "--max-episode-steps", str(STEPS)]
    common += ["--no-plots", "--no-gallery", "--no-progress"]
    _invoke(["eval", *common, "--ray", "--out", str(out)])
    assert (out / "exp1.csv").read_bytes() == (clean / "exp1.csv").read_bytes()
    assert _episodes(out) == _episodes(clean)  # every record byte for byte, none extra


def test_resume_crosses_local_and_ray_runs(local_ray, clean, tmp_path):
    out = tmp_path / "C"
    first = run(_config(out, limit=5))  # local, stopped after 5 episodes
    assert not first.complete and first.new_episodes == 5
    with pytest.raises(ConfigError, match="--resume"):
        run(_config(out), ray=RayOptions())
    resumed = run(_config(out, resume=True), ray=RayOptions(chunk=3))  # the rest on Ray
    assert resumed.complete and resumed.new_episodes == _total(clean) - 5
    assert (out / "exp1.csv").read_bytes() == (clean / "exp1.csv").read_bytes()
    assert _episodes(out) == _episodes(clean)
    again = run(_config(out, resume=True), ray=RayOptions())  # nothing left to run
    assert again.new_episodes == 0


def test_a_worker_killed_mid_task_is_retried_without_losing_or_repeating_episodes(local_ray, clean, tmp_path):
    killed: list[int] = []
    stop = threading.Event()

    def kill_first_busy_worker() -> None:
        # Only this test's processes: the workers are children of the raylet this process started.
        def busy() -> bool:
            if stop.is_set():
                return True
            for process in psutil.Process().children(recursive=True):
                try:
                    if process.cmdline()[:1] == [TASK_TITLE]:
                        os.kill(process.pid, signal.SIGKILL)
                        killed.append(process.pid)
                        return True
                except (psutil.Error, IndexError):
                    continue
            return False

        wait_until(busy, 120, "an episode task running in a Ray worker", poll_s=0.05)

    killer = threading.Thread(target=kill_first_busy_worker, daemon=True)
    out = tmp_path / "K"
    writes: list[str] = []
    original = EpisodeStore.write

    def counting_write(self, cell, record):  # noqa: ANN001, ANN202
        writes.append(f"{cell}/{record.policy_seed}/{record.episode_index}")
        return original(self, cell, record)

    EpisodeStore.write = counting_write  # type: ignore[method-assign]
    try:
        killer.start()
        # Chunks of 4 episodes: the killed task had others in flight, all of them are run again.
        result = run(_config(out), ray=RayOptions(RaySettings(max_retries=3), chunk=4))
    finally:
        EpisodeStore.write = original  # type: ignore[method-assign]
        stop.set()
        killer.join(timeout=10)
    assert killed, "no worker was killed"
    assert result.complete and result.new_episodes == _total(clean)
    assert len(writes) == _total(clean) == len(set(writes))  # each episode written once
    assert (out / "exp1.csv").read_bytes() == (clean / "exp1.csv").read_bytes()
    assert _episodes(out) == _episodes(clean)  # no temporary or partial file left behind


def test_chunks_and_addresses(monkeypatch):
    assert chunk_size(24, 2) == 3 and chunk_size(12_900, 2) == 10 and chunk_size(1, 64) == 1
    assert chunk_size(100, 2, requested=7) == 7
    assert [len(c) for c in chunks(list(range(10)), 4)] == [4, 4, 2]
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert _target(RaySettings()) is None and _target(RaySettings("local")) is None
    assert _target(RaySettings("auto")) == "auto"
    assert _target(RaySettings("ray://head:10001")) == "ray://head:10001"
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")  # set by `ray job submit` for the job's driver
    assert _target(RaySettings()) == "10.0.0.1:6379" and _target(RaySettings("local")) is None
    with pytest.raises(ConfigError, match="--ray-address"):
        _target(RaySettings("somewhere"))


def test_an_error_in_a_task_is_the_project_error_in_one_line(local_ray, tmp_path):
    from services.errors import ModelNotFoundError

    empty = tmp_path / "no-checkpoints"
    empty.mkdir()
    with pytest.raises(ModelNotFoundError) as error:  # raised in a worker, not retried
        run(_config(tmp_path / "E", checkpoint_dir=empty), ray=RayOptions())
    assert "\n" not in str(error.value) and "sgnav train" in str(error.value)
