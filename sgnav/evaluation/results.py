"""Result rows and their CSV files, in the long format of the paper's ``paper_results.csv``.

Columns: experiment, task, setting, method, metric, mean, std, n. Rates are in percent, CT in
simulated seconds, PE a ratio, runtime in milliseconds; ``std`` is empty where there is none (one
seed, percentiles); ``n`` is the pooled denominator of the metric over all seeds.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from services.files import atomic_write_text

#: Columns of every results CSV (paper_results.csv plus ``n``).
CSV_COLUMNS: tuple[str, ...] = ("experiment", "task", "setting", "method", "metric", "mean", "std", "n")


@dataclass(frozen=True)
class Row:
    """One line of a results CSV."""

    experiment: str
    task: str
    setting: str
    method: str
    metric: str
    mean: float
    std: float | None
    n: int

    def as_csv(self) -> list[str]:
        std = "" if self.std is None else f"{self.std:.4f}"
        return [
            self.experiment,
            self.task,
            self.setting,
            self.method,
            self.metric,
            f"{self.mean:.4f}",
            std,
            str(self.n),
        ]


def write_csv(path: Path, rows: Iterable[Row]) -> None:
    """Write rows in the long format of paper_results.csv (plus ``n``), atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows:
        writer.writerow(row.as_csv())
    atomic_write_text(path, buffer.getvalue())


def read_csv(path: Path) -> list[Row]:
    """Rows of a results CSV written by :func:`write_csv`."""
    with open(path, encoding="utf-8", newline="") as handle:
        return [
            Row(
                r["experiment"],
                r["task"],
                r["setting"],
                r["method"],
                r["metric"],
                float(r["mean"]),
                float(r["std"]) if r["std"] else None,
                int(r["n"]),
            )
            for r in csv.DictReader(handle)
        ]
