"""Markdown tables in the paper's layouts, with the paper's figures beside ours, and results.md.

Every table is generated from the result rows (the CSVs), never typed in: each metric column of the
paper's table becomes an "ours" column and a "paper" column (metrics the paper does not report, such
as WTR_selected and WTR_reached, get no paper column). N/A follows the paper: the grounder's own
metrics (STA, GA, WTR_selected) for methods without it, CT and PE without a successful episode. The
blind baselines ``tape`` and ``random`` lead the Exp-1, -3 and -4 tables.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

from sgnav.evaluation.endings import NAMED_OUTCOMES, NEVER_IN_VIEW
from sgnav.evaluation.experiments import EXPERIMENTS, INSTRUCTION_TYPES, METHOD_LABELS
from sgnav.evaluation.groundings import GROUNDED
from sgnav.evaluation.paper import PaperKey, PaperValue
from sgnav.evaluation.routes import BLOCKED_SHARE, SPLITS

if TYPE_CHECKING:
    from sgnav.evaluation.results import Row

NA = "N/A"
#: Decimals per metric (as the paper prints them); others get one.
DECIMALS: dict[str, int] = {"PE": 3, "STA": 2, "time_ms": 2, "p50_ms": 2, "p90_ms": 2, "p95_ms": 2}
#: Column headers of metrics.
HEADERS: dict[str, str] = {
    "SR": "SR (%)",
    "STA": "STA (%)",
    "GA": "GA (%)",
    "WTR": "WTR (%)",
    "WTR_selected": "WTR sel. (%)",
    "WTR_reached": "WTR reached (%)",
    "CTR": "CTR (%)",
    "DRR": "DRR (%)",
    "DRR_colour": "DRR colour (%)",
    "DRR_shape": "DRR shape (%)",
    "DRR_semantic": "DRR semantic (%)",
    "ColR": "ColR (%)",
    "CT": "CT (sim. s)",
    "PE": "PE",
}
#: Our runtime components -> the paper's Table 3 rows.
PAPER_COMPONENTS: dict[str, str] = {
    "detection": "groundingdino",
    "verification": "clip_verification",
    "filtering": "filtering_and_state",
    "policy": "ppo_inference",
    "total": "total",
}
BASELINES = ("tape", "random", "vision_only_ppo", "no_target_ppo", "oracle_ppo", "sgnav")
EXP3_METHOD_IDS = ("tape", "random", "sgnav")
VARIANT_IDS = ("sgnav", "sgnav_no_filtering", "sgnav_no_semantic_consistency")

RowKey = tuple[str, str, str, str]  # task, setting, method, metric


def fmt(mean: float | None, std: float | None, metric: str) -> str:
    """``mean ± std`` with the paper's decimals; N/A for a missing value."""
    if mean is None:
        return NA
    digits = DECIMALS.get(metric, 1)
    return f"{mean:.{digits}f}" if std is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def index(rows: Iterable[Row]) -> dict[RowKey, Row]:
    return {(r.task, r.setting, r.method, r.metric): r for r in rows}


def _ours(rows: dict[RowKey, Row], task: str, setting: str, method: str, metric: str) -> str:
    row = rows.get((task, setting, method, metric))
    return fmt(row.mean if row else None, row.std if row else None, metric)


def _paper(
    paper: dict[PaperKey, PaperValue], exp: str, task: str, setting: str, method: str, metric: str
) -> str:
    value = paper.get((exp, task, setting, method, metric))
    return value.text() if value else NA


