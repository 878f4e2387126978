"""Everything a finished run writes besides its CSVs: figures, gallery and ``results.md``.

``results.md`` is generated from the CSVs and the run's ``run.json`` only, so ``publish`` can
regenerate ``docs/results.md`` (with the figures copied to ``docs/images/results/``) from an output
folder without running anything.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.files import atomic_write_text
from sgnav.evaluation import paper as paper_data
from sgnav.evaluation import tables
from sgnav.evaluation.experiments import EXPERIMENTS, Cell
from sgnav.evaluation.metrics import VISIBLE_MIN_FRACTION, VISIBLE_MIN_SIDE_PX
from sgnav.evaluation.results import read_csv
from sgnav.evaluation.run_meta import read_meta, run_invocations

if TYPE_CHECKING:
    from sgnav.evaluation.config import EvalConfig, Job, RunResult
    from sgnav.evaluation.episodes import EpisodeRecord, EpisodeStore
    from sgnav.evaluation.results import Row

PLOTS_DIR = "plots"
GALLERY_DIR = "gallery"
#: Episodes drawn per method in each trajectory panel.
TRAJECTORIES_PER_METHOD = 1

DEFINITIONS = f"""\
Metric definitions follow paper section 4.3; choices the paper leaves open:

- A grounded box *corresponds* to an object when their IoU is at least 0.5 (the instructed target is
  preferred when two objects qualify).
- STA pools all semantic refresh steps of all episodes of a seed. A step that grounds nothing while
  the target is visible is wrong; a step that grounds a box while the target is not visible is wrong;
  a step where the target is not visible and nothing is grounded is not counted. *Visible*: a
  ground-truth box with at least {VISIBLE_MIN_FRACTION:.0%} of the target unoccluded and both sides at
  least {VISIBLE_MIN_SIDE_PX:g} px in the 320x240 grounding frame.
- GA: per episode, the first refresh step STA counts is correct; episodes without one are not counted.
- The *final grounded target* of an episode is the object most of its refreshes grounded (ties: the
  later one). WTR counts episodes that end as wrong_target or whose final grounded target is another
  object; CTR those that reach the target, or reach no other target and finally ground it.
- DRR pools all predefined distractors of all episodes; a distractor is rejected when it is neither
  the final grounded target nor reached. In Exp 3 these are the three Exp-3 distractors and the
  other task targets; DRR per type counts one type; in Exp 5 (no Exp-3 distractors, as in the paper)
  they are the scene's other task targets.
- CT (simulated seconds) and PE (L_ref / L) average successful episodes; N/A without a success.
- mean ± std: sample standard deviation over policy seeds; `n` in the CSVs is the pooled
  denominator (episodes, refresh steps, distractors or successes) over all seeds.
