"""`sgnav demo`, the README's main job: one episode, three output files."""

from __future__ import annotations

import json
import subprocess

import pytest

from sim_service.rollout import path_efficiency
from tests.conftest import SGNAV_EXE

pytestmark = pytest.mark.slow

OUTCOMES = {"success", "wrong_target", "collision", "out_of_bounds", "timeout"}


def test_demo_writes_trajectory_video_and_episode_log(tmp_path) -> None:
    out = tmp_path / "demo"
    done = subprocess.run(
        [SGNAV_EXE, "demo", "--task", "1", "--seed", "3", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    episode = json.loads((out / "episode.json").read_text())
    assert episode["outcome"] in OUTCOMES and episode["outcome"] in done.stdout
    assert episode["description"] == "Go to the magenta target point." and episode["seed"] == 3
    assert episode["steps"] == len(episode["log"]) > 0
    assert episode["sim_time_s"] == pytest.approx(episode["steps"] * 0.1, rel=1e-6)
    if episode["outcome"] == "success":
        assert 0 < episode["path_efficiency"] <= 1.0
    # The evaluation's definition of path efficiency (one rollout summary for demo and evaluation).
    expected = path_efficiency(episode["outcome"], episode["path_length_m"], episode["shortest_path_m"])
    assert episode["path_efficiency"] == expected
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    video = (out / "onboard.mp4").read_bytes()
    assert video[4:8] == b"ftyp" and len(video) > 10_000
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")], "a temporary file was left behind"


def test_demo_refuses_a_bad_layout_and_writes_nothing(tmp_path) -> None:
    out = tmp_path / "demo"
    done = subprocess.run(
        [SGNAV_EXE, "demo", "--layout", "Z", "--out", str(out)], capture_output=True, text=True
    )
    assert done.returncode != 0
    assert "field 'layout' = 'Z'" in done.stderr and "Traceback" not in done.stderr
    assert not out.exists()
