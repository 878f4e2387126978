"""Methods, target-state sources, safe checkpoint loading and fast inference (control_client)."""

from __future__ import annotations

import base64
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from control_client.methods import METHODS, PAPER_METHOD_IDS, check_method
from services.errors import ConfigError, ModelNotFoundError


@pytest.fixture(scope="module")
def ci_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Tiny oracle and vision_only policies (a few hundred PPO steps each), saved like shipped ones."""
    from training.ppo.train import build_config, run_training

    out = tmp_path_factory.mktemp("ci_models")
    for method in ("oracle", "vision_only"):
        cfg = build_config(
            "ci",
            method=method,
            seed=0,
            timesteps=256,
            out=out,
            runs_dir=out / "runs",
            eval_episodes_per_task=0,
            progress_bar=False,
            ppo={"n_steps": 128, "batch_size": 64, "n_epochs": 1},
        )
        run_training(cfg)
    return out


def test_methods_and_paper_ids() -> None:
    assert set(PAPER_METHOD_IDS) == set(METHODS) == {"sgnav", "oracle", "no_target", "vision_only"}
    with pytest.raises(ConfigError, match="'bogus'"):
        check_method("bogus")


def test_env_config_per_method() -> None:
    from control_client.policies import env_config_for

    assert env_config_for("vision_only").observation == "image"
    assert env_config_for("vision_only").image_size == (84, 84)
    for method in ("sgnav", "oracle", "no_target"):
        assert env_config_for(method).observation == "vector"
    assert env_config_for("oracle", layout="B", tasks=(3,)).tasks == (3,)
    with pytest.raises(ConfigError, match="refresh_intervall"):
        env_config_for("oracle", refresh_intervall=5)


def test_sources_per_method() -> None:
    from training.ppo.sources import GroundedSource, OracleSource, make_source

    grounded = make_source("sgnav")
    assert (
        isinstance(grounded, GroundedSource) and not grounded.privileged and grounded.frame_size == (320, 240)
    )
    oracle = make_source("oracle")
    assert isinstance(oracle, OracleSource) and oracle.privileged and oracle.frame_size is None
    assert make_source("no_target") is None and make_source("vision_only") is None


def test_oracle_z_is_the_truth_box_and_ages_like_the_cache() -> None:
    import dataclasses

    from grounding_service.config import GroundingConfig
    from services.target_state import Z_DIM, TargetState, build_target_state
    from training.ppo.envs import make_env

    env = make_env("oracle", 0, tasks=(1,))
    obs, info = env.reset(seed=3)
    truth = info["refresh_truth"]
    target = truth.get(truth.target_id)
    assert target.box is not None, "task 1's target should be in view at the start"
    t = GroundingConfig().thresholds
    expected = build_target_state(
        target.box,
        (truth.width, truth.height),
        target.visible_fraction,
        target.visible_fraction,
        t.alpha,
        t.beta,
    )
    assert TargetState.from_vector(obs[-Z_DIM:]) == expected
    for k in range(1, 5):  # between refreshes z_t keeps the box and ages by 1/max_age per step
        obs, *_ = env.step(np.zeros(2, np.float32))
        state = TargetState.from_vector(obs[-Z_DIM:])
        assert state == dataclasses.replace(expected, eta=state.eta)
        assert state.eta == pytest.approx(k / 10)


def test_grounded_source_is_never_given_truth() -> None:
    from training.ppo.envs import make_env
    from training.ppo.sources import GroundedSource

    seen: list[object] = []

    class Recording(GroundedSource):
        def refresh(self, frame, truth=None):  # type: ignore[no-untyped-def]
            seen.append(truth)
            assert frame is not None and frame.shape == (240, 320, 3)
            return super().refresh(frame, truth)

    env = make_env("sgnav", 0, tasks=(1,))
    source = Recording(env.target_source.grounder)
    env.target_source = source
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        obs, *_ = env.step(np.zeros(2, np.float32))
    assert seen == [None, None, None]
    np.testing.assert_allclose(obs[-8:], source.last_result.z_t, atol=1e-6)


def test_safe_load_roundtrip_and_fast_runner(ci_models: Path) -> None:
    from control_client.policies import load_policy, spaces_for
    from control_client.runner import PolicyRunner

    for method in ("oracle", "vision_only"):
        model = load_policy(method, 0, ci_models)
        runner = PolicyRunner(model)
        space = spaces_for(method)[0]
        space.seed(1)
        for _ in range(5):
            obs = space.sample()
            np.testing.assert_allclose(runner.act(obs), model.predict(obs, deterministic=True)[0], atol=1e-6)
        with zipfile.ZipFile(ci_models / f"{method}_seed0.zip") as archive:
            assert "policy.optimizer.pth" not in archive.namelist()


class _Trap:
    """Unpickling this writes a marker file: proof that code in a checkpoint ran."""

    marker = ""

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path(self.marker).write_text, ("pwned",))


def test_safe_load_never_unpickles(ci_models: Path, tmp_path: Path) -> None:
    import cloudpickle

    from control_client.policies import load_policy

    marker = tmp_path / "marker"
    trap = _Trap()
    trap.marker = str(marker)
    blob = {":type:": "<class 'object'>", ":serialized:": base64.b64encode(cloudpickle.dumps(trap)).decode()}
    source = ci_models / "oracle_seed0.zip"
    bad_dir = tmp_path / "bad"
    bad_dir.mkdir()
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(bad_dir / "oracle_seed0.zip", "w") as out:
        for item in archive.infolist():
            data = archive.read(item.filename)
            if item.filename == "data":
                doc = json.loads(data)
                doc["policy_kwargs"] = blob  # a known entry...
                doc["some_extra_entry"] = blob  # ...and one SB3 would unpickle as is
                data = json.dumps(doc).encode()
            out.writestr(item, data)
    model = load_policy("oracle", 0, bad_dir)
    assert not marker.exists()
    assert model.predict(np.zeros(28, np.float32), deterministic=True)[0].shape == (2,)


def test_load_errors_are_clear(ci_models: Path, tmp_path: Path) -> None:
    from control_client.policies import load_policy

    with pytest.raises(ModelNotFoundError, match="sgnav train --method no_target --seed 7"):
        load_policy("no_target", 7, tmp_path)
    (tmp_path / "vision_only_seed0.zip").write_bytes((ci_models / "oracle_seed0.zip").read_bytes())
    with pytest.raises(ConfigError, match="do not fit the 'vision_only' policy"):
        load_policy("vision_only", 0, tmp_path)
    (tmp_path / "oracle_seed1.zip").write_bytes(b"not a zip")
    with pytest.raises(ModelNotFoundError, match="not a stable-baselines3 zip"):
        load_policy("oracle", 1, tmp_path)


@pytest.mark.parametrize("protocol", ["paper", "randomised"])
def test_shipped_checkpoints_are_complete_small_and_load(protocol: str) -> None:
    from control_client.policies import load_policy, shipped_checkpoint_dir

    folder = shipped_checkpoint_dir(protocol)
    manifest = json.loads((folder / "manifest.json").read_text())
    entries = {(e["method"], e["seed"]): e for e in manifest["checkpoints"]}
    assert set(entries) == {(m, s) for m in METHODS for s in (0, 1, 2)}
    total = sum((folder / e["file"]).stat().st_size for e in entries.values())
    assert total < 30 * 2**20
    for (method, seed), entry in entries.items():
        assert entry["timesteps"] > 0 and entry["commit"] and entry["eval"]["task1"]["success_rate"] >= 0
        load_policy(method, seed, protocol=protocol)
    # both sets trained under the equal-budget rule: one budget in episodes for every run of a set, spent
    # in the same stages (each stage's budget the same for every run), no selection
    budgets = {json.dumps(e["budget"], sort_keys=True) for e in entries.values()}
    assert len(budgets) == 1 and json.loads(budgets.pop())["episodes"] >= 600
    stage_budgets = set()
    for entry in entries.values():
        record = json.loads((folder / entry["file"]).with_suffix(".json").read_text())
        stages = record.get("stages") or [record]
        assert len(stages) == entry["stages"] and stages[-1]["episodes"] == record["episodes"]
        stage_budgets.add(json.dumps([stage["budget"] for stage in stages], sort_keys=True))
    assert len(stage_budgets) == 1
    assert all(e["protocol"] == protocol and e["selection"].startswith("final") for e in entries.values())


@pytest.mark.parametrize("protocol", ["paper", "randomised"])
def test_shipped_sets_were_trained_with_their_settings_file(protocol: str) -> None:
    # training/ppo/data/<protocol>-set.yaml is the command's --config: it must give every run record's
    # settings, so the README's command retrains the set as shipped.
    import yaml

    from control_client.policies import shipped_checkpoint_dir
    from training.ppo.config import PPOSettings, build_config

    settings_file = Path(__file__).resolve().parents[1] / "training" / "ppo" / "data" / f"{protocol}-set.yaml"
    settings = yaml.safe_load(settings_file.read_text(encoding="utf-8"))
    for method in METHODS:
        for seed in (0, 1, 2):
            config = build_config("quick", settings, method=method, seed=seed).model_dump(mode="json")
            record = json.loads((shipped_checkpoint_dir(protocol) / f"{method}_seed{seed}.json").read_text())
            # A record from before a PPO setting existed was trained with that setting's default.
            trained_ppo = PPOSettings.model_validate(record["ppo"]).model_dump(mode="json")
            assert trained_ppo == config["ppo"] and record["env"] == config["env"], (method, seed)
            assert record["n_envs"] == config["n_envs"]
            assert record["budget"] == {"episodes": config["episodes"], "timesteps": config["timesteps"]}


def test_an_unknown_policy_protocol_is_refused() -> None:
    from control_client.policies import load_policy

    with pytest.raises(ConfigError, match="policy protocol 'harbour' is unknown"):
        load_policy("sgnav", 0, protocol="harbour")


def _write_records(folder: Path, envs: dict[str, dict]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, env in envs.items():
        (folder / f"{name}.json").write_text(json.dumps({"env": env}), encoding="utf-8")


def test_a_set_is_observed_through_the_sensor_its_records_name(tmp_path: Path) -> None:
    from control_client.policies import observation_settings

    sensor = {"rays_per_beam": 5}
    base = {"layout": "A", "protocol": "randomised"}
    _write_records(tmp_path / "fine", {f"{m}_seed0": {**base, "sensor": sensor} for m in METHODS})
    assert observation_settings(tmp_path / "fine") == {"sensor": sensor}
    # records without observation keys (a set trained with the defaults), or no records: no overrides
    _write_records(tmp_path / "plain", {"oracle_seed0": base, "sgnav_seed1": base})
    assert observation_settings(tmp_path / "plain") == {}
    assert observation_settings(tmp_path / "empty") == {}
    # one set observed two ways is refused, naming the key and both records
    _write_records(tmp_path / "mixed", {"oracle_seed0": {**base, "sensor": sensor}, "sgnav_seed0": base})
    with pytest.raises(ConfigError, match=r"different 'sensor' settings: oracle_seed0.json .* sgnav_seed0"):
        observation_settings(tmp_path / "mixed")


def test_evaluation_senses_as_the_set_was_trained(tmp_path: Path) -> None:
    from sgnav.evaluation.episode_loop import EpisodeRunner
    from sgnav.evaluation.experiments import Cell

    _write_records(tmp_path, {"oracle_seed0": {"sensor": {"rays_per_beam": 3}, "protocol": "randomised"}})
    runner = EpisodeRunner(checkpoint_dir=tmp_path, protocol="randomised")
    env, _ = runner.env(Cell("exp1", "random", 1, "layoutA"), 0)
    assert env.config.sensor.rays_per_beam == 3
    assert EpisodeRunner(protocol="paper").env_overrides == {"protocol": "paper"}  # the paper set: defaults


def test_evaluation_grounds_with_the_camera_the_set_was_trained_through(tmp_path: Path) -> None:
    from sgnav.evaluation.episode_loop import EpisodeRunner

    camera = {"hfov_deg": 55.0, "pitch_deg": -5.0}
    _write_records(tmp_path, {"sgnav_seed0": {"camera": camera, "protocol": "randomised"}})
    calibration = EpisodeRunner(checkpoint_dir=tmp_path, protocol="randomised").grounding("full").camera
    assert (calibration.hfov_deg, calibration.pitch_deg, calibration.mount_height_m) == (55.0, -5.0, 1.5)
    # a grounding config of unknown calibration stays so
    config = tmp_path / "uncalibrated.yaml"
    config.write_text("camera: null\n", encoding="utf-8")
    runner = EpisodeRunner(checkpoint_dir=tmp_path, grounding_config=config, protocol="randomised")
    assert runner.grounding("full").camera is None


def test_the_control_client_says_how_the_vehicle_must_sense(
    ci_models: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import logging
    import shutil

    from control_client.client import ControlClient
    from control_client.config import ControlConfig

    shutil.copy(ci_models / "vision_only_seed0.zip", tmp_path)
    record = json.loads((ci_models / "vision_only_seed0.json").read_text(encoding="utf-8"))
    record["env"]["sensor"] = {"rays_per_beam": 5}
    (tmp_path / "vision_only_seed0.json").write_text(json.dumps(record), encoding="utf-8")
    config = ControlConfig(description="Go to the buoy.", method="vision_only", checkpoint_dir=tmp_path)
    with caplog.at_level(logging.INFO, logger="sgnav.control"):
        ControlClient(config)
    assert "observing through {'sensor': {'rays_per_beam': 5}}" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="sgnav.control"):
        ControlClient(config.model_copy(update={"checkpoint_dir": ci_models}))  # trained with the defaults
    assert "observing through" not in caplog.text
