"""Everything a finished run writes besides its CSVs: compressed records, figures, gallery, ``results.md``.

A finished run writes its per-episode records compressed (``records/<cell folder>.jsonl.xz``, one
file per cell and policy seed) and the shipped checkpoints' budgets and selection
(``checkpoints.json``) beside ``run.json``. :func:`report_from` (``sgnav eval report --from DIR``)
rebuilds every experiment's rows (the CSVs), the plots and ``results.md`` from those records alone,
with the same code the runner tabulates with, so a committed run can be re-derived and audited.
``results.md`` is generated from the CSVs and the run's ``run.json`` / ``checkpoints.json`` only;
:func:`publish` writes it to ``docs/results.md`` (``paper`` protocol) or
``docs/results-randomised.md`` with the figures under ``docs/images/results[-randomised]/``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.errors import ConfigError
from services.files import atomic_write_text
from sgnav.evaluation import paper as paper_data
from sgnav.evaluation import tables
from sgnav.evaluation.endings import ENDINGS_ID, ending_rows
from sgnav.evaluation.episode_loop import DEFAULT_POLICY_FACTORY
from sgnav.evaluation.episodes import (
    RECORDS_DIR,
    RECORDS_SUFFIX,
    EpisodeRecord,
    read_records,
    record_file_stem,
    record_files,
    write_records,
)
from sgnav.evaluation.experiments import BREAKDOWN_EXPERIMENTS, EXPERIMENTS, SCRIPTED_METHODS, Cell
from sgnav.evaluation.groundings import GROUNDINGS_ID, grounding_rows
from sgnav.evaluation.metrics import VISIBLE_MIN_FRACTION, VISIBLE_MIN_SIDE_PX
from sgnav.evaluation.results import Row, experiment_rows, read_csv, write_csv
from sgnav.evaluation.routes import BLOCKED_SHARE, ROUTES_ID, route_rows
from sgnav.evaluation.run_meta import read_meta, run_invocations

if TYPE_CHECKING:
    from sgnav.evaluation.config import EvalConfig, Job, RunResult
    from sgnav.evaluation.episodes import EpisodeStore

#: A cell's records for one policy seed, in episode order.
EpisodesOf = Callable[[Cell, int], list[EpisodeRecord]]

PLOTS_DIR = "plots"
GALLERY_DIR = "gallery"
#: The shipped checkpoints' budgets and selection as the run used them (from their manifest).
CHECKPOINTS_FILE = "checkpoints.json"
#: What ``checkpoints.json`` keeps of each manifest entry.
MANIFEST_FIELDS = ("protocol", "preset", "budget", "timesteps", "episodes", "selection", "commit", "date")
#: Episodes drawn per method in each trajectory panel.
TRAJECTORIES_PER_METHOD = 1
#: The results page (in the docs folder) and its image folder, per protocol.
RESULTS_PAGES: dict[str, str] = {"paper": "results.md", "randomised": "results-randomised.md"}

DEFINITIONS = f"""\
Metric definitions follow paper section 4.3 and are decided by the ground truth, never by what the
grounder did (`sgnav/evaluation/metrics.py`, each with unit tests on hand-made logs):

- A grounded box *corresponds* to an object when its IoU with the object's true box is at least 0.5
  (the instructed target is preferred when two objects qualify).
- STA pools the counted refreshes of all episodes of a seed; which refreshes are counted follows
  from the target's ground truth alone. *Visible* (a true box with at least
  {VISIBLE_MIN_FRACTION:.0%} of the target unoccluded and both sides at least
  {VISIBLE_MIN_SIDE_PX:g} px in the 320x240 grounding frame): counted, correct iff the grounded box has
  IoU >= 0.5 with the target's true box. *Out of view* (no pixel of the target in the frame):
  counted, correct iff nothing is grounded. *Marginal* (some pixels, below either threshold): not
  counted, whatever was grounded.
