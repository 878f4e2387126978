"""Figures of the evaluation (matplotlib, Agg): rate bars, trajectories, instruction types (Figure 7).

Every function writes one PNG atomically and returns its path. Bars carry the seed std as error
bars; the paper's figure for the same bar, where it has one, is drawn as a black diamond.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sgnav.evaluation.experiments import INSTRUCTION_TYPES, METHOD_LABELS
from sgnav.evaluation.paper import PaperKey, PaperValue
from sgnav.visuals import draw_scene, save_figure

if TYPE_CHECKING:
    from sgnav.evaluation.episodes import EpisodeRecord
    from sgnav.evaluation.results import Row

#: Figure resolution (dots per inch).
DPI = 110
#: Bar colours per method id (colour-blind-safe Okabe-Ito palette).
METHOD_COLOURS: dict[str, str] = {
    "tape": "#000000",
    "random": "#F0E442",
    "vision_only_ppo": "#E69F00",
    "no_target_ppo": "#999999",
    "oracle_ppo": "#0072B2",
    "sgnav": "#009E73",
    "sgnav_no_filtering": "#D55E00",
    "sgnav_no_semantic_consistency": "#CC79A7",
}
TASK_COLOURS = ("#CC79A7", "#009E73", "#E69F00")
OUTCOME_STYLES: dict[str, str] = {
    "success": "-",
    "timeout": ":",
    "collision": "--",
    "wrong_target": "-.",
    "out_of_bounds": "--",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rate_bars(
    rows: Sequence[Row],
    paper: dict[PaperKey, PaperValue],
    experiment: str,
    metric: str,
    groups: Sequence[tuple[str, str, str]],
    methods: Sequence[str],
    path: Path,
    title: str,
) -> Path:
    """Grouped bars of ``metric`` (%): one group per (label, task, setting), one bar per method."""
    plt = _pyplot()
    import numpy as np

    by_key = {(r.task, r.setting, r.method, r.metric): r for r in rows}
    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(groups)), 3.4))
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(groups))
    for m, method in enumerate(methods):
        offset = x - 0.4 + width * (m + 0.5)
        means = [by_key.get((t, s, method, metric)) for _, t, s in groups]
        ax.bar(
            offset,
            [r.mean if r else 0.0 for r in means],
            width,
            yerr=[(r.std or 0.0) if r else 0.0 for r in means],
            capsize=3,
            color=METHOD_COLOURS.get(method, "#56B4E9"),
            label=METHOD_LABELS.get(method, method),
        )
        published = [paper.get((experiment, t, s, method, metric)) for _, t, s in groups]
        xs = [o for o, p in zip(offset, published, strict=True) if p is not None]
        if xs:
            ax.scatter(
                xs,
                [p.mean for p in published if p is not None],
                marker="D",
                s=18,
                color="black",
                zorder=3,
                label="paper" if m == 0 else None,
            )
    ax.set_xticks(x, [label for label, _, _ in groups])
    ax.set_ylim(0, 105)
    ax.set_ylabel(f"{metric} (%)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncols=3, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path, DPI)


def instruction_bars(rows: Sequence[Row], paper: dict[PaperKey, PaperValue], path: Path) -> Path:
    """Paper Figure 7: SR (left) and GA (right) per instruction type, one bar per task, with the
    mean under seen instructions as a dashed line and the paper's all-task figures as diamonds."""
    plt = _pyplot()
    import numpy as np

    by_key = {(r.task, r.setting, r.method, r.metric): r for r in rows}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    x = np.arange(len(INSTRUCTION_TYPES))
    width = 0.26
    for ax, metric in zip(axes, ("SR", "GA"), strict=True):
        for t, task in enumerate((1, 2, 3)):
            found = [by_key.get((str(task), kind, "sgnav", metric)) for kind in INSTRUCTION_TYPES]
            ax.bar(
                x + (t - 1) * width,
                [r.mean if r else 0.0 for r in found],
                width,
                yerr=[(r.std or 0.0) if r else 0.0 for r in found],
                capsize=2,
                color=TASK_COLOURS[t],
                label=f"Task {task}",
            )
        seen = by_key.get(("all", "seen", "sgnav", metric))
        if seen is not None:
            ax.axhline(seen.mean, linestyle="--", color="black", linewidth=1, label="seen (mean)")
        published = [
            (i, paper.get(("exp2", "all", kind, "sgnav", metric))) for i, kind in enumerate(INSTRUCTION_TYPES)
        ]
        published = [(i, p) for i, p in published if p is not None]
        if published:
            ax.scatter(
                [i for i, _ in published],
                [p.mean for _, p in published],
                marker="D",
                s=18,
                color="black",
                zorder=3,
                label="paper (all tasks)",
            )
        ax.set_xticks(x, INSTRUCTION_TYPES)
        ax.set_title(f"{metric} (%)", fontsize=10)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    return save_figure(fig, path, DPI)


def trajectories(panels: Sequence[tuple[str, Any, Sequence[EpisodeRecord]]], path: Path, title: str) -> Path:
    """Top-down panels: water bounds, structures, objects, start and the target's stand-off region,
    with each episode's path coloured by method and styled by outcome."""
    plt = _pyplot()

    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2), squeeze=False)
    for ax, (label, scene, records) in zip(axes[0], panels, strict=True):
        draw_scene(ax, scene)
        for record in records:
            method = record.method if record.variant == "full" else f"{record.method}_{record.variant}"
            method_id = {
                "oracle": "oracle_ppo",
                "no_target": "no_target_ppo",
                "vision_only": "vision_only_ppo",
            }.get(method, method)
            points = record.trajectory
            if len(points) > 1:
                xs, ys = zip(*points, strict=True)
                ax.plot(
                    xs,
                    ys,
                    color=METHOD_COLOURS.get(method_id, "#56B4E9"),
                    linestyle=OUTCOME_STYLES.get(record.outcome, "-"),
                    linewidth=1.4,
                    label=f"{METHOD_LABELS.get(method_id, method_id)}: {record.outcome}",
                )
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, DPI)
