"""Result rows and their CSV files, in the long format of the paper's ``paper_results.csv``.

Columns: experiment, task, setting, method, metric, mean, std, n. Rates are in percent, CT in
simulated seconds, PE a ratio, runtime in milliseconds; ``std`` is empty where there is none (one
seed, percentiles); ``n`` is the pooled denominator of the metric over all seeds.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from services.files import atomic_write_text

if TYPE_CHECKING:
    from sgnav.evaluation.episodes import EpisodeRecord
    from sgnav.evaluation.experiments import Cell, Experiment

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


def experiment_rows(
    experiment: Experiment,
    episodes: Callable[[Cell, int], Sequence[EpisodeRecord]],
    seeds: Sequence[int],
) -> list[Row]:
    """The result rows of ``experiment``: every metric of its table for each (task, setting,
    method), from ``episodes(cell, seed)`` (the run's records of one cell and policy seed).

    The runner calls it with its episode store, ``sgnav eval report --from`` with the compressed
    records alone: the same records give the same rows.
    """
    from sgnav.evaluation import metrics as M

    rows: list[Row] = []
    groups: dict[tuple[str, str, str], list[Cell]] = {}
    for cell in experiment.cells:
        groups.setdefault((str(cell.task), cell.setting, cell.method_id), []).append(cell)
        if experiment.pool_tasks:
            groups.setdefault(("all", cell.setting, cell.method_id), []).append(cell)
    for (task, setting, method_id), cells in groups.items():
        by_seed = [[e for cell in cells for e in episodes(cell, seed)] for seed in seeds]
        for metric in experiment.metrics:
            if metric in M.GROUNDING_METRICS and not cells[0].uses_grounding:
                continue  # N/A: only SGNav grounds the description
            agg = M.compute(experiment.metric_key(metric), by_seed)
            if agg.mean is not None:
                rows.append(Row(experiment.id, task, setting, method_id, metric, agg.mean, agg.std, agg.n))
    return rows
