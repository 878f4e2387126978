"""A quick deterministic evaluation of a trained policy, run at the end of training.

It is a sanity figure for the run record and the checkpoint manifest (a few episodes a task, episode
seeds disjoint from training's); the full protocol (100 episodes a task, STA, WTR...) is
``sgnav eval``'s job.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from sim_service import seeds
from sim_service.rollout import EpisodeSummary, Step, deterministic, rollout

if TYPE_CHECKING:
    from sim_service.world import Scene

#: Episode seeds of the quick evaluation: ``QUICK_EVAL_SEED_BASE + 1000 * task + i``, in the validation
#: range of ``sim_service.seeds`` (training's episodes come from the training range).
QUICK_EVAL_SEED_BASE = seeds.VALIDATION.start


def run_episode(
    model: Any, env: Any, seed: int, task: int, on_step: Callable[[Step], None] | None = None
) -> EpisodeSummary:
    """Run one deterministic episode of ``task``; returns its summary (outcome, steps, ...)."""
    return rollout(env, deterministic(model), seed=seed, options={"task": task}, on_step=on_step)


def _episode_record(
    task: int, seed: int, summary: EpisodeSummary, grounded: list[int], scene: Scene
) -> dict[str, Any]:
    """One episode's outcome and what the policy was given: the steps whose z_t held a box (chi > 0),
    whatever object it was (the outcome, not z_t, says whether the right one was reached), and the other
    candidates whose stand-off region the straight start-target line crosses in the episode's scene."""
    from sim_service.paths import direct_route_blockers

    return {
        "task": task,
        "episode_seed": seed,
        "outcome": summary.outcome or "timeout",
        "steps": summary.steps,
        "collision_id": summary.collision_id,
        "wrong_target_id": summary.wrong_target_id,
        "z_t_steps_with_box": len(grounded),
        "z_t_first_box_step": grounded[0] if grounded else None,
        "z_t_last_box_step": grounded[-1] if grounded else None,
        "direct_route_blocked_by": direct_route_blockers(scene),
    }


def quick_evaluate(
    model: Any,
    method: str,
    episodes_per_task: int,
    tasks: tuple[int, ...] = (1, 2, 3),
    grounder: Any = None,
    seed_base: int = QUICK_EVAL_SEED_BASE,
    episode_records: list[dict[str, Any]] | None = None,
    **env_overrides: Any,
) -> dict[str, Any]:
    """Success rate and outcome counts per task over ``episodes_per_task`` deterministic episodes.

    Args:
        model: A PPO model (``predict``).
        method: Its method, which decides the env's observation and target-state source.
        episodes_per_task: Episodes per task.
        tasks: Tasks to evaluate.
        grounder: Grounder to share (SGNav).
        seed_base: Episode ``i`` of ``task`` has seed ``seed_base + 1000 * task + i`` (the quick
            evaluation's own by default; ``benchmarks/bench_policy_validation.py`` takes others of the
            validation range).
        **env_overrides: ``EnvConfig`` fields (layout, distractors...).

    Returns:
        ``{"episodes_per_task": n, "task1": {"success_rate": r, "outcomes": {...}, "mean_steps": s}, ...}``.
    """
    from rich.progress import Progress

    from training.ppo.envs import make_env

    env = make_env(method, seed_base, grounder=grounder, **env_overrides)
    report: dict[str, Any] = {"episodes_per_task": episodes_per_task, "deterministic": True}
    try:
        with Progress(transient=True) as progress:
            bar = progress.add_task(f"quick eval {method}", total=episodes_per_task * len(tasks))
            for task in tasks:
                outcomes: Counter[str] = Counter()
                steps: list[int] = []
                for i in range(episodes_per_task):
                    seed = seed_base + 1000 * task + i
                    grounded: list[int] = []

                    def note_box(step: Step, grounded: list[int] = grounded) -> None:
                        if step.info["z_t"][0] > 0:
                            grounded.append(step.index)

                    summary = run_episode(
                        model, env, seed, task, note_box if episode_records is not None else None
                    )
                    if episode_records is not None:
                        episode_records.append(_episode_record(task, seed, summary, grounded, env.scene))
                    outcomes[summary.outcome or "timeout"] += 1
                    steps.append(summary.steps)
                    progress.advance(bar)
                report[f"task{task}"] = {
                    "success_rate": round(outcomes["success"] / max(1, episodes_per_task), 4),
                    "outcomes": dict(outcomes),
                    "mean_steps": round(sum(steps) / max(1, len(steps)), 1),
                }
    finally:
        env.close()
    return report
