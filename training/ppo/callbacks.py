"""Training callbacks: episode outcomes (TensorBoard + budget), progress bar, periodic checkpoints."""

from __future__ import annotations

import json
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from services.files import atomic_path, atomic_write_text
from training.ppo.config import PPOSettings

#: Episode outcomes the environment reports (``info["outcome"]`` at episode end).
OUTCOMES: tuple[str, ...] = ("success", "collision", "wrong_target", "out_of_bounds", "timeout")
#: Episodes in the rolling window of the logged outcome rates.
OUTCOME_WINDOW = 100


class EpisodeOutcomeCallback(BaseCallback):
    """Counts finished episodes and their outcomes; logs rolling rates; stops at an episode budget.

    Args:
        max_episodes: Stop training once this many episodes (all envs together) have finished; None: no limit.
    """

    def __init__(self, max_episodes: int | None = None) -> None:
        super().__init__()
        self.max_episodes = max_episodes
        self.episodes = 0  # a resumed run sets its counters (training.ppo.resume, or train.py's fallback)
        self.totals: Counter[str] = Counter()
        self.recent: deque[str] = deque(maxlen=OUTCOME_WINDOW)
        self.recent_by_task: dict[int, deque[str]] = {}

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            outcome = info.get("outcome")
            if not done or outcome is None:
                continue
            self.episodes += 1
            self.totals[outcome] += 1
            self.recent.append(outcome)
            task = int(info.get("task", 0))
            self.recent_by_task.setdefault(task, deque(maxlen=OUTCOME_WINDOW)).append(outcome)
        if self.recent:
            for outcome in OUTCOMES:
                self.logger.record(f"outcome/{outcome}_rate", self.recent.count(outcome) / len(self.recent))
            for task, recent in self.recent_by_task.items():
                self.logger.record(f"outcome/task{task}_success_rate", recent.count("success") / len(recent))
            self.logger.record("outcome/episodes", self.episodes)
        return self.max_episodes is None or self.episodes < self.max_episodes

    def success_rate(self) -> float:
        """Success rate over the last :data:`OUTCOME_WINDOW` episodes (0 before any)."""
        return self.recent.count("success") / len(self.recent) if self.recent else 0.0


class LearningRateCallback(BaseCallback):
    """Sets each PPO update's learning rate from the share of the run's budget spent so far.

    The share is counted from the run's episode (or step) counters, which a resumed or continued run
    restores, so the schedule goes on where it stopped rather than restarting with the optimizer.
    """

    def __init__(
        self, settings: PPOSettings, outcomes: EpisodeOutcomeCallback, total: int, unit: str
    ) -> None:
        super().__init__()
        self.settings = settings
        self.outcomes = outcomes
        self.total = max(1, total)
        self.unit = unit

    def _on_rollout_end(self) -> None:
        from stable_baselines3.common.utils import ConstantSchedule

        spent = self.outcomes.episodes if self.unit == "episodes" else self.model.num_timesteps
        self.model.lr_schedule = ConstantSchedule(self.settings.rate_at(spent / self.total))

    def _on_step(self) -> bool:
        return True


class RichProgressCallback(BaseCallback):
    """A rich progress bar over the budget (timesteps or episodes) with the rolling success rate."""

    def __init__(self, outcomes: EpisodeOutcomeCallback, total: int, unit: str, label: str) -> None:
        super().__init__()
        self.outcomes = outcomes
        self.total = total
        self.unit = unit
        self.label = label
        self._progress: Any = None
        self._task: Any = None

    def _on_training_start(self) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn(f"{self.unit}"),
            TextColumn("success {task.fields[success]:.0%}"),
            TimeRemainingColumn(),
        )
        self._progress.start()
        self._task = self._progress.add_task(
            self.label, total=self.total, completed=self._done(), success=0.0
        )

    def _done(self) -> int:
        return self.outcomes.episodes if self.unit == "episodes" else self.num_timesteps

    def _on_step(self) -> bool:
        if self.n_calls % 20 == 0:
            self._progress.update(self._task, completed=self._done(), success=self.outcomes.success_rate())
        return True

    def _on_training_end(self) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=self._done(), success=self.outcomes.success_rate())
            self._progress.stop()