def _table(header: Sequence[str], lines: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return "\n".join(out)


def _grid(
    exp: str,
    rows: Sequence[Row],
    paper: dict[PaperKey, PaperValue],
    row_specs: Sequence[tuple[Sequence[str], str, str, str]],
    metrics: Sequence[str],
    lead: Sequence[str],
) -> str:
    """Rows of (leading cells, task, setting, method); each metric as ours | paper columns."""
    by_key = index(rows)
    published = {key[4] for key in paper if key[0] == exp}
    header = [*lead]
    for metric in metrics:
        header += [HEADERS.get(metric, metric)] + (["paper"] if metric in published else [])
    lines = []
    for leading, task, setting, method in row_specs:
        line = list(leading)
        for metric in metrics:
            line.append(_ours(by_key, task, setting, method, metric))
            if metric in published:
                line.append(_paper(paper, exp, task, setting, method, metric))
        lines.append(line)
    return _table(header, lines)


def exp1(rows: Sequence[Row], paper: dict[PaperKey, PaperValue]) -> str:
    specs = [([f"Task {t}", METHOD_LABELS[m]], str(t), "layoutA", m) for t in (1, 2, 3) for m in BASELINES]
    return _grid("exp1", rows, paper, specs, EXPERIMENTS["exp1"].metrics, ["Task", "Method"])


def exp2(rows: Sequence[Row], paper: dict[PaperKey, PaperValue]) -> str:
    """Figure 7 as a table: per instruction type, SR and GA per task and pooled over tasks."""
    by_key = index(rows)
    header = ["Instruction"]
    for metric in ("SR", "GA"):
        header += [f"{metric} T{t} (%)" for t in (1, 2, 3)] + [f"{metric} all (%)", "paper"]
    lines = []
    for kind in INSTRUCTION_TYPES:
        line = [kind]
        for metric in ("SR", "GA"):
            line += [_ours(by_key, str(t), kind, "sgnav", metric) for t in (1, 2, 3)]
            line.append(_ours(by_key, "all", kind, "sgnav", metric))
            value = paper.get(("exp2", "all", kind, "sgnav", metric))
            if value is None and metric == "GA" and kind != "seen":
                floor = paper.get(("exp2", "all", "unseen_min", "sgnav", "GA"))
                line.append(f">= {floor.mean:.0f}" if floor else NA)
            else:
                line.append(value.text() if value else NA)
        lines.append(line)
    return _table(header, lines)


def exp3(rows: Sequence[Row], paper: dict[PaperKey, PaperValue]) -> str:
    specs = [
        ([f"Task {t}", METHOD_LABELS[m]], str(t), "distractors", m)
        for t in (1, 2, 3)
        for m in EXP3_METHOD_IDS
    ]
    return _grid("exp3", rows, paper, specs, EXPERIMENTS["exp3"].metrics, ["Task", "Method"])


def with_layout_a(paper: dict[PaperKey, PaperValue]) -> dict[PaperKey, PaperValue]:
    """The paper's figures with Exp-4 Layout A (training layout, not in Table 11) taken from Table 8's
    Task 1, the same setting."""
    out = dict(paper)
    for (exp, task, setting, method, metric), value in paper.items():
        if exp == "exp1" and task == "1" and setting == "layoutA":
            out.setdefault(("exp4", "1", "layoutA", method, metric), value)
    return out


def exp4(rows: Sequence[Row], paper: dict[PaperKey, PaperValue]) -> str:
    """Table 11, with Layout A rows whose paper column is Table 8's Task 1."""
    paper = with_layout_a(paper)
    specs = [
        ([METHOD_LABELS[m], f"Layout {layout}"], "1", f"layout{layout}", m)
        for m in BASELINES
        for layout in "ABCD"
    ]
    return _grid("exp4", rows, paper, specs, EXPERIMENTS["exp4"].metrics, ["Method", "Eval. layout"])


def exp5(rows: Sequence[Row], paper: dict[PaperKey, PaperValue]) -> str:
    labels = {"sgnav": "Full SGNav"}
    specs = [
        ([f"Task {t}", labels.get(v, METHOD_LABELS[v])], str(t), "layoutA", v)
        for t in (1, 3)
        for v in VARIANT_IDS
    ]
    return _grid("exp5", rows, paper, specs, EXPERIMENTS["exp5"].metrics, ["Task", "Variant"])


def runtime(rows: Sequence[Row], paper: dict[PaperKey, PaperValue]) -> str:
    """Table 3 layout with percentiles: per refresh and amortised per control step (ms)."""
    by_key = index(rows)
    components = list(dict.fromkeys(r.method for r in rows if r.setting == "per_refresh_ms"))
    if not components:
        from sgnav.evaluation.runtime import COMPONENT_ORDER, POLICY, TOTAL

        components = [*COMPONENT_ORDER, POLICY, TOTAL]
    header = [
        "Component",
        "per refresh (ms)",
        "p50",
        "p90",
        "p95",
        "paper per refresh",
        "amortised (ms/step)",
        "p95",
        "paper amortised",
    ]
    lines = []
    for component in components:
        line = [component]
        for setting, extra in (
            ("per_refresh_ms", ("p50_ms", "p90_ms", "p95_ms")),
            ("amortised_ms_per_step", ("p95_ms",)),
        ):
            line.append(_ours(by_key, "all", setting, component, "time_ms"))
            line += [_ours(by_key, "all", setting, component, m).split(" ±")[0] for m in extra]
            paper_name = PAPER_COMPONENTS.get(component)
            cell = _paper(paper, "runtime", "all", setting, paper_name, "time_ms") if paper_name else NA
            if component == "filtering" and cell != NA:
                cell += " (with state)"
            if component == "state" and setting == "per_refresh_ms":
                cell = "in filtering"
            line.append(cell)
        lines.append(line)
    return _table(header, lines)


#: The (label, task, setting) rows of the Exp-1 and held-out Exp-4 breakdowns.
BREAKDOWN_GROUPS: tuple[tuple[str, str, str], ...] = (
    *((f"Task {t}, Layout A", str(t), "layoutA") for t in (1, 2, 3)),
    *((f"Task 1, Layout {x}", "1", f"layout{x}") for x in "BCD"),
)


def routes(rows: Sequence[Row]) -> str:
    """Exp 1 (Tasks 1-3, Layout A) and Exp 4 (Layouts B-D): the blocked share of the episodes and SR,
    WTR reached and ColR over the blocked and the clear ones."""
    by_key = index(rows)
    metrics = ("SR", "WTR_reached", "ColR")
    header = ["Scenes", "Method", "blocked (% of episodes)"]
    header += [f"{HEADERS[m].replace(' (%)', '')} {split} (%)" for m in metrics for split in SPLITS]
    lines = []
    for label, task, setting in BREAKDOWN_GROUPS:
        for method in BASELINES:
            share = by_key.get((task, setting, method, BLOCKED_SHARE))
            if share is None:
                continue
            cells = [label, METHOD_LABELS[method], fmt(share.mean, share.std, BLOCKED_SHARE)]
            cells += [
                _ours(by_key, task, f"{setting}|{split}", method, m) for m in metrics for split in SPLITS
            ]
            lines.append(cells)
    return _table(header, lines)


#: Objects named per endings cell before the rest are summed as "others".
ENDINGS_SHOWN = 4


def _named(counts: Sequence[tuple[str, int]]) -> str:
    if not counts:
        return "0"
    shown = ", ".join(f"{name} {count}" for name, count in counts[:ENDINGS_SHOWN])
    rest = sum(count for _, count in counts[ENDINGS_SHOWN:])
    total = sum(count for _, count in counts)
    return f"{total}: {shown}" + (f", others {rest}" if rest else "")


def endings(rows: Sequence[Row]) -> str:
    """Per cell: failed episodes of all, collisions and wrong targets by object, out of bounds, timeouts."""
    header = [
        "Scenes",
        "Method",
        "failed / episodes",
        "collisions",
        "wrong target reached",
        "out of bounds",
        "timeouts (target never in view)",
    ]
    lines = []
    for label, task, setting in BREAKDOWN_GROUPS:
        for method in BASELINES:
            cell = [r for r in rows if (r.task, r.setting, r.method) == (task, setting, method)]
            if not cell:
                continue
            count = {r.metric: int(r.mean) for r in cell}
            never = count.pop(NEVER_IN_VIEW, 0)
            named = {
                kind: [(m.split(":", 1)[1], c) for m, c in count.items() if m.startswith(f"{kind}:")]
                for kind in NAMED_OUTCOMES
            }
            lines.append(
                [
                    label,
                    METHOD_LABELS[method],
                    f"{sum(count.values())} / {cell[0].n}",
                    _named(named["collision"]),
                    _named(named["wrong_target"]),
                    str(count.get("out_of_bounds", 0)),
                    f"{count.get('timeout', 0)} ({never})",
                ]
            )
    return _table(header, lines)


def groundings(rows: Sequence[Row]) -> str:
    """SGNav's refreshes per cell by the target's visibility and what was grounded; the objects taken
    instead of the target."""
    groups = [(f"Exp {1 if s == 'layoutA' else 4}, {label}", t, s) for label, t, s in BREAKDOWN_GROUPS]
    groups[3:3] = [(f"Exp 3, Task {t}, all distractors", str(t), "distractors") for t in (1, 2, 3)]
    header = [
        "Scenes",
        "refreshes",
        "target visible: target / other / no object / nothing",
        "marginal: target / other / no object / nothing",
        "out of view: other / no object / nothing",
        "taken instead of the target",
    ]
    lines = []
    for label, task, setting in groups:
        cell = [r for r in rows if (r.task, r.setting, r.method) == (task, setting, "sgnav")]
        if not cell:
            continue
        count = {r.metric: int(r.mean) for r in cell}

        def split(visibility: str, kinds: Sequence[str], count: dict[str, int] = count) -> str:
            return " / ".join(str(count.get(f"{visibility}:{kind}", 0)) for kind in kinds)

        instead = [(m.split(":", 1)[1], c) for m, c in count.items() if m.startswith("other:")]
        lines.append(
            [
                label,
                str(cell[0].n),
                split("visible", GROUNDED),
                split("marginal", GROUNDED),
                split("out_of_view", tuple(k for k in GROUNDED if k != "target")),  # none in view to hit
                _named(instead),
            ]
        )
    return _table(header, lines)


BUILDERS = {"exp1": exp1, "exp2": exp2, "exp3": exp3, "exp4": exp4, "exp5": exp5, "runtime": runtime}
