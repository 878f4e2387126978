"""The committed evaluation runs re-derive from their committed per-episode records.

``docs/runs/<protocol>/`` holds one run's compressed records (``records/*.jsonl.gz``), its
``run.json``, ``checkpoints.json`` and CSVs; ``docs/results.md`` (``paper``) and
``docs/results-randomised.md`` are its pages. ``sgnav eval report --from`` on the records alone must
give the committed CSVs byte for byte and the pages' tables line for line.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sgnav.evaluation.report import RESULTS_PAGES, report_from

DOCS = Path(__file__).resolve().parents[1] / "docs"
RUNS = DOCS / "runs"
#: The issue's bounds: at most 30 MB of committed records, at least 20 episodes x 3 seeds a cell.
MAX_BYTES = 30 * 1024 * 1024
MIN_EPISODES, MIN_SEEDS = 20, 3


def _tables(text: str) -> list[str]:
    """Table lines up to the runtime table (a timing, not re-derivable from episode records)."""
    return [line for line in text.split("## Runtime")[0].splitlines() if line.startswith("|")]


@pytest.mark.parametrize("protocol", sorted(RESULTS_PAGES))
def test_committed_results_re_derive_from_their_records(protocol, tmp_path):
    source = RUNS / protocol
    rows = report_from(source, tmp_path, plots=False)
    experiments = [name for name in rows if name != "runtime"]
    assert {"exp1", "exp3", "exp4"} <= set(experiments)
    for name in experiments:
        assert (tmp_path / f"{name}.csv").read_bytes() == (source / f"{name}.csv").read_bytes(), name
    page = (DOCS / RESULTS_PAGES[protocol]).read_text(encoding="utf-8")
    assert _tables((tmp_path / "results.md").read_text(encoding="utf-8")) == _tables(page)
    # the run is what the page says: this protocol, a clean commit, >= 20 episodes x 3 seeds
    meta = json.loads((source / "run.json").read_text(encoding="utf-8"))
    assert meta["config"]["protocol"] == protocol
    assert meta["config"]["episodes"] >= MIN_EPISODES and len(meta["config"]["seeds"]) >= MIN_SEEDS
    for entry in meta["commands"]:
        assert entry["commit"] and "uncommitted" not in entry["commit"], entry
        assert f"`{entry['commit']}`" in page
    assert f"# Results: the `{protocol}` protocol" in page


def test_committed_records_stay_small():
    files = [p for p in RUNS.rglob("*") if p.is_file()]
    assert files and sum(p.stat().st_size for p in files) <= MAX_BYTES
