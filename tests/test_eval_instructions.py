"""Exp 2 uses exactly the sentences of paper Table 5 (held once, in sim_service's tasks.yaml)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from services.errors import ConfigError
from sgnav.evaluation.episode_loop import instruction
from sgnav.evaluation.experiments import INSTRUCTION_TYPES

PAPER = Path(__file__).resolve().parents[1] / ".." / "shared" / "seed" / "000_adfa0618ee9dbf22.txt"


def _paper_table5() -> dict[str, list[str]]:
    text = PAPER.read_text(encoding="utf-8")
    body = text[text.index(r"\label{tab:exp2_instructions}") :]
    body = body[body.index(r"\midrule") + len(r"\midrule") : body.index(r"\bottomrule")]
    rows: dict[str, list[str]] = {}
    for chunk in body.split(r"\\"):
        cells = [re.sub(r"\s+", " ", c).strip() for c in chunk.split("&")]
        if len(cells) == 4:
            rows[cells[0].lower()] = cells[1:]
    return rows


@pytest.mark.shared
def test_instructions_are_paper_table_5():
    if not PAPER.is_file():
        pytest.skip("../shared/seed (the paper) is absent")
    table = _paper_table5()
    assert list(table) == list(INSTRUCTION_TYPES)
    for kind, sentences in table.items():
        assert [instruction(task, kind) for task in (1, 2, 3)] == sentences


def test_unknown_instruction_type_is_a_config_error():
    with pytest.raises(ConfigError, match="instruction type 'poetic'"):
        instruction(1, "poetic")
