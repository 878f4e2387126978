"""The paper's published result tables, carried as data (``data/paper_results.csv``).

The file is the paper's Tables 3 and 8-12 and the Figure-7 figures quoted in its text, in the long
format (experiment, task, setting, method, metric, mean, std). Method ids follow this project's
output, except that the paper's file names full SGNav in Exp 5 ``sgnav_full``; it is read as ``sgnav``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

#: The packaged copy of the paper's tables.
PAPER_RESULTS = Path(__file__).resolve().parent / "data" / "paper_results.csv"
#: Method ids of the paper's file that this project spells differently.
_METHOD_ALIASES = {"sgnav_full": "sgnav"}


@dataclass(frozen=True)
class PaperValue:
    """One published figure: mean and std (None where the paper gives none), and both as printed."""

    mean: float
    std: float | None
    mean_text: str = ""
    std_text: str = ""

    def text(self) -> str:
        """The figure as the paper prints it, e.g. ``98.59 ± 0.64``."""
        mean = self.mean_text or f"{self.mean:g}"
        if self.std is None:
            return mean
        return f"{mean} ± {self.std_text or f'{self.std:g}'}"


PaperKey = tuple[str, str, str, str, str]  # experiment, task, setting, method, metric


def load(path: Path = PAPER_RESULTS) -> dict[PaperKey, PaperValue]:
    """The paper's figures keyed by (experiment, task, setting, method, metric)."""
    values: dict[PaperKey, PaperValue] = {}
    with open(path, encoding="utf-8", newline="") as handle:
        for row in csv.DictReader(handle):
            method = _METHOD_ALIASES.get(row["method"], row["method"])
            key = (row["experiment"], row["task"], row["setting"], method, row["metric"])
            std = row["std"].strip()
            values[key] = PaperValue(
                float(row["mean"]), float(std) if std else None, row["mean"].strip(), std
            )
    return values
