"""How the failed Exp-1 and Exp-4 episodes end: what each collided with, which other candidate each
reached, how many left the water or timed out.

Decided by the simulator's outcome and the object it names (ground truth), pooled over policy seeds.
Rows: experiment ``endings``, task, setting ``layout<X>``, the method id, metric
``collision:<object id>``, ``wrong_target:<object id>``, ``out_of_bounds``, ``timeout`` or
``timeout:never_in_view`` (timeouts in which no refresh frame held any pixel of the target: the
policy never turned to it); ``mean`` is the number of such episodes and ``n`` the cell's episodes over
all seeds (``std`` empty).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from sgnav.evaluation import metrics as M
from sgnav.evaluation.experiments import breakdown_cells
from sgnav.evaluation.results import Row

if TYPE_CHECKING:
    from sgnav.evaluation.episodes import EpisodeRecord
    from sgnav.evaluation.experiments import Cell

ENDINGS_ID = "endings"
#: Outcomes that name the object they ended at, as ``<outcome>:<object id>``.
NAMED_OUTCOMES = ("collision", "wrong_target")
UNNAMED_OUTCOMES = ("out_of_bounds", "timeout")
#: An ending whose object the record does not name (records written before it was kept).
UNKNOWN_OBJECT = "unknown"
#: Timeouts whose refresh frames never held a pixel of the target (also counted in ``timeout``).
NEVER_IN_VIEW = "timeout:never_in_view"


def _ending(record: EpisodeRecord) -> str | None:
    if record.outcome == "collision":
        return f"collision:{record.collision_id or UNKNOWN_OBJECT}"
    if record.outcome == "wrong_target":
        return f"wrong_target:{record.wrong_target_id or UNKNOWN_OBJECT}"
    return record.outcome if record.outcome in UNNAMED_OUTCOMES else None


def ending_rows(episodes: Callable[[Cell, int], Sequence[EpisodeRecord]], seeds: Sequence[int]) -> list[Row]:
    """Counts of every failure ending per cell, most frequent first (ties by name)."""
    rows: list[Row] = []
    for cell in breakdown_cells():
        records = [e for seed in seeds for e in episodes(cell, seed)]
        if not records:
            continue
        counts = Counter(ending for ending in map(_ending, records) if ending is not None)
        never = sum(
            r.outcome == "timeout" and all(M.target_visibility(f) == "out_of_view" for f in r.refreshes)
            for r in records
        )
        if never:
            counts[NEVER_IN_VIEW] = never
        for ending, count in sorted(counts.items(), key=lambda item: (-item[1], item[0])):
            rows.append(
                Row(
                    ENDINGS_ID,
                    str(cell.task),
                    f"layout{cell.layout}",
                    cell.method_id,
                    ending,
                    count,
                    None,
                    len(records),
                )
            )
    return rows
