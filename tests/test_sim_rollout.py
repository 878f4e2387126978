"""The one episode rollout (sim_service.rollout) of the demo, the evaluation and quick evaluation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim_service.rollout import EpisodeSummary, Step, deterministic, path_efficiency, rollout, summarise


class CountingEnv:
    """Ends after ``length`` steps (terminated, or truncated with ``truncate``); records its calls."""

    def __init__(self, length: int = 3, truncate: bool = False) -> None:
        self.length, self.truncate = length, truncate
        self.calls: list[tuple[str, Any]] = []
        self.t = 0

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        self.calls.append(("reset", (seed, options)))
        self.t = 0
        return 0, {"step": 0}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict]:
        self.calls.append(("step", action))
        self.t += 1
        end = self.t >= self.length
        info: dict[str, Any] = {"step": self.t}
        if end:
            info.update(outcome="timeout" if self.truncate else "success", steps=self.t, path_length_m=2.0)
            info.update(shortest_path_m=1.0, completion_time_s=0.1 * self.t)
        return self.t, 0.5, end and not self.truncate, end and self.truncate, info


def test_rollout_acts_on_each_observation_and_calls_the_hooks_in_order() -> None:
    env = CountingEnv(length=3)
    seen: list[tuple[str, Any]] = []
    summary = rollout(
        env,
        lambda obs: obs * 10,
        seed=7,
        options={"task": 2},
        on_reset=lambda obs, info: seen.append(("reset", obs)),
        before_step=lambda index, action: seen.append(("before", (index, action))),
        on_step=lambda step: seen.append(("step", (step.index, step.action, step.obs, step.reward))),
    )
    assert env.calls == [("reset", (7, {"task": 2})), ("step", 0), ("step", 10), ("step", 20)]
    assert seen == [
        ("reset", 0),
        ("before", (1, 0)),
        ("step", (1, 0, 1, 0.5)),
        ("before", (2, 10)),
        ("step", (2, 10, 2, 0.5)),
        ("before", (3, 20)),
        ("step", (3, 20, 3, 0.5)),
    ]
    assert summary.outcome == "success" and summary.steps == 3 and summary.success
    assert summary.path_efficiency == pytest.approx(0.5)
    assert summary.completion_time_s == pytest.approx(0.3)


def test_rollout_ends_on_truncation_too() -> None:
    steps: list[Step] = []
    summary = rollout(CountingEnv(length=2, truncate=True), lambda obs: 0, seed=None, on_step=steps.append)
    assert [s.truncated for s in steps] == [False, True] and not any(s.terminated for s in steps)
    assert summary.outcome == "timeout" and summary.path_efficiency is None


def test_deterministic_asks_the_policy_for_its_deterministic_action() -> None:
    class Policy:
        def predict(self, obs: Any, deterministic: bool = False) -> tuple[Any, None]:
            return ("mean" if deterministic else "sample", obs), None

    assert deterministic(Policy())(4) == ("mean", 4)


@pytest.mark.parametrize(
    ("outcome", "length", "shortest", "expected"),
    [
        ("success", 50.0, 40.0, 0.8),
        ("success", 40.0, 40.0, 1.0),
        ("collision", 10.0, 40.0, None),  # only successes have a path efficiency
        ("success", 30.0, None, None),  # no reference path
        ("success", 30.0, math.nan, None),  # the env did not compute it
        ("success", 30.0, math.inf, None),  # the target is unreachable
        ("success", 0.0, 0.0, None),  # no travelled path
    ],
)
def test_path_efficiency(outcome: str, length: float, shortest: float | None, expected: float | None) -> None:
    value = path_efficiency(outcome, length, shortest)
    assert value == (pytest.approx(expected) if expected is not None else None)


def test_summarise_reads_the_final_info_with_the_evaluations_fallbacks() -> None:
    summary = summarise({"outcome": "success", "step": 12, "sim_time_s": 1.2, "shortest_path_m": math.nan})
    assert summary == EpisodeSummary(
        outcome="success",
        steps=12,
        completion_time_s=1.2,
        path_length_m=0.0,
        shortest_path_m=None,
        wrong_target_id=None,
        collision_id=None,
        info={"outcome": "success", "step": 12, "sim_time_s": 1.2, "shortest_path_m": math.nan},
    )


class Steer:
    """A fixed gentle turn: deterministic, no model needed."""

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.array([0.2, 0.6], dtype=np.float32), None


def test_real_env_same_seed_same_episode_with_or_without_hooks() -> None:
    from sim_service.env import EnvConfig, HarbourEnv

    env = HarbourEnv(EnvConfig(max_episode_steps=25))
    try:
        options = {"task": 1, "layout": "A"}
        plain = rollout(env, deterministic(Steer()), seed=11, options=options)
        plain_trajectory = list(env.trajectory)
        poses: list[tuple[float, ...]] = []
        hooked = rollout(
            env,
            deterministic(Steer()),
            seed=11,
            options=options,
            on_step=lambda step: poses.append(tuple(step.info["pose"])),
        )
        assert list(env.trajectory) == plain_trajectory
        assert len(poses) == hooked.steps == plain.steps
        assert hooked.outcome == plain.outcome and hooked.path_length_m == plain.path_length_m
        assert hooked.shortest_path_m == plain.shortest_path_m
    finally:
        env.close()
