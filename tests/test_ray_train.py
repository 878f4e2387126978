"""``sgnav train --all --ray``: each run a Ray task, stored where a local run stores it, same weights.

A local Ray instance (2 CPUs, no dashboard) is started for the module and shut down after it; the
runs are the ``ci`` preset cut to 256 steps.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from services.ray_cluster import RaySettings  # noqa: E402
from training.ppo.config import build_config  # noqa: E402
from training.ppo.ray_runs import run_cpus  # noqa: E402
from training.ppo.train_all import MANIFEST, run_all  # noqa: E402

TINY_PPO = {"n_steps": 128, "batch_size": 64, "n_epochs": 1}
RUNS = (("oracle", 0), ("no_target", 0))


@pytest.fixture(scope="module")
def local_ray():
    ray.init(
        address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False
    )
    yield ray
    ray.shutdown()


def _overrides(root: Path) -> dict:
    return {
        "out": root / "out",
        "runs_dir": root / "runs",
        "timesteps": 256,
        "eval_episodes_per_task": 1,
        "ppo": TINY_PPO,
    }


def _weights(path: Path) -> bytes:
    with zipfile.ZipFile(path) as archive:
        return archive.read("policy.pth")


def test_ray_training_gives_the_local_weights_and_manifest(local_ray, tmp_path):
    methods, seeds = ("oracle", "no_target"), (0,)
    local = run_all("ci", None, _overrides(tmp_path / "local"), methods=methods, seeds=seeds)
    remote = run_all(
        "ci", None, _overrides(tmp_path / "ray"), methods=methods, seeds=seeds, ray=RaySettings()
    )
    assert json.loads((tmp_path / "ray" / "out" / MANIFEST).read_text()) == remote
    assert [e["file"] for e in remote["checkpoints"]] == [e["file"] for e in local["checkpoints"]]
    for method, seed in RUNS:
        name = f"{method}_seed{seed}"
        assert _weights(tmp_path / "ray" / "out" / f"{name}.zip") == _weights(
            tmp_path / "local" / "out" / f"{name}.zip"
        )
        records = [
            json.loads((tmp_path / side / "out" / f"{name}.json").read_text()) for side in ("local", "ray")
        ]
        for key in ("timesteps", "episodes", "train_outcomes", "eval"):
            assert records[0][key] == records[1][key], key
        # periodic checkpoints (for --resume) were written by the worker into runs_dir
        assert list((tmp_path / "ray" / "runs" / name / "checkpoints").iterdir())
    assert not list((tmp_path / "ray" / "out").glob("*.tmp*"))


def test_cli_ray_needs_all_and_cpus_follow_the_vec_env(tmp_path):
    from typer.testing import CliRunner

    from sgnav.cli import build_app

    result = CliRunner().invoke(build_app(), ["train", "--preset", "ci", "--ray", "--out", str(tmp_path)])
    assert result.exit_code != 0 and "--all" in (result.output + str(result.exception))
    assert run_cpus(build_config("ci", method="oracle")) == 1
    assert run_cpus(build_config("ci", method="oracle", vec_env="subproc", n_envs=3)) == 3
