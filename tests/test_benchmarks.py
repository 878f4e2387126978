"""The grounding benchmarks run end to end on a tiny budget (their tables are what README quotes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _run(script: str, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "COLUMNS": "200", "NO_COLOR": "1"},
    )


def _bench(script: str, *args: str) -> str:
    done = _run(script, *args)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_stage_evidence_benchmark_prints_its_table() -> None:
    out = _bench("bench_stages.py", "--seeds", "1", "--protocol", "paper", "--split", "validation")
    assert "semantic verification" in out and "filtering" in out


def _grounding_bench(*args: str) -> str:
    """``bench_grounding.py`` on one validation scene a task, paper protocol."""
    return _bench("bench_grounding.py", "--seeds", "1", "--protocol", "paper", "--split", "validation", *args)


def test_grounding_benchmark_prints_its_summary() -> None:
    out = _grounding_bench("--section", "rejection")
    assert "absent-object rejection" in out


def test_grounding_accuracy_covers_oracle_episode_views() -> None:
    out = _grounding_bench("--section", "accuracy", "--distractors", "none", "--episode-every", "40")
    # the views along an episode are scored beside the start and approach views, with their own rows
    assert "accuracy: paper scenes, episode views" in out
    assert "accuracy paper episode, task 2 large green buoy" in out


def test_grounding_accuracy_renders_another_cameras_frame(tmp_path: Path) -> None:
    report = tmp_path / "portrait.json"
    args = ["--section", "accuracy", "--section", "speed", "--episode-every", "0", "--distractors", "none"]
    out = _grounding_bench(*args, "--frame", "480x640", "--hfov", "60", "--out", str(report))
    assert "accuracy paper start, task 1 magenta floating marker" in out
    assert "speed skipped" in out  # its figures are for 640x480 renders only
    written = json.loads(report.read_text(encoding="utf-8"))
    assert written["frame"] == [480, 640] and written["hfov_deg"] == 60.0 and "speed_ms" not in written
    bad = _run("bench_grounding.py", "--frame", "480by640", timeout=120)
    assert bad.returncode == 2 and "WIDTHxHEIGHT" in bad.stdout + bad.stderr


def test_grounding_camera_section_scores_every_condition() -> None:
    out = _grounding_bench("--section", "camera", "--distractors", "none")
    assert "accuracy under camera conditions" in out
    assert "cool cast (R x0.75, B x1.2)" in out and "JPEG quality 40" in out
    assert "camera conditions (start, approach): as rendered / worst" in out


def test_real_photographs_say_where_each_labelled_object_is_lost(shared_dir: Path, tmp_path: Path) -> None:
    if not (shared_dir / "realworld" / "floating-buoys" / "images").is_dir():
        pytest.skip("../shared/realworld/floating-buoys is absent")
    report = tmp_path / "real.json"
    out = _grounding_bench("--section", "realworld", "--out", str(report))
    assert "where the real photographs' labelled objects are lost" in out
    written = json.loads(report.read_text(encoding="utf-8"))
    losses, counts = written["realworld_losses"], written["realworld"]
    # Every labelled object of the four described classes is counted once, and the found ones are
    # the true positives' objects (at least one per true positive).
    labelled = sum(
        1
        for label in (shared_dir / "realworld" / "floating-buoys" / "labels").glob("*.txt")
        for line in label.read_text(encoding="utf-8").split("\n")
        if line.strip() and int(line.split()[0]) in (0, 1, 2, 5)
    )
    assert sum(losses.values()) == labelled
    assert losses["found (the grounding's box)"] >= sum(c.get("tp", 0) for c in counts.values())


def test_benchmarks_refuse_an_unknown_split() -> None:
    done = _run("bench_stages.py", "--split", "test", timeout=120)
    assert done.returncode == 2 and "--split 'test'" in done.stdout + done.stderr


def test_policy_validation_benchmark_prints_and_writes_its_figures(tmp_path: Path) -> None:
    out_file = tmp_path / "validation.jsonl"
    args = ["--method", "oracle", "--checkpoint-dir", "control_client/checkpoints/paper", "--seeds", "0"]
    out = _bench(
        "bench_policy_validation.py", *args, "--episodes", "1", "--protocol", "paper", "--json", str(out_file)
    )
    assert "oracle on 1 validation episodes a task (paper)" in out and "defaults" in out
    row = json.loads(out_file.read_text(encoding="utf-8"))
    assert row["seed"] == 0 and sum(sum(c.values()) for c in row["outcomes"].values()) == 3
    # one record an episode, agreeing with the counts
    assert [e["task"] for e in row["episodes"]] == [1, 2, 3]
    for record in row["episodes"]:
        assert row["outcomes"][str(record["task"])] == {record["outcome"]: 1}
        assert record["z_t_steps_with_box"] <= record["steps"]
        assert (record["z_t_first_box_step"] is None) == (record["z_t_steps_with_box"] == 0)
        assert record["direct_route_blocked_by"] == []  # paper scenes keep every direct approach clear
    assert "Outcomes by the straight line" in out
