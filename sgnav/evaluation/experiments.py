"""The paper's five experiments (sections 4.4-4.8) as evaluation cells.

A :class:`Cell` is one (method, grounding variant, task, layout, distractor set, instruction) setting
whose episodes are run for every policy seed; an :class:`Experiment` lists its cells and the metrics
its table reports. Cells that define the same episodes (e.g. Exp-1 SGNav on Task 1 and Exp-5 full
SGNav on Task 1) share one episode store entry, so ``--experiment all`` runs them once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from services.errors import ConfigError
from sim_service.seeds import MAX_EVALUATION_POLICY_SEED

#: Experiment ids as in paper_results.csv.
EXPERIMENT_IDS: tuple[str, ...] = ("exp1", "exp2", "exp3", "exp4", "exp5")
#: Blind scripted baselines (``sgnav.evaluation.scripted``): ``tape`` replays the best fixed action
#: sequence of the task and layout's nominal ``paper`` scene, ``random`` draws uniform actions. They
#: show whether a benchmark can be passed without looking: neither observes anything.
SCRIPTED_METHODS: tuple[str, ...] = ("tape", "random")
#: Control methods (``control_client.methods.METHODS``) in the paper's table order.
PPO_METHODS: tuple[str, ...] = ("vision_only", "no_target", "oracle", "sgnav")
#: Methods of the Exp-1 and Exp-4 tables: the blind baselines, then the paper's four.
TABLE_METHODS: tuple[str, ...] = (*SCRIPTED_METHODS, *PPO_METHODS)
#: Methods of the Exp-3 table: the blind baselines and SGNav (the paper has SGNav only).
EXP3_METHODS: tuple[str, ...] = (*SCRIPTED_METHODS, "sgnav")
#: Grounding variants of Exp 5 -> ``GroundingConfig`` overrides.
VARIANTS: dict[str, dict[str, bool]] = {
    "full": {},
    "no_filtering": {"filtering": False},
    "no_semantic_consistency": {"semantic_verification": False},
}
#: Instruction types of paper Table 5, in its order.
INSTRUCTION_TYPES: tuple[str, ...] = ("seen", "synonym", "attribute", "context", "long")
#: Method ids of the output (paper_results.csv naming).
PAPER_METHOD_IDS: dict[str, str] = {
    "tape": "tape",
    "random": "random",
    "sgnav": "sgnav",
    "oracle": "oracle_ppo",
    "no_target": "no_target_ppo",
    "vision_only": "vision_only_ppo",
}
#: Tables' display names of method ids.
METHOD_LABELS: dict[str, str] = {
    "tape": "Tape (blind)",
    "random": "Random (blind)",
    "vision_only_ppo": "Vision-Only PPO",
    "no_target_ppo": "No-Target PPO",
    "oracle_ppo": "Oracle PPO",
    "sgnav": "SGNav",
    "sgnav_no_filtering": "w/o Harbour-Aware Filtering",
    "sgnav_no_semantic_consistency": "w/o Semantic Consistency",
}


@dataclass(frozen=True)
class Cell:
    """One evaluated setting; its episodes are run for every policy seed.

    Attributes:
        experiment: ``exp1`` .. ``exp5``.
        method: Control method (``sgnav``, ``oracle``, ``no_target``, ``vision_only``) or blind
            baseline (``tape``, ``random``).
        task: Instructed task 1..3.
        setting: The ``setting`` column of the output (``layoutA``, ``seen``, ``distractors`` ...).
        variant: Grounding variant (keys of :data:`VARIANTS`); only SGNav has variants.
        layout: Harbour layout A..D.
        distractors: Exp-3 distractor set (``none`` or ``all``).
        instruction_type: Row of paper Table 5 whose sentence is the description.
    """

    experiment: str
    method: str
    task: int
    setting: str
    variant: str = "full"
    layout: str = "A"
    distractors: str = "none"
    instruction_type: str = "seen"

    @property
    def method_id(self) -> str:
        """Output method id: the paper id, with ``_<variant>`` for the Exp-5 ablations."""
        base = PAPER_METHOD_IDS[self.method]
        return base if self.variant == "full" else f"{base}_{self.variant}"

    @property
    def uses_grounding(self) -> bool:
        return self.method == "sgnav"

    @property
    def scripted(self) -> bool:
        """A blind scripted baseline (no checkpoint, no observation used)."""
        return self.method in SCRIPTED_METHODS

    def episode_fields(self) -> dict[str, object]:
        """The fields that define this cell's episodes (not which table shows them)."""
        return {
            "method": self.method,
            "variant": self.variant,
            "task": self.task,
            "layout": self.layout,
            "distractors": self.distractors,
            "instruction_type": self.instruction_type,
        }

    def label(self) -> str:
        return (
            f"{self.method_id} task {self.task} layout {self.layout} distractors {self.distractors} "
            f"'{self.instruction_type}'"
        )


