"""Protocols, seeds, look-alikes and compressed records of the evaluation (issue 11), without episodes."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from services.errors import ConfigError
from sgnav.evaluation.episodes import (
    EpisodeRecord,
    RefreshRecord,
    read_record_file,
    read_records,
    write_records,
)
from sgnav.evaluation.report import record_episodes


def _record(index: int = 0, protocol: str = "paper", **kw) -> EpisodeRecord:
    fields = dict(
        key=f"c/{index}",
        experiment_cell="c",
        method="sgnav",
        task=1,
        description="Go to the magenta target point.",
        policy_seed=0,
        episode_index=index,
        episode_seed=1_000_000 + index,
        target_id="T",
        outcome="success",
        steps=100,
        completion_time_s=10.0,
        path_length_m=20.0,
        shortest_path_m=18.0,
        protocol=protocol,
        placements={"T": (1.0, 2.0, 0.5)},
        current_mps=(0.1, -0.05),
        wind_drift_mps=(0.02, 0.0),
        refreshes=[
            RefreshRecord(
                step=5,
                grounded_box=(1.0, 2.0, 3.0, 4.0),
                target_box=(1.0, 2.0, 3.0, 4.5),
                target_visible_fraction=0.8,
                matched_id="T",
                iou=0.8,
            ),
            RefreshRecord(step=10),
        ],
    )
    fields.update(kw)
    return EpisodeRecord(**fields)


def test_protocol_names_agree_everywhere():
    from sim_service.world_data import PROTOCOLS
    from training.ppo import config

    assert config.PROTOCOLS == PROTOCOLS == ("paper", "randomised")


def test_seed_ranges_are_disjoint_and_every_use_stays_in_its_own():
    from sgnav.evaluation.episode_loop import EVAL_SEED_STRIDE, MAX_POLICY_SEED, episode_seed
    from sgnav.evaluation.scripted import TAPE_SEED_BASE, TAPE_SELECTION_EPISODES
    from sim_service import seeds
    from training.ppo.quick_eval import QUICK_EVAL_SEED_BASE

    spans = sorted(seeds.RANGES.values(), key=lambda r: r.start)
    for low, high in zip(spans, spans[1:], strict=False):
        assert low.stop <= high.start
    assert seeds.use_of(episode_seed(0, 0)) == seeds.use_of(
        episode_seed(MAX_POLICY_SEED, EVAL_SEED_STRIDE - 1)
    )
    assert seeds.use_of(episode_seed(0, 0)) == "evaluation"
    with pytest.raises(ConfigError, match="policy seeds"):
        episode_seed(MAX_POLICY_SEED + 1, 0)
    assert QUICK_EVAL_SEED_BASE == seeds.VALIDATION.start
    assert seeds.use_of(QUICK_EVAL_SEED_BASE + 1000 * 3 + 999) == "validation"
    assert seeds.use_of(TAPE_SEED_BASE) == seeds.use_of(TAPE_SEED_BASE + TAPE_SELECTION_EPISODES) == "tape"
    # every training run's first episodes, and the env's own draws, are training seeds
    for run_seed in (0, 2, 999):
        assert seeds.use_of(seeds.training_run_start(run_seed) + 50_000) == "training"
    rng = np.random.default_rng(0)
    assert all(seeds.use_of(seeds.draw_training_seed(rng)) == "training" for _ in range(1000))


def test_an_unseeded_reset_draws_a_training_scene():
    from sim_service import seeds
    from sim_service.env import EnvConfig, HarbourEnv

    env = HarbourEnv(EnvConfig())
    env.reset(seed=3)
    assert env.scene.seed == 3
    drawn = []
    for _ in range(5):
        env.reset()
        drawn.append(env.scene.seed)
    assert all(seeds.use_of(s) == "training" for s in drawn), drawn
    env.close()


def test_training_protocol_and_equal_budgets():
    from training.ppo.config import METHOD_PRESETS, PRESETS, SELECTION_RULE, build_config

    config = build_config("quick", method="oracle", protocol="randomised")
    assert config.env["protocol"] == "randomised" == config.protocol
    assert config.env["layout"] == "A"  # the rest of the env settings stay
    assert build_config("quick").protocol == "paper"
    with pytest.raises(ConfigError, match="protocol 'jittered'"):
        build_config("quick", protocol="jittered")
    # a config file's env keeps its fields and takes the protocol
    filed = build_config("quick", {"env": {"layout": "A", "tasks": [2]}}, protocol="randomised")
    assert filed.env == {"layout": "A", "tasks": [2], "protocol": "randomised"}
    assert METHOD_PRESETS == {} and all("episodes" in preset for preset in PRESETS.values())
    assert "final" in SELECTION_RULE


def test_results_state_equal_budgets_only_when_every_entry_records_the_same_one():
    from sgnav.evaluation.report import _checkpoint_lines

    def entry(method, budget, selection="final checkpoint of the run"):
        return {
            "method": method,
            "seed": 0,
            "preset": "quick",
            "protocol": "randomised",
            "budget": budget,
            "timesteps": 300_000,
            "episodes": 1_003,
            "commit": "abc",
            "selection": selection,
        }

    equal = [entry(m, {"episodes": 1000, "timesteps": None}) for m in ("sgnav", "oracle")]
    text = " ".join(_checkpoint_lines(equal))
    assert "same budget, 1,000 episodes (preset `quick`)" in text and "**not** equal" not in text
    assert "`control_client/checkpoints/randomised/manifest.json`" in text and "Selection: none" in text
    for other in ({"episodes": 500, "timesteps": None}, None):
        mixed = [*equal, entry("no_target", other)]
        assert "**not** equal" in " ".join(_checkpoint_lines(mixed))
    chosen = [*equal[:1], entry("oracle", equal[1]["budget"], selection="run stopped at 150k steps")]
    assert "except where its selection entry says otherwise" in " ".join(_checkpoint_lines(chosen))


def test_train_cli_passes_the_protocol(monkeypatch, tmp_path):
    from typer.testing import CliRunner

    import training.ppo.train as train
    from sgnav.cli import build_app

    seen = {}

    def fake_run(config, resume=False):
        seen["config"] = config
        return {"timesteps": 0, "episodes": 0}

    monkeypatch.setattr(train, "run_training", fake_run)
    args = [
        "train",
        "--method",
        "oracle",
        "--preset",
        "ci",
        "--protocol",
        "randomised",
        "--out",
        str(tmp_path),
    ]
    result = CliRunner().invoke(build_app(), args)
    assert result.exit_code == 0, result.output + repr(result.exception)
    assert seen["config"].env["protocol"] == "randomised"


def test_demo_and_eval_configs_take_the_protocol(tmp_path):
    from sgnav.demo import DemoConfig
    from sgnav.evaluation.config import EvalConfig

    assert DemoConfig(protocol="randomised").protocol == "randomised"
    assert EvalConfig(protocol="randomised").protocol == "randomised"
    with pytest.raises(ValueError):
        EvalConfig(protocol="jittered")


def test_lookalikes_are_the_targets_colour_or_kind():
    from sgnav.evaluation.episode_loop import distractor_refs
    from sim_service.world import build_scene

    marker = {r.id: r.kind for r in distractor_refs(build_scene(1, "A", "none", 0))}
    # Task 1's magenta marker: every other navigation mark is a look-alike, vessels are not
    assert marker["large_green_buoy"] == "other_target" and marker["yellow_patrol_boat"] == "other_target"
    assert {"red_buoy_1", "red_buoy_2", "gate_red_buoy", "small_green_buoy_1"} <= {
        k for k, v in marker.items() if v == "lookalike"
    }
    assert "red_tugboat" not in marker and "grey_cargo_ship" not in marker
    boat = {r.id: r.kind for r in distractor_refs(build_scene(3, "A", "none", 0))}
    assert {"red_tugboat", "grey_cargo_ship", "blue_container_ship", "black_tanker"} <= {
        k for k, v in boat.items() if v == "lookalike"
    }
    assert "red_buoy_1" not in boat
    # Exp 3's distractors keep their type
    kinds = {r.kind for r in distractor_refs(build_scene(2, "A", "all", 0))}
    assert {"colour", "shape", "semantic", "other_target", "lookalike"} <= kinds


def test_compressed_records_round_trip_byte_for_byte(tmp_path):
    records = [_record(0), _record(1, outcome="timeout")]
    path = write_records(tmp_path / "records" / "cell.jsonl.xz", records)
    assert read_record_file(path) == records
    first = path.read_bytes()
    write_records(path, records)
    assert path.read_bytes() == first  # no timestamp in the xz container: reproducible files
    assert read_records(tmp_path) == records == read_records(tmp_path / "records")
    (tmp_path / "records" / "bad.jsonl.xz").write_bytes(b"not xz")
    with pytest.raises(ConfigError, match="bad.jsonl.xz"):
        read_records(tmp_path)
    with pytest.raises(ConfigError, match="no records"):
        read_records(tmp_path / "empty")


def test_records_written_as_gzip_before_stay_readable(tmp_path):
    records = [_record(0), _record(1, outcome="collision")]
    lines = "".join(r.model_dump_json(exclude_none=True) + "\n" for r in records)
    (tmp_path / "records").mkdir()
    (tmp_path / "records" / "old.jsonl.gz").write_bytes(gzip.compress(lines.encode("utf-8"), mtime=0))
    write_records(tmp_path / "records" / "new.jsonl.xz", [_record(2)])
    assert read_records(tmp_path) == [_record(2), *records]  # files in name order, of either kind
    (tmp_path / "records" / "bad.jsonl.gz").write_bytes(b"not gzip")
    with pytest.raises(ConfigError, match="bad.jsonl.gz"):
        read_records(tmp_path)


def test_records_of_one_run_only():
    episodes, seeds, protocol = record_episodes([_record(0), _record(1), _record(0, policy_seed=2)])
    assert seeds == (0, 2) and protocol == "paper"
    from sgnav.evaluation.experiments import Cell

    assert [r.episode_index for r in episodes(Cell("exp1", "sgnav", 1, "layoutA"), 0)] == [0, 1]
    assert episodes(Cell("exp1", "oracle", 1, "layoutA"), 0) == []
    with pytest.raises(ConfigError, match="mix protocols"):
        record_episodes([_record(0), _record(1, protocol="randomised")])
    with pytest.raises(ConfigError, match="two records"):
        record_episodes([_record(0), _record(0)])
