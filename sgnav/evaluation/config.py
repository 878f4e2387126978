"""What one ``sgnav eval`` run is: its configuration, its jobs and its result, and the paper's protocol.

These types sit below everything else of the evaluation: the runner plans and runs jobs from an
:class:`EvalConfig`, the report and the runtime table read them; none of them imports the runner.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from sgnav.evaluation.episode_loop import DEFAULT_POLICY_FACTORY
from sgnav.evaluation.experiments import EXPERIMENTS, Cell
from sgnav.evaluation.results import Row

#: Sub-folder of ``out`` holding the per-episode records.
EPISODES_DIR = "episodes"
#: The paper's protocol; a run that departs from it is reported as reduced.
FULL_EPISODES = 100
FULL_SEEDS = (0, 1, 2)
FULL_RUNTIME_FRAMES = 1000


class EvalConfig(BaseModel):
    """Everything one ``sgnav eval`` run needs (CLI flags map one to one)."""

    model_config = ConfigDict(extra="forbid")

    experiments: list[str] = Field(default_factory=lambda: ["exp1"])
    #: Scene protocol of every episode (``sim_service.world``): ``paper`` (the paper's Tables 6 and 7
    #: placements, small jitter, no wind or current) or ``randomised`` (this project's benchmark:
    #: placements, start, traffic and weather drawn per episode).
    protocol: Literal["paper", "randomised"] = "paper"
    episodes: int = Field(default=100, ge=1, le=10_000, description="episodes per seed and setting")
    seeds: tuple[int, ...] = (0, 1, 2)
    out: Path = Path("runs/eval")
    resume: bool = False
    checkpoint_dir: Path | None = None
    workers: int = Field(default=1, ge=1, le=32)
    backend: Literal["lite", "hf"] = "lite"
    grounding_config: Path | None = None
    policy_factory: str = DEFAULT_POLICY_FACTORY
    #: Step limit of every episode (None: the environment's default, 600 steps = 60 s).
    max_episode_steps: int | None = Field(default=None, ge=1)
    runtime_frames: int = Field(default=1000, ge=1, description="refresh frames per task (Tasks 1, 3)")
    plots: bool = True
    gallery: bool = True
    #: Also write each gallery episode as an MCAP recording (ROS 2 profile) beside its image.
    record_gallery: bool = False
    #: Stop after this many new episodes (the rest follows with ``resume``); None: run all.
    limit: int | None = Field(default=None, ge=0)
    progress: bool = True


@dataclass(frozen=True)
class Job:
    """One episode to run: a cell (experiment-independent), a policy seed and an episode index."""

    cell: Cell
    seed: int
    index: int
    folder: str


@dataclass
class RunResult:
    """What a run produced: rows per experiment, and whether every episode is present."""

    rows: dict[str, list[Row]]
    complete: bool
    new_episodes: int
    missing: int
    out: Path


def reductions(config: EvalConfig) -> str:
    """How ``config`` departs from the paper's protocol, in words ("" for the full protocol)."""
    notes = []
    if config.episodes < FULL_EPISODES:
        notes.append(f"{config.episodes} episodes per seed and setting (paper: {FULL_EPISODES})")
    if tuple(config.seeds) != FULL_SEEDS:
        notes.append(f"policy seeds {', '.join(map(str, config.seeds))} (paper: 3 seeds)")
    if "runtime" in config.experiments and config.runtime_frames < FULL_RUNTIME_FRAMES:
        notes.append(f"{config.runtime_frames} runtime frames per task (paper: {FULL_RUNTIME_FRAMES})")
    if config.max_episode_steps is not None:
        notes.append(f"episodes limited to {config.max_episode_steps} steps")
    missing = [e for e in [*EXPERIMENTS, "runtime"] if e not in config.experiments]
    if missing:
        notes.append(f"not run: {', '.join(missing)}")
    return "; ".join(notes)