- GA: per episode, whether its first visible refresh is correct; episodes without one are not counted.
- WTR (the paper's): episodes in which a wrong target is selected (some refresh grounds another scene
  object) or reached (the episode ends in another candidate's stand-off region); WTR sel. and WTR
  reached are the two parts. CTR: episodes that reach or ground the target with no wrong target
  selected or reached (CTR + WTR <= 100).
- DRR pools distractors over episodes; a distractor is rejected iff no refresh of its episode grounds
  it and it is not reached. Exp 3: the three Exp-3 distractors and the other task targets (per type:
  one type). Exp 5: the other task targets and the instructed target's look-alikes in the scene
  (objects of its colour or of its kind: a navigation mark for a mark, a vessel for a vessel).
- SR, ColR: outcome shares. CT (simulated seconds) and PE (L_ref / L) average successful episodes;
  N/A without a success.
- Methods without the grounder ground nothing: their WTR is WTR reached, CTR is SR, and a distractor
  is rejected iff not reached. STA, GA and WTR sel. are N/A for them, as in the paper's tables.
- Blind baselines: `tape` replays, open-loop, the best fixed action sequence of the task and layout
  (recorded by a ground-truth pursuit controller on the nominal `paper` scene, seed 7,000,000, the
  best of 4 candidates on 8 further `paper` episodes); `random` draws uniform actions (seeded per
  episode). Neither observes anything (`sgnav/evaluation/scripted.py`).
- mean ± std: sample standard deviation over policy seeds; `n` in the CSVs is the pooled
  denominator (episodes, refresh steps, distractors or successes) over all seeds.
"""

ROUTES_TEXT = """\
A scene's straight route is *blocked* when the line from the start to the instructed target's
centre crosses another candidate's stand-off region (`sim_service.paths.direct_route_blockers`,
decided by the scene rebuilt from the record's seed, never by what the method did): entering that
region ends the episode as wrong target, so the scene asks for a detour. Each split's shares are
of its own episodes; `routes.csv` has them with the timeouts and the pooled counts."""

ENDINGS_TEXT = """\
Every Exp-1 and held-out Exp-4 episode that did not succeed, pooled over policy seeds, by how the
simulator ended it: the object collided with, the other candidate whose stand-off region was
entered (wrong target), leaving the water, or the step limit (in brackets: the timeouts in which no
refresh frame held a pixel of the target). `endings.csv` has every object."""

GROUNDINGS_TEXT = """\
Every SGNav refresh, pooled over policy seeds, by the instructed target's visibility in that frame
(its ground truth, as STA classes it) and what was grounded: the target (IoU >= 0.5), another scene
object, a box that is no object, or nothing. With the target out of view only "nothing" is right.
The last column names the objects grounded instead of the target. `groundings.csv` has every count."""

ROUTES_CLEAR_TEXT = (
    "No Exp-1 or Exp-4 scene of this run has its straight route blocked by another candidate's "
    "stand-off region (`sim_service.paths.direct_route_blockers`), so no split is shown."
)

PROTOCOLS_TEXT = """\
Protocols (`--protocol`, `sim_service/world.py`, `sim_service/randomised.py`):

- `paper`: the paper's scenes (Tables 6 and 7 placements): start jitter 1 m and 4 deg, object jitter
  0.5 m, fixed traffic routes, no wind or current. Nearly every episode is the same scene, so a
  memorised route passes it (see the `tape` rows).
- `randomised` (this project's benchmark, `sim_service/data/randomised.yaml`): every episode, from its
  seed, places the three task targets, their look-alikes, the clutter and the Exp-3 distractors at
  random feasible spots in the layout's water (minimum spacing; distractors may stand on the
  approach), draws the start anywhere in a start region with a heading within +-90 deg of the
  basin's axis, sends the traffic vessels on random lanes and speeds, and turns current
  (0.05-0.25 m/s) and wind (2-8 m/s) on. Each episode is checked feasible (a reference path to the
  target's stand-off region exists and the target is in view from it), else redrawn from the seed.
  Layout structures and fixed objects (channel gates, moored ships) stay the layout's own.

Seeds (`sim_service/seeds.py`, disjoint ranges): evaluation episodes are `1,000,000 + 10,000 *
policy seed + episode index` for every method; training's quick evaluation (the only validation
used to select a shipped checkpoint) uses 5,000,000+, the tapes 7,000,000+, and everything trained
(PPO episodes, the lite crop model's renders) draws from 100,000,000+ only. The lite crop model
trains on Layout A alone (`paper` and `randomised` scenes); Layouts B-D are held out.
"""


def _checkpoint_lines(checkpoints: list[dict[str, Any]]) -> list[str]:
    """The evaluated checkpoints' budgets and selection, as recorded in their manifest, and whether
    every method had the same budget (read from the entries, not assumed)."""
    shipped = [entry for entry in checkpoints if entry.get("timesteps") is not None]
    if not shipped:
        return []
    protocols = sorted({str(entry.get("protocol") or "paper") for entry in shipped})
    manifests = ", ".join(f"`control_client/checkpoints/{protocol}/manifest.json`" for protocol in protocols)
    budgets = {json.dumps(entry.get("budget"), sort_keys=True) for entry in shipped}
    if len(budgets) == 1 and shipped[0].get("budget"):
        given = {k: v for k, v in shipped[0]["budget"].items() if v is not None}
        budget_text = (
            "Every method and seed had the same budget, "
            + " and ".join(f"{value:,} {unit}" for unit, value in given.items())
            + f" (preset `{shipped[0].get('preset')}`), and the same PPO settings; a run stops at the end "
            "of the rollout that spends it, so the figures below are a little larger."
        )
    else:
        budget_text = (
            "Their budgets are **not** equal across methods (some entries record none: they were trained "
            "before the equal-episode presets of `training/ppo/config.py`)."
        )
    selections = {str(entry.get("selection")) for entry in shipped}
    selection_text = (
        "Selection: none, each checkpoint is the final one of its run (`SELECTION_RULE`)."
        if all(text.startswith("final checkpoint") for text in selections)
        else "Selection: each checkpoint is the final one of its run except where its selection entry "
        "says otherwise."
    )
    lines = [
        f"Checkpoints evaluated ({manifests}; the blind baselines have none), trained on "
        f"{' and '.join(f'`{p}`' for p in protocols)} scenes of Layout A. {budget_text} {selection_text}",
        "",
        "| method | seed | preset | steps | episodes | trained at | selection |",
        "|---|---|---|---|---|---|---|",
    ]
    for entry in shipped:
        lines.append(
            f"| {entry.get('method')} | {entry.get('seed')} | {entry.get('preset')} | "
            f"{int(entry.get('timesteps') or 0):,} | {int(entry.get('episodes') or 0):,} | "
            f"`{str(entry.get('commit') or '')[:12]}` | {entry.get('selection', '')} |"
        )
    return [*lines, ""]


# --------------------------------------------------------------------------- records
def store_episodes(per_experiment: dict[str, list[Job]], store: EpisodeStore) -> EpisodesOf:
    """``episodes(cell, seed)`` read from a run's store through its jobs (whose cells carry no
    table placement: experiments that share episodes share them)."""
    from dataclasses import replace

    by_cell: dict[tuple[Cell, int], tuple[str, list[int]]] = {}
    for jobs in per_experiment.values():
        for job in jobs:
            folder, indices = by_cell.setdefault((job.cell, job.seed), (job.folder, []))
            if job.index not in indices:
                indices.append(job.index)

    def episodes(cell: Cell, seed: int) -> list[EpisodeRecord]:
        folder, indices = by_cell[(replace(cell, experiment="", setting=""), seed)]
        return store.read_many(folder, seed, sorted(indices))

    return episodes


def export_records(out: Path, per_experiment: dict[str, list[Job]], store: EpisodeStore) -> Path:
    """Write the run's records compressed, one ``records/<folder>.jsonl.xz`` per cell and seed; files
    of other cells left from an earlier run in ``out`` are removed (the folder is this run's)."""
    folders: dict[str, tuple[int, set[int]]] = {}
    for jobs in per_experiment.values():
        for job in jobs:
            folders.setdefault(job.folder, (job.seed, set()))[1].add(job.index)
    root = out / RECORDS_DIR
    root.mkdir(parents=True, exist_ok=True)
    for stale in record_files(root):  # other cells' files, and this run's in an older format
        if record_file_stem(stale) not in folders or not stale.name.endswith(RECORDS_SUFFIX):
            stale.unlink()
    for folder, (seed, indices) in sorted(folders.items()):
        write_records(root / f"{folder}{RECORDS_SUFFIX}", store.read_many(folder, seed, sorted(indices)))
    return root


def record_episodes(records: Sequence[EpisodeRecord]) -> tuple[EpisodesOf, tuple[int, ...], str]:
    """``episodes(cell, seed)`` over loaded records, the policy seeds they hold and their protocol.

    Raises:
        ConfigError: records of two protocols, or two records of one episode.
    """
    protocols = sorted({r.protocol for r in records})
    if len(protocols) != 1:
        raise ConfigError(f"the records mix protocols {protocols}: one run folder holds one protocol")
    index: dict[tuple, dict[int, EpisodeRecord]] = {}
    for record in records:
        key = (
            record.method,
            record.variant,
            record.task,
            record.layout,
            record.distractors,
            record.instruction_type,
            record.policy_seed,
        )
        episodes_of_cell = index.setdefault(key, {})
        if record.episode_index in episodes_of_cell:
            raise ConfigError(f"two records of episode {record.key}: one run folder holds one run")
        episodes_of_cell[record.episode_index] = record

    def episodes(cell: Cell, seed: int) -> list[EpisodeRecord]:
        key = (cell.method, cell.variant, cell.task, cell.layout, cell.distractors, cell.instruction_type)
        found = index.get((*key, seed), {})
        return [found[i] for i in sorted(found)]

    seeds = tuple(sorted({r.policy_seed for r in records}))
    return episodes, seeds, protocols[0]


def experiment_rows_from(
    episodes: EpisodesOf, seeds: Sequence[int], only: Sequence[str] | None = None
) -> dict[str, list[Row]]:
    """Rows of every experiment whose cells all have records for every seed (or of ``only``)."""
    rows: dict[str, list[Row]] = {}
    for name, experiment in EXPERIMENTS.items():
        if only is not None and name not in only:
            continue
        complete = all(episodes(cell, seed) for cell in experiment.cells for seed in seeds)
        if not complete:
            if only is not None:
                raise ConfigError(f"the records lack episodes of {name}: it cannot be re-derived")
            continue
        rows[name] = experiment_rows(experiment, episodes, seeds)
    return rows


#: The breakdowns of Exp 1 and 4 a run writes beside its experiment CSVs (``<id>.csv``).
BREAKDOWNS: dict[str, Callable[[EpisodesOf, Sequence[int]], list[Row]]] = {
    ROUTES_ID: route_rows,
    ENDINGS_ID: ending_rows,
    GROUNDINGS_ID: grounding_rows,
}


def write_breakdowns(
    out: Path, rows: dict[str, list[Row]], episodes: EpisodesOf, seeds: Sequence[int]
) -> dict[str, list[Row]]:
    """``out/routes.csv`` (blocked and clear straight routes), ``out/endings.csv`` (how failed
    episodes end) and ``out/groundings.csv`` (what SGNav grounded instead of its target) when the run
    has Exp 1, 3 and 4; stale ones are removed otherwise."""
    written: dict[str, list[Row]] = {}
    complete = all(name in rows for name in (*BREAKDOWN_EXPERIMENTS, "exp3"))
    for name, build in BREAKDOWNS.items():
        path = out / f"{name}.csv"
        if complete:
            written[name] = build(episodes, seeds)
            write_csv(path, written[name])
        else:
            path.unlink(missing_ok=True)
    return written


def write_checkpoints(out: Path, per_experiment: dict[str, list[Job]], runner: Any) -> Path:
    """``out/checkpoints.json``: the budget and selection of each checkpoint the run evaluated, from
    the shipped manifest (the entry whose file has the sha256 the run used), so the report states
    them as they were even after a retraining."""
    used = sorted({(j.cell.method, j.seed) for jobs in per_experiment.values() for j in jobs})
    manifest: list[dict[str, Any]] = []
    checkpoint_dir = getattr(runner, "checkpoint_dir", None)
    from control_client.policies import checkpoint_path

    folder = checkpoint_path("sgnav", 0, checkpoint_dir).parent
    if (folder / "manifest.json").is_file():
        manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8")).get("checkpoints", [])
    entries = []
    shipped = getattr(runner, "policy_factory", None) == DEFAULT_POLICY_FACTORY
    for method, seed in used:
        if method in SCRIPTED_METHODS:
            continue
        entry = next((e for e in manifest if e.get("method") == method and e.get("seed") == seed), {})
        if not shipped:  # another policy factory: the manifest does not describe its policies
            entry = {}
        entries.append(
            {
                "method": method,
                "seed": seed,
                "label": runner.checkpoint_label(method, seed),
                **{k: entry.get(k) for k in MANIFEST_FIELDS},
            }
        )
    path = out / CHECKPOINTS_FILE
    _write_json(path, entries)
    return path


def read_checkpoints(out: Path) -> list[dict[str, Any]]:
    path = out / CHECKPOINTS_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else []


# --------------------------------------------------------------------------- figures
def _plots(rows: dict[str, list[Row]], episodes: EpisodesOf, seeds: Sequence[int], out: Path) -> None:
    """The bar charts from ``rows`` and the trajectory panels from the records."""
    from sgnav.evaluation import plots

    paper = paper_data.load()
    plot_dir = out / PLOTS_DIR
    bars = {
        "exp1": ("SR", [(f"Task {t}", str(t), "layoutA") for t in (1, 2, 3)], tables.BASELINES),
        "exp3": ("CTR", [(f"Task {t}", str(t), "distractors") for t in (1, 2, 3)], tables.EXP3_METHOD_IDS),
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
        if name in rows:
            _trajectory_figure(name, by, episodes, min(seeds), plot_dir / f"{name}_trajectories.png")


def _gallery(
    config: EvalConfig, per_experiment: dict[str, list[Job]], store: EpisodeStore, runner: Any
) -> None:
    from sgnav.evaluation import gallery

    jobs = [j for name in ("exp1", "exp3", "exp4") for j in per_experiment.get(name, [])]
    cells = {j.folder: j.cell for j in jobs}
    records = [store.read(j.folder, j.seed, j.index) for j in jobs if j.cell.method == "sgnav"]
    items = gallery.build(records, runner, cells, config.out / GALLERY_DIR, record=config.record_gallery)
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


def _trajectory_figure(name: str, by: str, episodes: EpisodesOf, seed: int, path: Path) -> None:
    """Episode 0 of ``seed`` of every method, one panel per (task, layout), over its scene (rebuilt
    from the record's task, layout, distractors, seed and protocol)."""
    from sgnav.evaluation import plots
    from sim_service.world import build_scene

    panels: dict[tuple[int, str], list[EpisodeRecord]] = {}
    for cell in EXPERIMENTS[name].cells:
        for record in episodes(cell, seed)[:TRAJECTORIES_PER_METHOD]:
            panels.setdefault((cell.task, cell.layout), []).append(record)
    drawn = []
    for (task, layout), records in sorted(panels.items()):
        first = records[0]
        scene = build_scene(task, layout, first.distractors, first.episode_seed, protocol=first.protocol)
        label = f"Task {task}" if by == "task" else f"Layout {layout}"
        drawn.append((f"{label}: '{first.description}'", scene, records))
    if drawn:
        plots.trajectories(
            drawn, path, f"{EXPERIMENTS[name].title}: episode 0 of seed {seed} ({drawn[0][2][0].protocol})"
        )


# --------------------------------------------------------------------------- markdown
def _clean(commit: str | None) -> str:
    """What the commit label says about the checkout (``run_meta.commit_label`` names changes)."""
    if not commit or commit == "unknown" or "uncommitted" in commit:
        return ""
    return " (a clean checkout: no uncommitted changes)"


def _command_lines(meta: dict[str, Any]) -> list[str]:
    invocations = run_invocations(meta) or [{"command": "sgnav eval", "commit": meta.get("commit")}]
    if len(invocations) == 1:
        commit = meta.get("commit", "unknown")
        return [f"- command: `{invocations[0]['command']}`", f"- commit: `{commit}`{_clean(commit)}"]
    lines = ["- commands, in order (each `--resume` adds the episodes its store lacks):"]
    for entry in invocations:
        commit = entry.get("commit")
        facts = [f"at commit `{commit}`{_clean(commit)}" if commit else "commit not recorded"]
        if entry.get("new_episodes") is not None:
            facts.append(f"{entry['new_episodes']} new episodes")
        if entry.get("note"):  # what happened to it, added by hand to run.json (e.g. killed)
            facts.append(str(entry["note"]))
        lines.append(f"  1. `{entry['command']}` ({', '.join(facts)})")
    return lines


#: Title, introduction and table of each breakdown section but the routes' (:func:`_route_section`).
BREAKDOWN_SECTIONS: dict[str, tuple[str, str, Callable[[Sequence[Row]], str]]] = {
    ENDINGS_ID: ("How the failed episodes end (Experiments 1 and 4)", ENDINGS_TEXT, tables.endings),
    GROUNDINGS_ID: (
        "What SGNav grounded instead of its target (Experiments 1, 3 and 4)",
        GROUNDINGS_TEXT,
        tables.groundings,
    ),
}


def _route_section(rows: list[Row]) -> list[str]:
    """Exp 1 and 4 split by whether the straight route to the target crosses another candidate's
    stand-off region; one sentence when no scene's does."""
    lines = ["## Straight routes blocked by another candidate (Experiments 1 and 4)", ""]
    if not any(r.metric == BLOCKED_SHARE and r.mean > 0 for r in rows):
        return [*lines, ROUTES_CLEAR_TEXT, ""]
    return [*lines, ROUTES_TEXT, "", tables.routes(rows), ""]


def render_markdown(
    rows: dict[str, list[Row]],
    meta: dict[str, Any],
    image_prefix: str,
    figures: set[str],
    checkpoints: list[dict[str, Any]] | None = None,
) -> str:
    """The whole results page: run facts, protocols, checkpoints, definitions, each experiment's
    table and figures."""
    paper = paper_data.load()
    config = meta.get("config", {})
    protocol = config.get("protocol", "paper")
    seeds = config.get("seeds", [])
    lines = [f"# Results: the `{protocol}` protocol", ""]
    lines += [
        "Generated by `sgnav eval` from the per-episode records of one run (tables by",
        "`sgnav/evaluation/tables.py`); every metric column the paper reports shows this project's value",
        "and, beside it, the paper's. `sgnav eval report --from DIR` regenerates these tables and plots",
        "from the run's compressed records alone.",
        "",
        f"- protocol: `{protocol}`",
        *_command_lines(meta),
        f"- episodes per seed and setting: {config.get('episodes')} x {len(seeds)} policy seeds "
        f"({', '.join(map(str, seeds))}) = {int(config.get('episodes') or 0) * len(seeds)} episodes a cell; "
        f"grounding backend: {config.get('backend')}",
        f"- wall time: {meta.get('wall_time_s', 0.0) / 60:.1f} min; finished {meta.get('finished', '')}",
    ]
    if meta.get("reduced"):
        lines.append(
            f"- **reduced run**: {meta['reduced']}; these figures are not the full protocol's (100 "
            "episodes a cell, every experiment and the runtime table)"
        )
    timed, seconds = meta.get("episodes_timed", 0), meta.get("episode_seconds", 0.0)
    if timed and meta.get("full_protocol_episodes"):
        pace = seconds / timed
        full = meta["full_protocol_episodes"]
        lines.append(
            f"- pace: {pace:.2f} s wall per episode with {config.get('workers')} worker(s) "
            f"({meta.get('episodes')} distinct episodes in this run); the full protocol (Exp 1-5, 100 "
            f"episodes, 3 seeds) has {full} distinct episodes: about {full * pace / 3600:.1f} h at this pace"
        )
    notes = [f"- {note}" for note in meta.get("notes", [])]  # added by hand to run.json
    if notes:
        lines += ["", "Notes on this run:", "", *notes]
    lines += ["", PROTOCOLS_TEXT, *_checkpoint_lines(checkpoints or []), DEFINITIONS]
    sections = [*EXPERIMENTS, "runtime"]
    sections[sections.index("exp4") + 1 : sections.index("exp4") + 1] = list(BREAKDOWNS)
    for name in sections:
        if name not in rows:
            continue
        if name == ROUTES_ID:
            lines += _route_section(rows[name])
            continue
        if name in BREAKDOWN_SECTIONS:
            title, text, build = BREAKDOWN_SECTIONS[name]
            lines += [f"## {title}", "", text, "", build(rows[name]), ""]
            continue
        title = EXPERIMENTS[name].title if name in EXPERIMENTS else "Runtime (Table 3)"
        lines += [f"## {title}", "", tables.BUILDERS[name](rows[name], paper), ""]
        if name == "exp3":
            lines += [
                "The paper's Table 9 has SGNav only; the blind baselines show what reaching alone scores.",
                "",
            ]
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
        for name in [*EXPERIMENTS, *BREAKDOWNS, "runtime"]
        if (out / f"{name}.csv").is_file()
    }


def write_outputs(
    config: EvalConfig,
    result: RunResult,
    store: EpisodeStore,
    per_experiment: dict[str, list[Job]],
    runner: Any,
) -> Path:
    """Compressed records, ``checkpoints.json``, figures (if enabled), gallery and ``out/results.md``;
    returns the Markdown path."""
    export_records(config.out, per_experiment, store)
    write_checkpoints(config.out, per_experiment, runner)
    episodes = store_episodes(per_experiment, store)
    write_breakdowns(config.out, result.rows, episodes, config.seeds)
    if config.plots:
        _plots(result.rows, episodes, config.seeds, config.out)
        if config.gallery:
            _gallery(config, per_experiment, store, runner)
    return _write_markdown(config.out)


def _write_markdown(out: Path) -> Path:
    path = out / "results.md"
    _write_text(
        path,
        render_markdown(read_rows(out), read_meta(out), "", _figure_files(out), read_checkpoints(out)),
    )
    return path


def report_from(source: Path, out: Path | None = None, plots: bool = True) -> dict[str, list[Row]]:
    """Re-derive a run from its records alone: every experiment's rows (CSVs), the plots and
    ``results.md`` into ``out`` (default: ``source``). ``run.json`` and ``checkpoints.json`` of the
    source only name the run; the runtime table (a timing, not an episode metric) and the gallery
    (replayed frames) are carried over when the source has them.

    Returns:
        The rows per experiment (runtime included when carried over).
    """
    source = Path(source)
    out = Path(out) if out is not None else source
    records = read_records(source)
    episodes, seeds, protocol = record_episodes(records)
    meta = read_meta(source)
    planned = meta.get("config", {})
    if planned.get("seeds") and tuple(planned["seeds"]) != seeds:
        raise ConfigError(
            f"{source}: run.json names seeds {planned['seeds']}, the records hold {list(seeds)}"
        )
    if planned.get("protocol", protocol) != protocol:
        raise ConfigError(f"{source}: run.json names protocol {planned['protocol']}, the records {protocol}")
    only = [e for e in planned.get("experiments", []) if e in EXPERIMENTS] or None
    rows = experiment_rows_from(episodes, seeds, only)
    if not rows:
        raise ConfigError(f"{source}: its records complete no experiment")
    out.mkdir(parents=True, exist_ok=True)
    for name, experiment_rows_ in rows.items():
        write_csv(out / f"{name}.csv", experiment_rows_)
    rows.update(write_breakdowns(out, rows, episodes, seeds))
    if out != source:
        for name in ("run.json", CHECKPOINTS_FILE, "runtime.csv"):
            if (source / name).is_file():
                shutil.copyfile(source / name, out / name)
        if (source / GALLERY_DIR).is_dir():
            shutil.copytree(source / GALLERY_DIR, out / GALLERY_DIR, dirs_exist_ok=True)
    if (out / "runtime.csv").is_file():
        rows["runtime"] = read_csv(out / "runtime.csv")
    if not meta:  # records without run.json: name what the records say
        _write_json(out / "run.json", {"config": {"protocol": protocol, "seeds": list(seeds)}})
    if plots:
        _plots(rows, episodes, seeds, out)
    _write_markdown(out)
    return rows


def results_page(out: Path) -> str:
    """The docs page name of the run in ``out`` (by its protocol)."""
    protocol = read_meta(out).get("config", {}).get("protocol", "paper")
    return RESULTS_PAGES.get(protocol, f"results-{protocol}.md")


def publish(out: Path, docs_dir: Path) -> Path:
    """Regenerate ``docs_dir/results.md`` (``paper``) or ``docs_dir/results-randomised.md`` from
    ``out`` and copy its figures to ``docs_dir/images/<page name>/``."""
    rows = read_rows(out)
    if not rows:
        raise ConfigError(f"{out} holds no results CSV: run `sgnav eval --out {out}` first")
    page = results_page(out)
    folder = page.removesuffix(".md")
    figures = _figure_files(out)
    image_root = docs_dir / "images" / folder
    for figure in figures:
        target = image_root / figure
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / figure, target)
    path = docs_dir / page
    _write_text(
        path, render_markdown(rows, read_meta(out), f"images/{folder}/", figures, read_checkpoints(out))
    )
    return path


def cells_of(per_experiment: dict[str, list[Job]]) -> dict[str, Cell]:
    return {j.folder: j.cell for jobs in per_experiment.values() for j in jobs}