- STA, GA, WTR, CTR and DRR are N/A for the baselines, which resolve no language-grounded target.
"""


# --------------------------------------------------------------------------- figures
def _figures(
    config: EvalConfig,
    result: RunResult,
    store: EpisodeStore,
    per_experiment: dict[str, list[Job]],
    runner: Any,
) -> None:
    from sgnav.evaluation import gallery, plots

    paper = paper_data.load()
    plot_dir = config.out / PLOTS_DIR
    rows = result.rows
    bars = {
        "exp1": ("SR", [(f"Task {t}", str(t), "layoutA") for t in (1, 2, 3)], tables.BASELINES),
        "exp3": ("CTR", [(f"Task {t}", str(t), "distractors") for t in (1, 2, 3)], ("sgnav",)),
        "exp4": ("SR", [(f"Layout {x}", "1", f"layout{x}") for x in "ABCD"], tables.BASELINES),
        "exp5": ("SR", [(f"Task {t}", str(t), "layoutA") for t in (1, 3)], tables.VARIANT_IDS),
    }
    for name, (metric, groups, methods) in bars.items():
        if name in rows:
            plots.rate_bars(
                rows[name],
                tables.with_layout_a(paper) if name == "exp4" else paper,
                name,
                metric,
                groups,
                methods,
                plot_dir / f"{name}_{metric.lower()}.png",
                EXPERIMENTS[name].title,
            )
    if "exp2" in rows:
        plots.instruction_bars(rows["exp2"], paper, plot_dir / "exp2_instructions.png")
    for name, by in (("exp1", "task"), ("exp4", "layout")):
        if name in per_experiment:
            _trajectory_figure(name, by, per_experiment[name], store, plot_dir / f"{name}_trajectories.png")
    if config.gallery:
        jobs = [j for name in ("exp1", "exp3", "exp4") for j in per_experiment.get(name, [])]
        cells = {j.folder: j.cell for j in jobs}
        records = [store.read(j.folder, j.seed, j.index) for j in jobs if j.cell.method == "sgnav"]
        items = gallery.build(records, runner, cells, config.out / GALLERY_DIR)
        _write_json(
            config.out / GALLERY_DIR / "gallery.json",
            [
                {
                    "outcome": i.outcome,
                    "file": i.path.name,
                    "episode": i.record_key,
                    "description": i.description,
                    "step": i.step,
                    "replay_matches": i.replay_matches,
                }
                for i in items
            ],
        )


def _trajectory_figure(name: str, by: str, jobs: Sequence[Job], store: EpisodeStore, path: Path) -> None:
    from sgnav.evaluation import plots
    from sim_service.world import build_scene

    seed = min(j.seed for j in jobs)
    panels: dict[tuple[int, str], list[EpisodeRecord]] = {}
    for job in jobs:
        if job.seed == seed and job.index < TRAJECTORIES_PER_METHOD:
            panels.setdefault((job.cell.task, job.cell.layout), []).append(
                store.read(job.folder, job.seed, job.index)
            )
    drawn = []
    for (task, layout), records in sorted(panels.items()):
        first = records[0]
        scene = build_scene(task, layout, first.distractors, first.episode_seed)
        label = f"Task {task}" if by == "task" else f"Layout {layout}"
        drawn.append((f"{label}: '{first.description}'", scene, records))
    if drawn:
        plots.trajectories(drawn, path, f"{EXPERIMENTS[name].title}: episode 0 of seed {seed}")


# --------------------------------------------------------------------------- markdown
def _command_lines(meta: dict[str, Any]) -> list[str]:
    invocations = run_invocations(meta) or [{"command": "sgnav eval", "commit": meta.get("commit")}]
    if len(invocations) == 1:
        return [f"- command: `{invocations[0]['command']}`", f"- commit: `{meta.get('commit', 'unknown')}`"]
    lines = ["- commands, in order (each `--resume` adds the episodes its store lacks):"]
    for entry in invocations:
        facts = [f"at commit `{entry['commit']}`" if entry.get("commit") else "commit not recorded"]
        if entry.get("new_episodes") is not None:
            facts.append(f"{entry['new_episodes']} new episodes")
        lines.append(f"  1. `{entry['command']}` ({', '.join(facts)})")
    return lines


def render_markdown(
    rows: dict[str, list[Row]], meta: dict[str, Any], image_prefix: str, figures: set[str]
) -> str:
    """The whole results page: run facts, definitions, each experiment's table and figures."""
    paper = paper_data.load()
    config = meta.get("config", {})
    lines = ["# Results", ""]
    lines += [
        "Generated by `sgnav eval` from the CSVs of one run (tables by `sgnav/evaluation/tables.py`); every",
        "metric column shows this project's value and, beside it, the paper's.",
        "",
        *_command_lines(meta),
        f"- episodes per seed and setting: {config.get('episodes')}; policy seeds: "
        f"{', '.join(map(str, config.get('seeds', [])))}; grounding backend: {config.get('backend')}",
        f"- wall time: {meta.get('wall_time_s', 0.0) / 60:.1f} min; finished {meta.get('finished', '')}",
    ]
    if meta.get("reduced"):
        lines.append(f"- **reduced run**: {meta['reduced']}")
    timed, seconds = meta.get("episodes_timed", 0), meta.get("episode_seconds", 0.0)
    if timed and meta.get("full_protocol_episodes"):
        pace = seconds / timed
        full = meta["full_protocol_episodes"]
        lines.append(
            f"- pace: {pace:.2f} s wall per episode with {config.get('workers')} worker(s) "
            f"({meta.get('episodes')} distinct episodes in this run); the full protocol (Exp 1-5, 100 "
            f"episodes, 3 seeds) has {full} distinct episodes: about {full * pace / 3600:.1f} h at this pace"
        )
    lines += ["", DEFINITIONS]
    for name in [*EXPERIMENTS, "runtime"]:
        if name not in rows:
            continue
        title = EXPERIMENTS[name].title if name in EXPERIMENTS else "Runtime (Table 3)"
        lines += [f"## {title}", "", tables.BUILDERS[name](rows[name], paper), ""]
        if name == "exp4":
            lines += [
                "Layout A rows: the paper's Table 11 has none; their paper column is Table 8 (Task 1).",
                "",
            ]
        if name == "runtime":
            lines += [
                f"Backend `{config.get('backend')}`, {config.get('runtime_frames')} refresh frames each of "
                "Tasks 1 and 3, wall-clock on this machine; the paper's figures are GroundingDINO + CLIP "
                "on an RTX 4080 laptop GPU.",
                "",
            ]
        for figure in sorted(f for f in figures if f.startswith(f"{PLOTS_DIR}/{name}_")):
            lines += [f"![{figure}]({image_prefix}{figure})", ""]
    gallery = sorted(f for f in figures if f.startswith(f"{GALLERY_DIR}/"))
    if gallery:
        lines += [
            "## Grounding gallery",
            "",
            "One SGNav episode per outcome, replayed: green box = grounded instructed target, red = "
            "grounded something else, thin white = the target's ground-truth box.",
            "",
        ]
        for figure in gallery:
            lines += [f"**{Path(figure).stem}**", "", f"![{figure}]({image_prefix}{figure})", ""]
    return "\n".join(lines).rstrip() + "\n"


