"""What SGNav grounded at the refreshes where it did not ground its target, by the target's
visibility then.

For every SGNav cell of Exp 1, 3 and the held-out Exp-4 layouts, pooled over policy seeds: each refresh
is classed by the instructed target's ground truth (:func:`sgnav.evaluation.metrics.target_visibility`:
visible, marginal, out of view) and by what was grounded: the target (IoU >= 0.5), another scene object
(the record's ``matched_id``), a box that corresponds to no object, or nothing. The rows say whether a
wrong grounding happened with the target in view, where verification chose wrongly, or with it out of
view, where any grounding is a false positive; and which objects were taken instead.

Rows: experiment ``groundings``, task, the cell's setting, method ``sgnav``, metric
``<visibility>:<what>`` (what: ``target``, ``other``, ``unmatched``, ``nothing``) or
``other:<object id>``; ``mean`` is the number of refreshes, ``n`` all refreshes of the cell.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from sgnav.evaluation import metrics as M
from sgnav.evaluation.experiments import EXPERIMENTS, breakdown_cells
from sgnav.evaluation.results import Row

if TYPE_CHECKING:
    from sgnav.evaluation.episodes import EpisodeRecord, RefreshRecord
    from sgnav.evaluation.experiments import Cell

GROUNDINGS_ID = "groundings"
VISIBILITIES = ("visible", "marginal", "out_of_view")
GROUNDED = ("target", "other", "unmatched", "nothing")


def grounding_cells() -> tuple[Cell, ...]:
    """SGNav's cells of Exp 1, Exp 3 and the held-out Exp-4 layouts."""
    cells = [*breakdown_cells(), *EXPERIMENTS["exp3"].cells]
    return tuple(c for c in cells if c.uses_grounding)


def grounded_kind(refresh: RefreshRecord) -> str:
    """What a refresh grounded: the target, another object, a box of no object, or nothing."""
    if refresh.grounded_box is None:
        return "nothing"
    if M.grounded_target(refresh):
        return "target"
    return "other" if refresh.matched_id is not None else "unmatched"


def grounding_rows(
    episodes: Callable[[Cell, int], Sequence[EpisodeRecord]], seeds: Sequence[int]
) -> list[Row]:
    rows: list[Row] = []
    for cell in grounding_cells():
        records = [e for seed in seeds for e in episodes(cell, seed)]
        classes: Counter[str] = Counter()
        others: Counter[str] = Counter()
        for record in records:
            for refresh in record.refreshes:
                kind = grounded_kind(refresh)
                classes[f"{M.target_visibility(refresh)}:{kind}"] += 1
                if kind == "other":
                    others[f"other:{refresh.matched_id}"] += 1
        total = sum(classes.values())
        if not total:
            continue
        counts = [(f"{v}:{g}", classes[f"{v}:{g}"]) for v in VISIBILITIES for g in GROUNDED]
        counts += sorted(others.items(), key=lambda item: (-item[1], item[0]))
        for metric, count in counts:
            rows.append(
                Row(GROUNDINGS_ID, str(cell.task), cell.setting, cell.method_id, metric, count, None, total)
            )
    return rows
