"""The evaluation runner on the real environment and grounder, with a scripted steering policy.

A reduced run (2 episodes, seed 0) checks the outputs' shape and that every metric is in range;
a run stopped part way (``limit``) and resumed gives byte-identical tables to an uninterrupted one.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.errors import ConfigError
from sgnav.evaluation.episodes import EpisodeStore
from sgnav.evaluation.runner import EPISODES_DIR, EvalConfig, read_csv, run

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
    experiments = ["exp5"]
    first = run(_config(tmp_path / "a", experiments, limit=5))
    assert not first.complete and first.new_episodes == 5 and first.missing == 3
    assert not (tmp_path / "a" / "exp5.csv").exists()  # no table from a partial run
    with pytest.raises(ConfigError, match="--resume"):
        run(_config(tmp_path / "a", experiments))
    resumed = run(_config(tmp_path / "a", experiments, resume=True))
    assert resumed.complete and resumed.new_episodes == 3
    straight = run(_config(tmp_path / "b", experiments))
    assert straight.new_episodes == 8
    assert (tmp_path / "a" / "exp5.csv").read_bytes() == (tmp_path / "b" / "exp5.csv").read_bytes()
    again = run(_config(tmp_path / "a", experiments, resume=True))  # nothing left to run
    assert again.new_episodes == 0


@pytest.mark.slow
def test_reduced_run_outputs_shape_and_ranges(tmp_path):
    out = tmp_path / "run"
    result = run(_config(out, ["exp1", "exp3", "exp5"], plots=True, gallery=True))
    assert result.complete
    store = EpisodeStore(out / EPISODES_DIR)
    # exp1: 12 cells, exp3: 3, exp5: 6 of which 2 are exp1's SGNav cells -> 19 cells x 2 episodes
    assert store.count() == 38
    exp1 = read_csv(out / "exp1.csv")
    assert {(r.task, r.method) for r in exp1 if r.metric == "SR"} == {
        (t, m) for t in "123" for m in ("sgnav", "oracle_ppo", "no_target_ppo", "vision_only_ppo")
    }
    assert not [r for r in exp1 if r.metric in ("STA", "WTR") and r.method != "sgnav"]
    exp3 = read_csv(out / "exp3.csv")
    assert {r.metric for r in exp3} >= {"CTR", "DRR_colour", "DRR_shape", "DRR_semantic", "WTR", "ColR"}
    for rows in result.rows.values():
        for row in rows:
            low, high = RANGES[row.metric]
            assert low <= row.mean <= high, row
            assert row.std is None and row.n >= 1  # one seed: no std
    sr = {r.n for r in exp1 if r.metric == "SR"}
    assert sr == {2}
    markdown = (out / "results.md").read_text()
    assert "## Experiment 1" in markdown and "reduced run" in markdown and "| 97.0 ± 1.2 |" in markdown
    assert (out / "plots" / "exp1_sr.png").stat().st_size > 1000
    assert (out / "plots" / "exp1_trajectories.png").is_file()
    gallery = list((out / "gallery").glob("*.png"))
    assert gallery, "at least one outcome must have a gallery frame"
