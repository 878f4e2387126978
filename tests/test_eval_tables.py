"""Result rows -> CSV, Markdown tables beside the paper's figures, figures; CLI argument errors."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from services.errors import ConfigError
from sgnav.evaluation import paper, tables
from sgnav.evaluation.config import EvalConfig, reductions
from sgnav.evaluation.episodes import EpisodeRecord, EpisodeStore
from sgnav.evaluation.experiments import EXPERIMENTS, parse_seeds, select
from sgnav.evaluation.results import CSV_COLUMNS, Row, read_csv, write_csv

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"


def test_paper_data_is_the_reference_csv():
    values = paper.load()
    assert values[("exp1", "1", "layoutA", "sgnav", "STA")].text() == "98.59 ± 0.64"
    # the paper's file calls full SGNav of Exp 5 "sgnav_full"; the project calls it "sgnav"
    assert values[("exp5", "3", "layoutA", "sgnav", "SR")].mean == 90.0
    assert values[("exp2", "all", "synonym", "sgnav", "SR")].text() == "87.7"


@pytest.mark.shared
def test_packaged_paper_csv_matches_shared_reference():
    reference = SHARED / "reference" / "paper_results.csv"
    if not reference.is_file():
        pytest.skip("../shared/reference/paper_results.csv is absent")
    assert paper.PAPER_RESULTS.read_text() == reference.read_text()


def test_csv_round_trip_has_the_paper_columns(tmp_path):
    rows = [
        Row("exp1", "1", "layoutA", "sgnav", "SR", 96.5, 1.25, 300),
        Row("exp1", "1", "layoutA", "sgnav", "CT", 280.0, None, 12),
    ]
    path = tmp_path / "exp1.csv"
    write_csv(path, rows)
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        assert tuple(next(reader)) == CSV_COLUMNS
        assert next(reader) == ["exp1", "1", "layoutA", "sgnav", "SR", "96.5000", "1.2500", "300"]
    assert read_csv(path) == rows
    assert not list(tmp_path.glob(".*tmp"))


def test_exp1_table_puts_paper_figures_beside_ours_and_na_for_baselines():
    rows = [
        Row("exp1", "1", "layoutA", "sgnav", "SR", 50.0, 10.0, 6),
        Row("exp1", "1", "layoutA", "sgnav", "STA", 91.234, 0.5, 100),
        Row("exp1", "1", "layoutA", "oracle_ppo", "SR", 80.0, None, 3),
    ]
    text = tables.exp1(rows, paper.load())
    header, _, *lines = text.splitlines()
    assert header.startswith("| Task | Method | SR (%) | paper | STA (%) | paper |")
    sgnav = next(line for line in lines if "| Task 1 | SGNav |" in line)
    assert "| 50.0 ± 10.0 | 97.0 ± 1.2 | 91.23 ± 0.50 | 98.59 ± 0.64 |" in sgnav
    oracle = next(line for line in lines if "| Task 1 | Oracle PPO |" in line)
    assert "| 80.0 | 97.0 ± 1.5 | N/A | N/A |" in oracle  # STA is N/A for the baselines
    assert len(lines) == 18  # 3 tasks x (2 blind baselines + 4 methods)
    assert lines[0].startswith("| Task 1 | Tape (blind) |") and lines[1].startswith(
        "| Task 1 | Random (blind) |"
    )
    # the paper has no WTR_selected / WTR_reached: those columns have no paper column beside them
    assert "| WTR sel. (%) | WTR reached (%) | CT (sim. s) | paper |" in header


def test_exp3_table_has_the_blind_baselines_and_sgnav():
    rows = [
        Row("exp3", "2", "distractors", "tape", "CTR", 5.0, 1.0, 60),
        Row("exp3", "2", "distractors", "sgnav", "CTR", 70.0, 2.0, 60),
    ]
    header, _, *lines = tables.exp3(rows, paper.load()).splitlines()
    assert header.startswith("| Task | Method | CTR (%) | paper |")
    assert len(lines) == 9
    tape = next(line for line in lines if line.startswith("| Task 2 | Tape (blind) |"))
    assert "| 5.0 ± 1.0 | N/A |" in tape  # the paper has no blind baselines


def test_every_experiment_table_renders_without_results():
    values = paper.load()
    for name, builder in tables.BUILDERS.items():
        text = builder([], values)
        assert text.count("\n") >= 2, name
    exp2 = tables.exp2([], values)
    assert ">= 75" in exp2 and "| 90 |" in exp2  # GA floor for unseen types, SR seen


def test_select_and_parse_seeds():
    assert select("1") == ["exp1"]
    assert select("all") == ["exp1", "exp2", "exp3", "exp4", "exp5", "runtime"]
    assert select("5,runtime,exp5") == ["exp5", "runtime"]
    with pytest.raises(ConfigError, match="'9'"):
        select("9")
    assert parse_seeds("0,1,2") == (0, 1, 2)
    assert parse_seeds("99") == (99,)
    for bad in ("a", "", "1,1", "-1", "100"):
        with pytest.raises(ConfigError, match="--seeds"):
            parse_seeds(bad)


def test_experiment_cells_follow_the_paper():
    exp1 = EXPERIMENTS["exp1"]
    methods = ("tape", "random", "sgnav", "oracle", "no_target", "vision_only")
    assert {(c.task, c.method) for c in exp1.cells} == {(t, m) for t in (1, 2, 3) for m in methods}
    assert {(c.layout, c.method) for c in EXPERIMENTS["exp4"].cells} == {
        (x, m) for x in "ABCD" for m in methods
    }
    assert {(c.task, c.method) for c in EXPERIMENTS["exp3"].cells} == {
        (t, m) for t in (1, 2, 3) for m in ("tape", "random", "sgnav")
    }
    assert {c.layout for c in EXPERIMENTS["exp4"].cells} == set("ABCD")
    assert {c.task for c in EXPERIMENTS["exp4"].cells} == {1}
    assert {c.method_id for c in EXPERIMENTS["exp5"].cells} == {
        "sgnav",
        "sgnav_no_filtering",
        "sgnav_no_semantic_consistency",
    }
    assert {c.task for c in EXPERIMENTS["exp5"].cells} == {1, 3}
    assert all(c.distractors == "all" for c in EXPERIMENTS["exp3"].cells)
    assert len(EXPERIMENTS["exp2"].cells) == 15


def test_reductions_name_what_departs_from_the_protocol():
    assert reductions(EvalConfig(experiments=select("all"))) == ""
    text = reductions(EvalConfig(experiments=["exp1"], episodes=5, seeds=(0,)))
    assert "5 episodes per seed" in text and "policy seeds 0" in text and "exp2" in text


def test_store_is_atomic_and_ignores_partial_files(tmp_path):
    store = EpisodeStore(tmp_path)
    record = EpisodeRecord(
        key="c/0",
        experiment_cell="c",
        method="sgnav",
        task=1,
        description="d",
        policy_seed=0,
        episode_index=3,
        episode_seed=7,
        target_id="T",
        outcome="timeout",
        steps=600,
        completion_time_s=60.0,
        path_length_m=12.0,
    )
    path = store.write("cell", record)
    (path.parent / ".s0_e0004.json.123.tmp").write_text("{half")  # a write killed half way
    assert store.count() == 1 and store.has("cell", 0, 3) and not store.has("cell", 0, 4)
    assert store.read("cell", 0, 3) == record
    path.write_text("{not json")
    with pytest.raises(ConfigError, match="not a readable episode record"):
        store.read("cell", 0, 3)


def test_cli_rejects_bad_arguments_with_one_line(tmp_path):
    from typer.testing import CliRunner

    from sgnav.cli import build_app

    runner = CliRunner()
    result = runner.invoke(build_app(), ["eval", "--experiment", "7", "--out", str(tmp_path)])
    assert result.exit_code != 0 and "use 1, 2, 3, 4, 5, runtime or all" in str(result.exception)
    result = runner.invoke(build_app(), ["eval", "--backend", "gpu", "--out", str(tmp_path)])
    assert result.exit_code != 0 and "backend" in str(result.exception)
    # a policy seed whose episodes would leave the evaluation range: refused before anything is written
    result = runner.invoke(build_app(), ["eval", "--seeds", "0,100", "--out", str(tmp_path / "run")])
    assert result.exit_code != 0 and "policy seeds 0..99" in str(result.exception)
    assert not any(tmp_path.iterdir())


def test_gallery_chooses_one_episode_per_outcome_and_draws_boxes():
    import numpy as np

    from services.contract import GroundingResult, ImageSize, PromptsOut, TargetOut
    from sgnav.evaluation import gallery
    from sgnav.evaluation.episodes import RefreshRecord

    def record(outcome, seed, index, method="sgnav"):
        return EpisodeRecord(
            key=f"c/{index}",
            experiment_cell="c",
            method=method,
            task=1,
            description="d",
            policy_seed=seed,
            episode_index=index,
            episode_seed=index,
            target_id="T",
            outcome=outcome,
            steps=10,
            completion_time_s=1.0,
            path_length_m=1.0,
        )

    records = [
        record("timeout", 1, 0),
        record("success", 0, 5),
        record("success", 0, 2),
        record("collision", 0, 1, method="oracle"),
    ]
    chosen = gallery.choose(records)
    assert list(chosen) == ["success", "timeout"] and chosen["success"].episode_index == 2

    frame = np.zeros((24, 32, 3), np.uint8)
    result = GroundingResult(
        description="d",
        target=TargetOut(box=[4, 4, 20, 16], score=0.9, phrase="buoy"),
        z_t=[1, 0.4, 0.4, 0.5, 0.5, 0.25, 0.9, 0],
        candidates=[],
        prompts=PromptsOut(positive=["buoy"], negative=[]),
        timings_ms={},
        image=ImageSize(width=32, height=24),
    )
    refresh = RefreshRecord(
        step=0,
        grounded_box=(4, 4, 20, 16),
        target_box=(4, 4, 20, 16),
        target_visible_fraction=1.0,
        matched_id="T",
    )
    drawn = gallery.draw(frame, refresh, result, "T")
    assert drawn[16, 10].tolist() == [0, 200, 0]  # green box edge: the instructed target
    wrong = gallery.draw(frame, refresh.model_copy(update={"matched_id": "D"}), result, "T")
    assert wrong[16, 10].tolist() == [230, 30, 30]
    big = gallery.captioned(drawn, "success")
    assert big.shape == (24 * gallery.SCALE + gallery.CAPTION_PX, 32 * gallery.SCALE, 3)
