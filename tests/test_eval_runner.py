"""The evaluation runner on the real environment and grounder, with a scripted steering policy.

A reduced run (2 episodes, seed 0) checks the outputs' shape and that every metric is in range, and
that ``sgnav eval report --from`` rebuilds the same tables from the compressed records alone; a run
stopped part way (``limit``) and resumed gives byte-identical tables to an uninterrupted one; the
blind baselines cannot pass the randomised protocol.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from services.errors import ConfigError
from sgnav.evaluation.config import EPISODES_DIR, EvalConfig
from sgnav.evaluation.episodes import RECORDS_DIR, EpisodeStore, read_records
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
    "WTR_selected": (0, 100),
    "WTR_reached": (0, 100),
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


def _eval_after_its_first_episode(out: Path, episodes: int, workers: int = 1):
    """A ``sgnav eval`` process of Exp 5 (scripted policy, short episodes) once it has stored an episode."""
    command = [sys.executable, "-m", "sgnav.cli", "eval", "--experiment", "5", "--episodes", str(episodes)]
    command += ["--seeds", "0", "--out", str(out), "--policy-factory", SCRIPTED, "--workers", str(workers)]
    command += ["--max-episode-steps", str(STEPS), "--no-plots", "--no-gallery", "--no-progress"]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    store = EpisodeStore(out / EPISODES_DIR)
    try:
        wait_until(
            lambda: store.count() >= 1 or process.poll() is not None, 120, "the first episode", poll_s=0.05
        )
    except BaseException:
        process.kill()
        raise
    return process, store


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
    # run.json names every invocation that made the episodes, the one stopped by its limit included
    commands = json.loads((tmp_path / "a" / "run.json").read_text())["commands"]
    assert [c["new_episodes"] for c in commands] == [2, total - 2, 0]
    assert all(c["commit"] for c in commands)

    # A real kill: SIGKILL a `sgnav eval` process once it has written an episode, then resume.
    killed = tmp_path / "c"
    process, store = _eval_after_its_first_episode(killed, episodes=1)
    process.kill()
    _, stderr = process.communicate(timeout=30)
    written = store.count()
    assert 1 <= written < total, stderr.decode()[-2000:]
    resumed_after_kill = run(_config(killed, experiments, episodes=1, resume=True))
    assert resumed_after_kill.complete and resumed_after_kill.new_episodes == total - written
    assert (killed / "exp5.csv").read_bytes() == (tmp_path / "b" / "exp5.csv").read_bytes()
    # the killed invocation could not count its episodes: the next one's start gives them
    commands = json.loads((killed / "run.json").read_text())["commands"]
    assert [c["new_episodes"] for c in commands] == [written, total - written]
    assert commands[0]["command"].startswith("sgnav eval --experiment 5 --episodes 1")
    assert commands[0]["commit"] == commands[1]["commit"]


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signalled_run_stops_after_its_episodes_in_flight_and_counts_them(tmp_path, signum):
    out = tmp_path / "run"
    process, store = _eval_after_its_first_episode(out, episodes=2, workers=2)
    try:
        process.send_signal(signum)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 0, stderr.decode()[-2000:]
    assert "stopped by a signal after" in stdout.decode()
    written = store.count()
    assert 1 <= written < 12  # 2 tasks x 3 variants x 2 episodes: it stopped early
    wall = json.loads((out / "wall_time.json").read_text())
    assert wall["seconds"] > 0 and wall["episodes"] == written
    assert wall["invocations"][-1]["new_episodes"] == written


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
    # unique cells: exp1 18 (with tape and random), exp2 12 (its 'seen' cells are exp1's), exp3 9,
    # exp4 18 (layout A is exp1's task 1), exp5 4 (full SGNav is exp1's) -> 61 cells x 2 episodes
    assert store.count() == 122
    rows = {name: read_csv(out / f"{name}.csv") for name in ("exp1", "exp2", "exp3", "exp4", "exp5")}
    methods = ("tape", "random", "sgnav", "oracle_ppo", "no_target_ppo", "vision_only_ppo")
    assert {(r.task, r.method) for r in rows["exp1"] if r.metric == "SR"} == {
        (t, m) for t in "123" for m in methods
    }
    # the grounder's own metrics are SGNav's only; WTR (reached, for the others) is everyone's
    assert not [r for r in rows["exp1"] if r.metric in ("STA", "WTR_selected") and r.method != "sgnav"]
    assert {r.method for r in rows["exp1"] if r.metric == "WTR"} == set(methods)
    assert {(r.task, r.method) for r in rows["exp3"] if r.metric == "CTR"} == {
        (t, m) for t in "123" for m in ("tape", "random", "sgnav")
    }
    assert {r.method for r in rows["exp4"] if r.metric == "SR"} == set(methods)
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

    # every episode is in the compressed records, one file per cell and seed
    records = read_records(out)
    assert len(records) == 122 and len(list((out / RECORDS_DIR).glob("*.jsonl.xz"))) == 61
    assert all(r.protocol == "paper" and r.placements and r.start_pose for r in records)
    # `sgnav eval report --from` gives the run's tables again from the records alone
    records_only = tmp_path / "records-only"
    (records_only / RECORDS_DIR).mkdir(parents=True)
    for path in (out / RECORDS_DIR).iterdir():
        (records_only / RECORDS_DIR / path.name).write_bytes(path.read_bytes())
    for name in ("run.json", "checkpoints.json"):  # what names the run, not what it measured
        (records_only / name).write_bytes((out / name).read_bytes())
    again = tmp_path / "again"
    result = CliRunner().invoke(
        build_app(), ["eval", "report", "--from", str(records_only), "--out", str(again), "--no-plots"]
    )
    assert result.exit_code == 0, result.output + repr(result.exception)
    for name in ("exp1", "exp2", "exp3", "exp4", "exp5"):
        assert (again / f"{name}.csv").read_bytes() == (out / f"{name}.csv").read_bytes(), name
    assert _tables(again / "results.md") == _tables(out / "results.md")


def _tables(path: Path) -> list[str]:
    """The table lines of a results page, up to the runtime table (a timing the episode records do
    not hold: ``report --from`` carries it over only when the run folder has ``runtime.csv``)."""
    text = path.read_text().split("## Runtime")[0]
    return [line for line in text.splitlines() if line.startswith("|")]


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
        "tape",
        "random",
        "sgnav",
        "oracle_ppo",
        "no_target_ppo",
        "vision_only_ppo",
    }
    for row in rows:
        low, high = RANGES[row.metric]
        assert low <= row.mean <= high, row
    record = EpisodeStore(tmp_path / EPISODES_DIR).read(
        next(p.parent.name for p in (tmp_path / EPISODES_DIR).glob("paper-sgnav-t1-*/*.json")), 0, 0
    )
    assert record.checkpoint.startswith("sha256:")  # the episode names the policy file it ran


@pytest.mark.slow
def test_blind_baselines_cannot_pass_the_randomised_protocol():
    """The issue's done-when, at 20 episodes of seed 0: tape and random <= 10 % SR on every task of
    the randomised protocol; on the paper protocol the tape (a memorised route) passes."""
    from sgnav.evaluation.episode_loop import EpisodeRunner
    from sgnav.evaluation.experiments import Cell

    randomised = EpisodeRunner(protocol="randomised")
    for method in ("tape", "random"):
        for task in (1, 2, 3):
            cell = Cell("exp1", method, task, "layoutA")
            wins = sum(randomised.run(cell, 0, i, key=f"{method}/{i}").record.success for i in range(20))
            assert wins <= 2, (method, task, wins)
    paper = EpisodeRunner(protocol="paper")
    tape = Cell("exp1", "tape", 1, "layoutA")
    assert sum(paper.run(tape, 0, i, key=f"tape/{i}").record.success for i in range(5)) >= 4
    # blind: the same episode twice is the same record
    first = randomised.run(Cell("exp1", "random", 2, "layoutA"), 1, 3, key="r").record
    assert randomised.run(Cell("exp1", "random", 2, "layoutA"), 1, 3, key="r").record == first
    assert first.protocol == "randomised" and first.current_mps is not None


#: ``sgnav eval --experiment 1 --episodes 2 --seeds 0`` (shipped checkpoints, lite grounding, full
#: 600-step episodes) as written at the commit that last changed the file (``git log`` on it; last:
#: size classes of a calibrated camera: one of SGNav's 74 Task-2 refreshes grounds nothing, STA and
#: CT/PE moved, no SR). The same
#: seeds must keep giving these tables; a change that means to alter them (new weights, checkpoints,
#: dynamics, metric definitions) regenerates the file with that command.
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
    # the randomised protocol is built from randomised.yaml too: only its labels see an edit of it
    path = edited / "randomised.yaml"
    path.write_text(path.read_text().replace("min_spacing_m: 3.0", "min_spacing_m: 3.5"))
    randomised = []
    for world in (original, edited):
        runner = EpisodeRunner(policy_factory=SCRIPTED, protocol="randomised")
        runner.env_overrides["world_dir"] = world
        randomised.append(runner)
    assert randomised[0].world_label("A", "none") != randomised[1].world_label("A", "none")
    assert randomised[0].world_label("A", "none") != runners[0].world_label("A", "none")
    # the protocol is part of every cell's key and folder
    from sgnav.evaluation.experiments import Cell

    cell = Cell("", "sgnav", 1, "")
    assert EpisodeRunner(policy_factory=SCRIPTED).cell_key(cell, 0) != EpisodeRunner(
        policy_factory=SCRIPTED, protocol="randomised"
    ).cell_key(cell, 0)
    assert (
        EpisodeRunner(policy_factory=SCRIPTED, protocol="randomised")
        .cell_folder(cell, 0)
        .startswith("randomised-sgnav-t1-A-none-seen-s0-")
    )
    with pytest.raises(ConfigError, match="protocol"):
        EpisodeRunner(protocol="jittered")


def test_cell_keys_follow_the_weights_content_not_their_path(tmp_path):
    import shutil

    from grounding_service.lite.config import DEFAULT_WEIGHTS
    from sgnav.evaluation.episode_loop import EpisodeRunner
    from sgnav.evaluation.experiments import Cell

    copies = [tmp_path / "a" / "w.pt", tmp_path / "b" / "w.pt", tmp_path / "c" / "w.pt"]
    for path in copies:
        path.parent.mkdir()
        shutil.copy(DEFAULT_WEIGHTS, path)
    copies[2].write_bytes(copies[2].read_bytes() + b"\0")  # other content
    keys = []
    for path in copies:
        config = path.parent / "grounding.yaml"
        config.write_text(f"lite:\n  weights: {path}\n")
        keys.append(
            EpisodeRunner(policy_factory=SCRIPTED, grounding_config=config).cell_key(
                Cell("", "sgnav", 1, ""), 0
            )
        )
    assert keys[0] == keys[1] != keys[2]