class PeriodicCheckpointCallback(BaseCallback):
    """Saves the full model (optimizer included) about every ``every`` timesteps, with a resume sidecar.

    Checkpoints are taken between rollouts (after an update, before the next collection), where the
    sidecar's :mod:`training.ppo.resume` state makes ``--resume`` continue the run exactly.
    Files: ``{directory}/step_{timesteps:09d}.zip`` and ``.json`` (timesteps, episodes, resume state),
    each written to a temporary name first and renamed, so an interrupted save leaves no broken file.
    Only the newest ``keep`` checkpoints stay (a paper-budget run would otherwise leave ~100 of them).
    """

    def __init__(
        self,
        directory: Path,
        every: int,
        outcomes: EpisodeOutcomeCallback,
        keep: int = 3,
        wall_before: float = 0.0,
    ) -> None:
        super().__init__()
        self.directory = Path(directory)
        self.every = max(1, int(every))
        self.keep = max(1, int(keep))
        self.outcomes = outcomes
        #: Wall seconds the run trained before this process (a resumed run's earlier invocations).
        self.wall_before = float(wall_before)
        self._last = 0
        self._collecting = False
        self._started = time.perf_counter()  # the run's clock: the callback is built just before learn()

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps

    @property
    def wall_s(self) -> float:
        """Wall seconds of training so far, earlier invocations of a resumed run included."""
        return self.wall_before + time.perf_counter() - self._started

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - self._last >= self.every:
            self.save()
        self._collecting = True

    def _on_rollout_end(self) -> None:
        self._collecting = False

    def _on_step(self) -> bool:
        return True

    def save(self) -> Path:
        """Write a checkpoint now; returns its path. Between rollouts it resumes exactly (the sidecar's
        ``between_rollouts``); after a stop inside a rollout, the partial rollout is not kept."""
        from training.ppo import resume

        self.directory.mkdir(parents=True, exist_ok=True)
        self._last = self.num_timesteps
        stem = self.directory / f"step_{self.num_timesteps:09d}"
        with atomic_path(stem.with_suffix(".zip")) as tmp:
            self.model.save(tmp)
        between = not self._collecting
        write_json_atomic(
            stem.with_suffix(".json"),
            {
                "timesteps": int(self.num_timesteps),
                "episodes": int(self.outcomes.episodes),
                "between_rollouts": bool(between),
                "wall_s": round(self.wall_s, 1),
                # Stopped inside a rollout: the last step's outputs are still the collection's locals.
                "resume": resume.capture(
                    self.model,
                    self.training_env,
                    self.outcomes,
                    None if between else (self.locals["new_obs"], self.locals["dones"]),
                ),
            },
        )
        # The sidecar is written last: a checkpoint counts once both files exist, then older ones go.
        for old in sorted(self.directory.glob("step_*.zip"))[: -self.keep]:
            old.with_suffix(".json").unlink(missing_ok=True)
            old.unlink(missing_ok=True)
        return stem.with_suffix(".zip")


def latest_checkpoint(directory: Path) -> tuple[Path, dict[str, int]] | None:
    """The newest ``step_*.zip`` in ``directory`` with its sidecar, or None."""
    candidates = sorted(Path(directory).glob("step_*.zip")) if Path(directory).is_dir() else []
    for path in reversed(candidates):
        sidecar = path.with_suffix(".json")
        if sidecar.is_file():
            return path, json.loads(sidecar.read_text(encoding="utf-8"))
    return None


def write_json_atomic(path: Path, data: object) -> None:
    """Write JSON to ``path`` atomically."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")
