"""The evaluation runner on the real environment and grounder, with a scripted steering policy.

A reduced run (2 episodes, seed 0) checks the outputs' shape and that every metric is in range;
a run stopped part way (``limit``) and resumed gives byte-identical tables to an uninterrupted one.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from services.errors import ConfigError
from sgnav.evaluation.config import EPISODES_DIR, EvalConfig
from sgnav.evaluation.episodes import EpisodeStore
from sgnav.evaluation.results import read_csv
from sgnav.evaluation.runner import run
from tests.conftest import wait_until

ROOT = Path(__file__).resolve().parents[1]
SCRIPTED = "sgnav.evaluation.scripted:load"
#: Short episodes keep the suite fast; the full protocol uses the environment's 600 steps.
STEPS = 120

RANGES = {
    "SR": (0, 100),
    "STA": (0, 100),
    "GA": (0, 100),
    "WTR": (0, 100),
    "CTR": (0, 100),
    "DRR": (0, 100),
    "DRR_colour": (0, 100),
    "DRR_shape": (0, 100),
    "DRR_semantic": (0, 100),
    "ColR": (0, 100),
    "CT": (0.1, STEPS * 0.1),
    "PE": (0.0, 1.5),
}


def _config(out: Path, experiments: list[str], **kw) -> EvalConfig:
    fields = dict(
        experiments=experiments,
        episodes=2,
        seeds=(0,),
        out=out,
        policy_factory=SCRIPTED,
        max_episode_steps=STEPS,
        plots=False,
        gallery=False,
        progress=False,
    )
    fields.update(kw)
    return EvalConfig(**fields)


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_tables(tmp_path):
    experiments, total = ["exp5"], 6  # 2 tasks x 3 variants x 1 episode
    first = run(_config(tmp_path / "a", experiments, episodes=1, limit=2))
    assert not first.complete and first.new_episodes == 2 and first.missing == total - 2
    assert not (tmp_path / "a" / "exp5.csv").exists()  # no table from a partial run
    with pytest.raises(ConfigError, match="--resume"):
        run(_config(tmp_path / "a", experiments, episodes=1))
    resumed = run(_config(tmp_path / "a", experiments, episodes=1, resume=True))
    assert resumed.complete and resumed.new_episodes == total - 2
    # an uninterrupted run in two worker processes gives the same table
    straight = run(_config(tmp_path / "b", experiments, episodes=1, workers=2))
    assert straight.new_episodes == total
    assert (tmp_path / "a" / "exp5.csv").read_bytes() == (tmp_path / "b" / "exp5.csv").read_bytes()
    again = run(_config(tmp_path / "a", experiments, episodes=1, resume=True))  # nothing left to run
    assert again.new_episodes == 0

    # A real kill: SIGKILL a `sgnav eval` process once it has written an episode, then resume.
    killed = tmp_path / "c"
    command = [sys.executable, "-m", "sgnav.cli", "eval", "--experiment", "5", "--episodes", "1"]
    command += ["--seeds", "0", "--out", str(killed), "--policy-factory", SCRIPTED]
    command += ["--max-episode-steps", str(STEPS), "--no-plots", "--no-gallery", "--no-progress"]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    store = EpisodeStore(killed / EPISODES_DIR)
    try:
        wait_until(
            lambda: store.count() >= 1 or process.poll() is not None, 120, "the first episode", poll_s=0.05
        )
    finally:
        process.kill()
    _, stderr = process.communicate(timeout=30)
    written = store.count()
    assert 1 <= written < total, stderr.decode()[-2000:]
    resumed_after_kill = run(_config(killed, experiments, episodes=1, resume=True))
    assert resumed_after_kill.complete and resumed_after_kill.new_episodes == total - written
    assert (killed / "exp5.csv").read_bytes() == (tmp_path / "b" / "exp5.csv").read_bytes()


@pytest.mark.slow
def test_reduced_run_of_all_experiments_through_the_cli(tmp_path):
    from typer.testing import CliRunner

    from sgnav.cli import build_app

    out, docs = tmp_path / "run", tmp_path / "docs"
    args = [
        "eval",
        "--experiment",
        "all",
        "--episodes",
        "2",
        "--seeds",
        "0",
        "--out",
        str(out),
        "--policy-factory",
        SCRIPTED,
        "--max-episode-steps",
        str(STEPS),
        "--runtime-frames",
        "10",
        "--docs",
        str(docs),
        "--no-progress",
    ]
    result = CliRunner().invoke(build_app(), args)
    assert result.exit_code == 0, result.output + repr(result.exception)
    store = EpisodeStore(out / EPISODES_DIR)
    # unique cells: exp1 12, exp2 12 (its 'seen' cells are exp1's), exp3 3, exp4 12 (layout A is
    # exp1's task 1), exp5 4 (full SGNav is exp1's) -> 43 cells x 2 episodes
    assert store.count() == 86
    rows = {name: read_csv(out / f"{name}.csv") for name in ("exp1", "exp2", "exp3", "exp4", "exp5")}
    assert {(r.task, r.method) for r in rows["exp1"] if r.metric == "SR"} == {
        (t, m) for t in "123" for m in ("sgnav", "oracle_ppo", "no_target_ppo", "vision_only_ppo")
    }
    assert not [r for r in rows["exp1"] if r.metric in ("STA", "WTR") and r.method != "sgnav"]
    assert {(r.task, r.setting) for r in rows["exp2"] if r.metric == "SR"} == {
        (t, k) for t in ("1", "2", "3", "all") for k in ("seen", "synonym", "attribute", "context", "long")
    }
    assert {r.metric for r in rows["exp3"]} >= {
        "CTR",
        "DRR_colour",
        "DRR_shape",
        "DRR_semantic",
        "WTR",
        "ColR",
    }
    assert {r.setting for r in rows["exp4"]} == {"layoutA", "layoutB", "layoutC", "layoutD"}
    assert {r.method for r in rows["exp5"]} == {
        "sgnav",
        "sgnav_no_filtering",
        "sgnav_no_semantic_consistency",
    }
    for table in rows.values():
        for row in table:
            low, high = RANGES[row.metric]
            assert low <= row.mean <= high, row
            assert row.std is None and row.n >= 1  # one seed: no std
    assert {r.n for r in rows["exp1"] if r.metric == "SR"} == {2}
    runtime = read_csv(out / "runtime.csv")
    per_refresh = {r.method: r for r in runtime if r.setting == "per_refresh_ms" and r.metric == "time_ms"}
    assert {"detection", "filtering", "verification", "policy", "total"} <= set(per_refresh)
    assert all(r.n == 20 and r.mean >= 0 for r in per_refresh.values())  # 10 frames of Tasks 1 and 3
    assert per_refresh["total"].mean >= per_refresh["detection"].mean
    markdown = (docs / "results.md").read_text()
    assert "## Experiment 1" in markdown and "reduced run" in markdown and "| 97.0 ± 1.2 |" in markdown
    assert "## Runtime" in markdown and "## Grounding gallery" in markdown
    for image in (
        "exp1_sr.png",
        "exp1_trajectories.png",
        "exp2_instructions.png",
        "exp4_trajectories.png",
        "exp5_sr.png",
    ):
        assert (docs / "images" / "results" / "plots" / image).stat().st_size > 1000
        assert f"images/results/plots/{image}" in markdown
    assert list((docs / "images" / "results" / "gallery").glob("*.png"))


@pytest.mark.slow
def test_reduced_exp1_with_the_shipped_checkpoints(tmp_path):
    from control_client.methods import METHODS
    from control_client.policies import checkpoint_path

    missing = [m for m in METHODS if not checkpoint_path(m, 0).is_file()]
    if missing:
        pytest.skip(f"no shipped seed-0 checkpoints for {missing} (control_client/checkpoints)")
    result = run(_config(tmp_path, ["exp1"], policy_factory="control_client.policies:load_policy"))
    assert result.complete
    rows = result.rows["exp1"]
    assert {r.method for r in rows if r.metric == "SR"} == {
        "sgnav",
        "oracle_ppo",
        "no_target_ppo",
        "vision_only_ppo",
    }
    for row in rows:
        low, high = RANGES[row.metric]
        assert low <= row.mean <= high, row
    record = EpisodeStore(tmp_path / EPISODES_DIR).read(
        next(p.parent.name for p in (tmp_path / EPISODES_DIR).glob("sgnav-t1-*/*.json")), 0, 0
    )
    assert record.checkpoint.startswith("sha256:")  # the episode names the policy file it ran


#: ``sgnav eval --experiment 1 --episodes 2 --seeds 0`` (shipped checkpoints, lite grounding, full
#: 600-step episodes) as written at d9783f0. The same seeds must keep giving these tables; a change
#: that means to alter them (new weights, checkpoints, dynamics) regenerates the file with that command.
GOLDEN_EXP1 = ROOT / "tests" / "data" / "eval_exp1_2ep_seed0.csv"


@pytest.mark.slow
def test_short_exp1_gives_the_recorded_tables(tmp_path):
    from control_client.methods import METHODS
    from control_client.policies import checkpoint_path

    missing = [m for m in METHODS if not checkpoint_path(m, 0).is_file()]
    if missing:
        pytest.skip(f"no shipped seed-0 checkpoints for {missing} (control_client/checkpoints)")
    config = EvalConfig(
        experiments=["exp1"], episodes=2, seeds=(0,), out=tmp_path, plots=False, gallery=False, progress=False
    )
    assert run(config).complete
    assert (tmp_path / "exp1.csv").read_text() == GOLDEN_EXP1.read_text()


def test_cell_keys_follow_the_scene_files_they_are_built_from(tmp_path):
    import shutil

    from sgnav.evaluation.episode_loop import EpisodeRunner
    from sim_service.world_data import DATA_DIR

    original, edited = tmp_path / "original", tmp_path / "edited"
    shutil.copytree(DATA_DIR, original)
    shutil.copytree(DATA_DIR, edited)
    path = edited / "distractors.yaml"
    path.write_text(path.read_text().replace("lateral_m: 12.5", "lateral_m: 13.0"))
    runners = []
    for world in (original, edited):
        runner = EpisodeRunner(policy_factory=SCRIPTED)
        runner.env_overrides["world_dir"] = world
        runners.append(runner)
    # A resumed run must not mix episodes of two worlds: only cells with distractors saw the edit.
    assert runners[0].world_label("A", "none") == runners[1].world_label("A", "none")
    assert runners[0].world_label("A", "all") != runners[1].world_label("A", "all")
    assert runners[0].world_label("A", "none") != runners[0].world_label("B", "none")
    packaged = EpisodeRunner().world_label("A", "none")
    assert runners[0].world_label("A", "none") == packaged