def _figure_files(out: Path) -> set[str]:
    found = set()
    for folder in (PLOTS_DIR, GALLERY_DIR):
        found |= {f"{folder}/{p.name}" for p in (out / folder).glob("*.png") if not p.name.startswith(".")}
    return found


def _write_text(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def _write_json(path: Path, data: Any) -> None:
    _write_text(path, json.dumps(data, indent=2))


def read_rows(out: Path) -> dict[str, list[Row]]:
    """The rows of every results CSV in ``out``."""
    return {
        name: read_csv(out / f"{name}.csv")
        for name in [*EXPERIMENTS, "runtime"]
        if (out / f"{name}.csv").is_file()
    }


def write_outputs(
    config: EvalConfig,
    result: RunResult,
    store: EpisodeStore,
    per_experiment: dict[str, list[Job]],
    runner: Any,
) -> Path:
    """Figures (if enabled), gallery and ``out/results.md``; returns the Markdown path."""
    if config.plots:
        _figures(config, result, store, per_experiment, runner)
    path = config.out / "results.md"
    _write_text(
        path, render_markdown(read_rows(config.out), read_meta(config.out), "", _figure_files(config.out))
    )
    return path


def publish(out: Path, docs_dir: Path) -> Path:
    """Regenerate ``docs_dir/results.md`` from ``out`` and copy its figures to ``docs_dir/images/results``."""
    rows = read_rows(out)
    if not rows:
        from services.errors import ConfigError

        raise ConfigError(f"{out} holds no results CSV: run `sgnav eval --out {out}` first")
    figures = _figure_files(out)
    image_root = docs_dir / "images" / "results"
    for figure in figures:
        target = image_root / figure
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / figure, target)
    path = docs_dir / "results.md"
    _write_text(path, render_markdown(rows, read_meta(out), "images/results/", figures))
    return path


def cells_of(per_experiment: dict[str, list[Job]]) -> dict[str, Cell]:
    return {j.folder: j.cell for jobs in per_experiment.values() for j in jobs}
