"""What each grounding stage removes, and whether it changes the choice: the evidence behind Exp 5.

Experiment 5 switches harbour-aware filtering or semantic verification off and compares SR. When a
row does not move, this benchmark says why: on the grounding benchmark's views (Layout A, every
Exp-3 distractor, start and approach views, evaluation-range seeds, the task's Table-5 ``seen``
wording) it grounds each view with the full pipeline and with each stage switched off, and counts

* per stage, the candidates it removed (filtering: geometry, attribute, conflict; verification:
  below tau_s, and the size rule);
* the views where switching the stage off changes the chosen box, and of those how often the full
  pipeline's choice is the right one (the stage *saved* the view) or the ablated one is (it *cost*
  the view). A choice is right when its IoU with the instructed target's true box is >= 0.5; the
  ground truth is read here for scoring only.

    .venv/bin/python benchmarks/bench_stages.py [--seeds 20] [--protocol paper] [--split validation]
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from typing import Annotated, Any

import typer
from bench_grounding import IOU_OK, SPLITS, console, views
from rich.progress import track
from rich.table import Table

from services.geometry import iou

#: The ablations of Exp 5 (``GroundingConfig`` switches) and the removal reasons of their stage.
ABLATIONS: dict[str, tuple[dict[str, bool], tuple[str, ...]]] = {
    "filtering": ({"filtering": False}, ("geometry", "attribute", "conflict")),
    "semantic verification": ({"semantic_verification": False}, ("semantic", "size")),
}
#: Two choices are the same object when their boxes overlap this much.
SAME_BOX_IOU = 0.5


@dataclass
class StageTally:
    """One stage's counts over the views."""

    views: int = 0
    removed: Counter = field(default_factory=Counter)
    changed: int = 0
    saved: int = 0
    cost: int = 0


def _right(result: Any, truth_box: Any) -> bool:
    return result.target is not None and iou(result.target.box, truth_box) >= IOU_OK


def _same_choice(a: Any, b: Any) -> bool:
    if a.target is None or b.target is None:
        return a.target is None and b.target is None
    return iou(a.target.box, b.target.box) >= SAME_BOX_IOU


def measure(shots: list, grounders: dict[str, Any]) -> dict[tuple[str, str], StageTally]:
    """Tallies per (protocol, stage) over the views."""
    tallies: dict[tuple[str, str], StageTally] = {}
    for shot in track(shots, description="grounding with and without each stage", console=console):
        description = shot.descriptions["seen"]
        truth_box = shot.truth.target().box
        full = grounders["full"].ground(shot.image, description)
        reasons = Counter(c.rejected_by for c in full.candidates if c.rejected_by)
        for stage, (_, stage_reasons) in ABLATIONS.items():
            tally = tallies.setdefault((shot.protocol, stage), StageTally())
            tally.views += 1
            for reason in stage_reasons:
                tally.removed[reason] += reasons[reason]
            ablated = grounders[stage].ground(shot.image, description)
            if not _same_choice(full, ablated):
                tally.changed += 1
                tally.saved += _right(full, truth_box) and not _right(ablated, truth_box)
                tally.cost += _right(ablated, truth_box) and not _right(full, truth_box)
    return tallies


def table(tallies: dict[tuple[str, str], StageTally]) -> Table:
    out = Table(title="grounding stages: what each removes and whether it changes the choice")
    for column in (
        "protocol",
        "stage",
        "views",
        "removed per view",
        "choice changed without it",
        "saved (full right, ablated wrong)",
        "cost (ablated right, full wrong)",
    ):
        out.add_column(column, justify="left" if column in ("protocol", "stage") else "right")
    for (protocol, stage), t in sorted(tallies.items()):
        removed = ", ".join(f"{reason} {count / t.views:.2f}" for reason, count in sorted(t.removed.items()))
        out.add_row(
            protocol,
            stage,
            str(t.views),
            removed,
            f"{t.changed} ({t.changed / t.views:.0%})",
            str(t.saved),
            str(t.cost),
        )
    out.caption = f"load average (1 min) at the end: {os.getloadavg()[0]:.2f}"
    return out


def main(
    seeds: Annotated[int, typer.Option(min=1, help="Seeds per task and protocol.")] = 20,
    protocol: Annotated[
        list[str] | None, typer.Option(help="paper|randomised (repeatable; default both).")
    ] = None,
    split: Annotated[
        str, typer.Option(help="Scene seeds: evaluation (reported figures) or validation (development).")
    ] = "evaluation",
) -> None:
    """Ground every view with the full pipeline and with each Exp-5 stage off; print the table."""
    from grounding_service.config import GroundingConfig
    from grounding_service.pipeline import Grounder

    if split not in SPLITS:
        raise typer.BadParameter(f"--split {split!r}: use one of {', '.join(SPLITS)}")
    protocols = tuple(protocol or ("paper", "randomised"))
    shots, _ = views(seeds, "A", "all", protocols, SPLITS[split])
    grounders = {"full": Grounder(GroundingConfig())}
    for stage, (switches, _) in ABLATIONS.items():
        grounders[stage] = Grounder(GroundingConfig(**switches))
    for grounder in grounders.values():
        grounder.warmup()
    console.print(table(measure(shots, grounders)))


if __name__ == "__main__":
    typer.run(main)
