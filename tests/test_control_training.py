"""PPO training end to end: every method, seeding, resume, budgets, configuration errors."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

from services.errors import ConfigError

TINY_PPO = {"n_steps": 128, "batch_size": 64, "n_epochs": 1}


def _config(tmp_path: Path, method: str, **overrides):  # type: ignore[no-untyped-def]
    from training.ppo.train import build_config

    values = {
        "method": method,
        "seed": 0,
        "out": tmp_path / "out",
        "runs_dir": tmp_path / "runs",
        "progress_bar": False,
        "eval_episodes_per_task": 0,
        **overrides,
    }
    return build_config("ci", **values)


@pytest.mark.parametrize(
    "method",
    [
        "oracle",
        "no_target",
        pytest.param("sgnav", marks=pytest.mark.slow),
        pytest.param("vision_only", marks=pytest.mark.slow),
    ],
)
def test_ci_preset_trains_every_method_end_to_end(tmp_path: Path, method: str) -> None:
    from control_client.policies import load_policy
    from training.ppo.train import run_training

    record = run_training(_config(tmp_path, method, timesteps=2048, eval_episodes_per_task=1))
    out = tmp_path / "out"
    assert record["timesteps"] >= 2048 and record["episodes"] >= 0
    assert set(record["eval"]) >= {"task1", "task2", "task3"}
    saved = json.loads((out / f"{method}_seed0.json").read_text())
    assert saved["method"] == method and saved["commit"]
    assert list((tmp_path / "runs" / f"{method}_seed0" / "tensorboard").rglob("events.out.tfevents*"))
    model = load_policy(method, 0, out)
    assert model.num_timesteps == record["timesteps"]


def _weights(path: Path) -> bytes:
    with zipfile.ZipFile(path) as archive:
        return archive.read("policy.pth")


def test_same_seed_same_policy_other_seed_other_policy(tmp_path: Path) -> None:
    from training.ppo.train import run_training

    runs = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        cfg = _config(tmp_path / name, "oracle", seed=seed, timesteps=256, ppo=TINY_PPO)
        run_training(cfg)
        runs[name] = _weights(tmp_path / name / "out" / f"oracle_seed{seed}.zip")
    assert runs["a"] == runs["b"]
    assert runs["a"] != runs["c"]


def test_resume_continues_from_the_latest_checkpoint(tmp_path: Path) -> None:
    from training.ppo.callbacks import latest_checkpoint
    from training.ppo.train import run_training

    first = run_training(_config(tmp_path, "no_target", timesteps=256, checkpoint_every=128, ppo=TINY_PPO))
    assert first["timesteps"] == 256
    found = latest_checkpoint(tmp_path / "runs" / "no_target_seed0" / "checkpoints")
    assert found is not None and found[1]["timesteps"] == 256
    second = run_training(
        _config(
            tmp_path, "no_target", timesteps=1024, checkpoint_every=128, ppo=TINY_PPO, keep_checkpoints=2
        ),
        resume=True,
    )
    assert second["timesteps"] == 1024  # 768 more, not 1024 from scratch
    # only the newest two checkpoints stay, each with its sidecar
    kept = sorted(p.name for p in (tmp_path / "runs" / "no_target_seed0" / "checkpoints").iterdir())
    assert kept == [f"step_{n:09d}.{ext}" for n in (768, 1024) for ext in ("json", "zip")]


def _policy_weights(path: Path) -> dict:
    """The policy tensors of an SB3 zip (the optimizer left out: shipped zips have none)."""
    import io

    import torch

    with zipfile.ZipFile(path) as archive:
        return torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)


@pytest.mark.parametrize("method", ["no_target", "oracle", pytest.param("sgnav", marks=pytest.mark.slow)])
def test_resume_continues_an_interrupted_run_exactly(tmp_path: Path, method: str) -> None:
    """Three rollouts straight through; the same run stopped after one (and, separately, after two,
    its later checkpoints lost) and resumed: the same final policy, tensor for tensor."""
    import shutil

    import torch

    from training.ppo.callbacks import latest_checkpoint
    from training.ppo.train import run_training

    ppo = {**TINY_PPO, "n_epochs": 2}  # two epochs: minibatch order draws on numpy's RNG
    # Episodes of at most 150 steps: some end inside a rollout (fresh unseeded resets), some
    # are unfinished at every checkpoint (replayed on resume).
    common = {"checkpoint_every": 256, "ppo": ppo, "env": {"max_episode_steps": 150}}
    straight = run_training(_config(tmp_path / "straight", method, timesteps=768, **common))
    run = f"{method}_seed0"
    reference = _policy_weights(tmp_path / "straight" / "out" / f"{run}.zip")

    run_training(_config(tmp_path / "split", method, timesteps=256, **common))
    resumed = run_training(_config(tmp_path / "split", method, timesteps=768, **common), resume=True)

    # A run killed after its second checkpoint: only checkpoints up to 512 steps survive.
    killed = tmp_path / "killed"
    shutil.copytree(tmp_path / "straight" / "runs", killed / "runs")
    checkpoints = killed / "runs" / run / "checkpoints"
    for late in checkpoints.glob("step_000000768.*"):
        late.unlink()
    assert latest_checkpoint(checkpoints)[1]["timesteps"] == 512
    from_kill = run_training(_config(killed, method, timesteps=768, **common), resume=True)

    for record, folder in ((resumed, "split"), (from_kill, "killed")):
        assert record["timesteps"] == straight["timesteps"] == 768
        assert record["episodes"] == straight["episodes"]
        assert record["train_outcomes"] == straight["train_outcomes"]
        weights = _policy_weights(tmp_path / folder / "out" / f"{run}.zip")
        assert weights.keys() == reference.keys()
        assert all(torch.equal(weights[k], reference[k]) for k in reference), folder


def _optimizer_rate(path: Path) -> float:
    import io

    import torch

    with zipfile.ZipFile(path) as archive:
        state = torch.load(io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True)
    return float(state["param_groups"][0]["lr"])


def test_linear_learning_rate_falls_over_the_budget_and_resumes_exactly(tmp_path: Path) -> None:
    """Each update's rate is the schedule's at the share of the budget spent before it; a run killed
    after its second checkpoint resumes onto the same rates and the same final policy."""
    import shutil

    import torch

    from training.ppo.config import PPOSettings
    from training.ppo.train import run_training

    ppo = {**TINY_PPO, "learning_rate_schedule": "linear", "learning_rate_end": 0.25}
    settings = PPOSettings.model_validate(ppo)
    assert settings.rate_at(0.0) == pytest.approx(3e-4) and settings.rate_at(1.0) == pytest.approx(7.5e-5)
    assert settings.rate_at(2.0) == settings.rate_at(1.0)
    common = {"checkpoint_every": 256, "ppo": ppo, "env": {"max_episode_steps": 150}}
    straight = run_training(_config(tmp_path / "straight", "no_target", timesteps=768, **common))
    assert straight["ppo"]["learning_rate_schedule"] == "linear"
    checkpoints = tmp_path / "straight" / "runs" / "no_target_seed0" / "checkpoints"
    # A checkpoint is taken after its rollout's update, which ran at the rate of the steps spent by then.
    assert _optimizer_rate(checkpoints / "step_000000512.zip") == pytest.approx(settings.rate_at(512 / 768))
    assert _optimizer_rate(checkpoints / "step_000000768.zip") == pytest.approx(settings.rate_at(1.0))
    reference = _policy_weights(tmp_path / "straight" / "out" / "no_target_seed0.zip")

    killed = tmp_path / "killed"
    shutil.copytree(tmp_path / "straight" / "runs", killed / "runs")
    for late in (killed / "runs" / "no_target_seed0" / "checkpoints").glob("step_000000768.*"):
        late.unlink()
    run_training(_config(killed, "no_target", timesteps=768, **common), resume=True)
    weights = _policy_weights(killed / "out" / "no_target_seed0.zip")
    assert all(torch.equal(weights[k], reference[k]) for k in reference)

    constant = run_training(
        _config(tmp_path / "constant", "no_target", timesteps=768, **{**common, "ppo": TINY_PPO})
    )
    assert constant["ppo"]["learning_rate_schedule"] == "constant"
    other = _policy_weights(tmp_path / "constant" / "out" / "no_target_seed0.zip")
    assert not all(torch.equal(other[k], reference[k]) for k in reference)


def test_resuming_a_finished_run_trains_nothing_and_keeps_its_policy(tmp_path: Path) -> None:
    import torch

    from training.ppo.train import run_training

    common = {"timesteps": 256, "checkpoint_every": 256, "ppo": TINY_PPO}
    first = run_training(_config(tmp_path, "no_target", **common))
    before = _policy_weights(tmp_path / "out" / "no_target_seed0.zip")
    again = run_training(_config(tmp_path, "no_target", **common), resume=True)
    assert again["timesteps"] == first["timesteps"] == 256 and again["episodes"] == first["episodes"]
    after = _policy_weights(tmp_path / "out" / "no_target_seed0.zip")
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_continue_from_takes_a_finished_run_to_a_larger_budget(tmp_path: Path) -> None:
    import torch

    from training.ppo.train import run_training

    common = {"ppo": TINY_PPO, "n_envs": 2, "env": {"max_episode_steps": 20}}
    first = run_training(_config(tmp_path / "one", "no_target", episodes=30, **common))
    shipped = tmp_path / "one" / "out"
    before = _policy_weights(shipped / "no_target_seed0.zip")

    def second_stage(name: str) -> dict:
        return run_training(
            _config(tmp_path / name, "no_target", episodes=60, continue_from=shipped, **common)
        )

    second = second_stage("two")
    # It went on from the first stage's steps and episodes, to the larger budget, and trained.
    assert second["episodes"] >= 60 and second["timesteps"] > first["timesteps"]
    assert sum(second["train_outcomes"].values()) == second["episodes"]
    assert [stage["episodes"] for stage in second["stages"]] == [first["episodes"], second["episodes"]]
    assert second["stages"][1]["continued_from"] == str(shipped)
    after = _policy_weights(tmp_path / "two" / "out" / "no_target_seed0.zip")
    assert any(not torch.equal(before[k], after[k]) for k in before)
    # Seeded like every run: the same continuation gives the same policy.
    second_stage("three")
    again = _policy_weights(tmp_path / "three" / "out" / "no_target_seed0.zip")
    assert all(torch.equal(after[k], again[k]) for k in after)
    # The shipped first stage is read, never rewritten.
    assert all(torch.equal(before[k], v) for k, v in _policy_weights(shipped / "no_target_seed0.zip").items())


def test_a_resumed_continuation_keeps_its_first_stage_and_its_wall_time(tmp_path: Path) -> None:
    from training.ppo.train import run_training

    common = {"ppo": TINY_PPO, "n_envs": 2, "env": {"max_episode_steps": 20}}
    first = run_training(_config(tmp_path / "one", "no_target", episodes=30, **common))
    shipped = tmp_path / "one" / "out"
    second = run_training(_config(tmp_path, "no_target", episodes=60, continue_from=shipped, **common))
    # On from the second stage's last checkpoint (exactly), to a still larger budget.
    third = run_training(
        _config(tmp_path, "no_target", episodes=90, continue_from=shipped, **common), resume=True
    )
    assert third["episodes"] >= 90 and third["timesteps"] > second["timesteps"]
    assert [stage["episodes"] for stage in third["stages"]] == [first["episodes"], third["episodes"]]
    # Wall time: the second stage's invocations add up; the record's total adds the first stage's.
    assert third["stages"][1]["wall_s"] >= second["stages"][1]["wall_s"]
    assert third["wall_s"] == round(third["stages"][0]["wall_s"] + third["stages"][1]["wall_s"], 1)
    assert sum(third["train_outcomes"].values()) == third["episodes"]


def test_continue_from_refuses_other_settings_a_spent_budget_and_missing_files(tmp_path: Path) -> None:
    from training.ppo.train import run_training

    common = {"ppo": TINY_PPO, "n_envs": 2, "env": {"max_episode_steps": 20}}
    run_training(_config(tmp_path, "no_target", episodes=6, **common))
    shipped = tmp_path / "out"
    with pytest.raises(ConfigError, match="already trained .* give a larger --episodes"):
        run_training(_config(tmp_path / "b", "no_target", episodes=6, continue_from=shipped, **common))
    with pytest.raises(ConfigError, match="its n_envs is 2, this run's is 3"):
        run_training(
            _config(
                tmp_path / "c", "no_target", episodes=12, continue_from=shipped, **{**common, "n_envs": 3}
            )
        )
    with pytest.raises(ConfigError, match="its ppo is"):
        other_ppo = {**TINY_PPO, "learning_rate": 1e-3}
        run_training(
            _config(
                tmp_path / "d",
                "no_target",
                episodes=12,
                continue_from=shipped,
                **{**common, "ppo": other_ppo},
            )
        )
    with pytest.raises(ConfigError, match="oracle_seed0.zip and its run record oracle_seed0.json"):
        run_training(_config(tmp_path / "e", "oracle", episodes=12, continue_from=shipped, **common))


def test_resume_refuses_a_checkpoint_the_code_no_longer_replays(tmp_path: Path) -> None:
    from training.ppo.callbacks import latest_checkpoint
    from training.ppo.train import run_training

    common = {"checkpoint_every": 256, "ppo": TINY_PPO}
    run_training(_config(tmp_path, "no_target", timesteps=256, **common))
    path, state = latest_checkpoint(tmp_path / "runs" / "no_target_seed0" / "checkpoints")
    journal = state["resume"]["journals"][0]
    journal["actions"][0] = [-journal["actions"][0][0] or 0.5, journal["actions"][0][1]]  # another past
    path.with_suffix(".json").write_text(json.dumps(state))
    with pytest.raises(ConfigError, match="environment 0: replaying episode seed"):
        run_training(_config(tmp_path, "no_target", timesteps=512, **common), resume=True)
    with pytest.raises(ConfigError, match="same --n-envs"):
        run_training(_config(tmp_path, "no_target", timesteps=512, n_envs=3, **common), resume=True)


def test_episode_budget_stops_training(tmp_path: Path) -> None:
    from training.ppo.train import run_training

    # A very short step limit makes episodes end fast; the budget counts all envs together.
    record = run_training(
        _config(tmp_path, "no_target", episodes=6, n_envs=2, ppo=TINY_PPO, env={"max_episode_steps": 20})
    )
    assert 6 <= record["episodes"] <= 7
    assert record["timesteps"] < 2 * 128 * 2
    # The record states what the run was given beside what it used.
    assert record["budget"] == {"episodes": 6, "timesteps": None} and record["protocol"] == "paper"


def test_config_errors_name_the_field(tmp_path: Path) -> None:
    from training.ppo.train import build_config

    with pytest.raises(ConfigError, match="preset 'fast' is unknown"):
        build_config("fast")
    with pytest.raises(ConfigError, match="ppo.learning_rate"):
        build_config("quick", ppo={"learning_rate": -1.0})
    with pytest.raises(ConfigError, match="method 'bogus'"):
        build_config("quick", method="bogus")
    # equal budgets: every method the same episodes and hyper-parameters (issue 11)
    quick = {m: build_config("quick", method=m) for m in ("sgnav", "oracle", "no_target", "vision_only")}
    assert all((c.episodes, c.timesteps, c.ppo) == (1000, None, quick["sgnav"].ppo) for c in quick.values())
    paper = build_config("paper")
    assert paper.episodes == 9000 and paper.timesteps is None
    assert build_config("paper", timesteps=10).episodes is None


def test_cli_rejects_bad_input_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sgnav.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("ppo: [1, 2]\n")
    for args, words in (
        (["--method", "bogus"], "method 'bogus' is unknown"),
        (["--config", str(bad)], "field 'ppo'"),
        (["--config", str(tmp_path / "none.yaml")], "no such file"),
        (["--preset", "fast"], "preset 'fast' is unknown"),
    ):
        with pytest.raises(SystemExit) as exit_:
            main(["train", *args, "--out", str(tmp_path)])
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and err.startswith("error:") and words in err, err
    assert not list(tmp_path.glob("*.zip"))


@pytest.mark.slow
def test_train_all_two_at_a_time_writes_the_manifest(tmp_path: Path) -> None:
    from training.ppo.train_all import MANIFEST, manifest_table, run_all

    overrides = {
        "out": tmp_path / "out",
        "runs_dir": tmp_path / "runs",
        "timesteps": 256,
        "eval_episodes_per_task": 1,
        "ppo": TINY_PPO,
    }
    manifest = run_all("ci", None, overrides, methods=("oracle", "no_target"), seeds=(0,), parallel=2)
    entries = {(e["method"], e["seed"]): e for e in manifest["checkpoints"]}
    assert set(entries) == {("oracle", 0), ("no_target", 0)}
    for entry in entries.values():
        assert entry["timesteps"] == 256 and entry["commit"] and entry["date"] and entry["bytes"] > 0
        assert entry["budget"] == {"episodes": None, "timesteps": 256} and entry["protocol"] == "paper"
        assert set(entry["eval"]) >= {"task1", "task2", "task3"}
    assert json.loads((tmp_path / "out" / MANIFEST).read_text()) == manifest
    table = manifest_table(manifest)
    assert "| oracle | 256 |" in table and "| no_target | 256 |" in table


def test_training_envs_skip_what_only_evaluation_reads() -> None:
    from training.ppo.config import build_config
    from training.ppo.train import make_vec_env

    vec = make_vec_env(build_config("ci", method="oracle"))
    try:
        env = vec.envs[0].unwrapped
        assert not env.config.truth_in_info and not env.config.compute_shortest_path
        vec.seed(100_000_000)
        vec.reset()
        for _ in range(12):
            *_, infos = vec.step([vec.action_space.sample() for _ in range(vec.num_envs)])
            assert all("refresh_truth" not in info for info in infos)
    finally:
        vec.close()
    # a run's own env settings still win
    vec = make_vec_env(build_config("ci", method="oracle", env={"truth_in_info": True}))
    try:
        assert vec.envs[0].unwrapped.config.truth_in_info
    finally:
        vec.close()


def test_training_vec_env_hands_out_each_steps_own_infos() -> None:
    """Infos are not deep-copied: each step's must still be new dicts, and an episode's end keeps
    its terminal observation and Monitor record while the env has already been reset."""
    import numpy as np

    from training.ppo.config import build_config
    from training.ppo.train import make_vec_env

    vec = make_vec_env(build_config("ci", method="no_target", env={"max_episode_steps": 6}))
    try:
        vec.seed(100_000_000)
        observations = vec.reset()
        previous: list[dict] = []
        for step in range(1, 14):
            observations, _, dones, infos = vec.step(np.zeros((vec.num_envs, 2), np.float32))
            assert all(info is not old for info in infos for old in previous)
            assert all("scribbled" not in info for info in infos)
            infos[0]["scribbled"] = True  # a caller's change stays in its own step's dict
            previous = list(infos)
            if step % 6 == 0:
                assert dones.all()
                for k, info in enumerate(infos):
                    assert info["outcome"] == "timeout" and info["episode"]["l"] == 6
                    assert info["terminal_observation"].shape == observations[k].shape
                    assert vec.envs[k].unwrapped.elapsed_steps == 0  # already reset
            else:
                assert not dones.any()
    finally:
        vec.close()