@dataclass(frozen=True)
class Experiment:
    """One experiment: its cells, the metrics its table reports, and pooled 'all tasks' rows."""

    id: str
    title: str
    cells: tuple[Cell, ...]
    metrics: tuple[str, ...]
    #: Also report each (method, setting) pooled over tasks as task "all" (Exp 2, as the paper does).
    pool_tasks: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: Column name -> ``sgnav.evaluation.metrics.METRICS`` key where they differ (Exp 5's DRR
    #: counts the target's look-alikes).
    metric_keys: tuple[tuple[str, str], ...] = ()

    def metric_key(self, metric: str) -> str:
        """The ``METRICS`` function that computes column ``metric`` of this experiment."""
        return dict(self.metric_keys).get(metric, metric)


def _exp1() -> Experiment:
    cells = tuple(Cell("exp1", m, t, "layoutA") for t in (1, 2, 3) for m in TABLE_METHODS)
    return Experiment(
        "exp1",
        "Experiment 1: language-grounded semantic target navigation (Table 8)",
        cells,
        ("SR", "STA", "WTR", "WTR_selected", "WTR_reached", "CT", "PE"),
    )


def _exp2() -> Experiment:
    cells = tuple(
        Cell("exp2", "sgnav", t, kind, instruction_type=kind) for t in (1, 2, 3) for kind in INSTRUCTION_TYPES
    )
    return Experiment(
        "exp2",
        "Experiment 2: unseen instruction generalisation (Figure 7)",
        cells,
        ("SR", "GA"),
        pool_tasks=True,
    )


def _exp3() -> Experiment:
    cells = tuple(
        Cell("exp3", m, t, "distractors", distractors="all") for t in (1, 2, 3) for m in EXP3_METHODS
    )
    return Experiment(
        "exp3",
        "Experiment 3: semantic distractor robustness (Table 9)",
        cells,
        (
            "CTR",
            "DRR_colour",
            "DRR_shape",
            "DRR_semantic",
            "DRR",
            "WTR",
            "WTR_selected",
            "WTR_reached",
            "ColR",
        ),
    )


def _exp4() -> Experiment:
    cells = tuple(
        Cell("exp4", m, 1, f"layout{layout}", layout=layout) for m in TABLE_METHODS for layout in "ABCD"
    )
    return Experiment(
        "exp4",
        "Experiment 4: spatial generalisation across held-out layouts (Table 11)",
        cells,
        ("SR", "STA", "ColR", "CT", "PE"),
    )


def _exp5() -> Experiment:
    cells = tuple(Cell("exp5", "sgnav", t, "layoutA", variant=v) for t in (1, 3) for v in VARIANTS)
    return Experiment(
        "exp5",
        "Experiment 5: ablation study (Table 12)",
        cells,
        ("SR", "STA", "WTR", "WTR_selected", "WTR_reached", "DRR"),
        metric_keys=(("DRR", "DRR_lookalike"),),
    )


EXPERIMENTS: dict[str, Experiment] = {e.id: e for e in (_exp1(), _exp2(), _exp3(), _exp4(), _exp5())}


#: The experiments whose cells :func:`breakdown_cells` takes.
BREAKDOWN_EXPERIMENTS = ("exp1", "exp4")


def breakdown_cells() -> tuple[Cell, ...]:
    """The cells the results pages break down by route and by ending: Exp 1's, and Exp 4's held-out
    layouts (its Layout A cells are Exp 1's Task 1)."""
    return (*EXPERIMENTS["exp1"].cells, *(c for c in EXPERIMENTS["exp4"].cells if c.layout != "A"))


def select(names: str) -> list[str]:
    """Experiment ids from a CLI value: ``1``..``5``, ``exp3``, ``runtime`` or ``all`` (comma lists)."""
    chosen: list[str] = []
    for raw in str(names).split(","):
        name = raw.strip().lower()
        if name == "all":
            chosen.extend([*EXPERIMENT_IDS, "runtime"])
        elif name == "runtime":
            chosen.append("runtime")
        elif name in EXPERIMENT_IDS:
            chosen.append(name)
        elif name.isdigit() and f"exp{name}" in EXPERIMENT_IDS:
            chosen.append(f"exp{name}")
        else:
            raise ConfigError(f"--experiment {raw!r} is unknown: use 1, 2, 3, 4, 5, runtime or all")
    return list(dict.fromkeys(chosen))


def parse_seeds(text: str) -> tuple[int, ...]:
    """Policy seeds from a CLI value such as ``0,1,2``."""
    try:
        seeds = tuple(int(part) for part in str(text).split(",") if part.strip())
    except ValueError:
        raise ConfigError(
            f"--seeds {text!r} is not a comma-separated list of integers (e.g. 0,1,2)"
        ) from None
    if not seeds or any(s < 0 for s in seeds):
        raise ConfigError(f"--seeds {text!r}: give at least one non-negative integer seed")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds {text!r} repeats a seed")
    if max(seeds) > MAX_EVALUATION_POLICY_SEED:
        # Checked here, before anything is written: larger seeds would leave the evaluation range.
        raise ConfigError(
            f"--seeds {text!r}: policy seeds 0..{MAX_EVALUATION_POLICY_SEED} (seed {max(seeds)} would "
            "draw episodes outside the evaluation seed range)"
        )
    return seeds
