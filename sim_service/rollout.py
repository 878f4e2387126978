"""One episode from reset to its end, and its summary: the rollout the demo, the evaluation and
training's quick evaluation share.

:func:`rollout` resets the environment with a seed and options, asks ``act(obs)`` for every action
until the episode terminates or is truncated, and summarises the end-of-episode info once
(:class:`EpisodeSummary`, path efficiency included). What a caller records on the way (the demo's
frames and per-step log, the evaluation's refresh records and timings) it records in hooks; the
hooks observe only, so the episode is the same with or without them.

Nothing here knows a policy type: ``act`` is any callable, :func:`deterministic` makes one from a
``predict(obs, deterministic=True) -> (action, state)`` policy (the paper evaluates the deterministic
policy).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

#: observation -> action.
Act = Callable[[Any], Any]
#: A travelled path shorter than this (metres) gives no meaningful path efficiency.
MIN_PATH_M = 1e-6


def deterministic(policy: Any) -> Act:
    """``act`` of a ``predict(obs, deterministic=True) -> (action, state)`` policy."""

    def act(obs: Any) -> Any:
        action, _ = policy.predict(obs, deterministic=True)
        return action

    return act


def path_efficiency(outcome: str | None, path_length_m: float, shortest_path_m: float | None) -> float | None:
    """Path efficiency of one episode (paper section 4.3): L_ref / L for a successful episode with a
    known reference path and a travelled path of some length; None otherwise."""
    if outcome != "success" or shortest_path_m is None or not math.isfinite(shortest_path_m):
        return None
    if path_length_m <= MIN_PATH_M:
        return None
    return shortest_path_m / path_length_m


@dataclass(frozen=True)
class Step:
    """One control step, as the ``on_step`` hook sees it (``index`` counts from 1)."""

    index: int
    action: Any
    obs: Any
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]


@dataclass(frozen=True)
class EpisodeSummary:
    """The end of an episode, read from the environment's final info.

    Attributes:
        outcome: ``success``, ``collision``, ``wrong_target``, ``out_of_bounds``, ``timeout`` (None if
            the environment did not say).
        steps: Control steps taken.
        completion_time_s: Simulated seconds at the end.
        path_length_m: Distance travelled (m).
        shortest_path_m: The reference path L_ref (m); None where unknown or unreachable.
        wrong_target_id: The non-instructed object reached, for ``wrong_target``.
        collision_id: The object hit, for ``collision``.
        info: The final info itself.
    """

    outcome: str | None
    steps: int
    completion_time_s: float
    path_length_m: float
    shortest_path_m: float | None
    wrong_target_id: str | None
    collision_id: str | None
    info: dict[str, Any]

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    @property
    def path_efficiency(self) -> float | None:
        """L_ref / L for a success (:func:`path_efficiency`)."""
        return path_efficiency(self.outcome, self.path_length_m, self.shortest_path_m)


def summarise(info: Mapping[str, Any]) -> EpisodeSummary:
    """The :class:`EpisodeSummary` of an episode's final ``info``."""
    shortest = info.get("shortest_path_m")
    return EpisodeSummary(
        outcome=info.get("outcome"),
        steps=int(info.get("steps", info.get("step", 0))),
        completion_time_s=float(info.get("completion_time_s", info.get("sim_time_s", 0.0))),
        path_length_m=float(info.get("path_length_m", 0.0)),
        shortest_path_m=None if shortest is None or not math.isfinite(shortest) else float(shortest),
        wrong_target_id=info.get("wrong_target_id"),
        collision_id=info.get("collision_id"),
        info=dict(info),
    )


def rollout(
    env: Any,
    act: Act,
    seed: int | None,
    options: Mapping[str, Any] | None = None,
    on_reset: Callable[[Any, dict[str, Any]], None] | None = None,
    before_step: Callable[[int, Any], None] | None = None,
    on_step: Callable[[Step], None] | None = None,
) -> EpisodeSummary:
    """Run one episode of ``env`` with ``act`` to its end and summarise it.

    Args:
        env: A gymnasium environment (``HarbourEnv`` or a wrapper of it).
        act: observation -> action (see :func:`deterministic`).
        seed: The reset seed: the same seed (and options) gives the same episode.
        options: Reset options (task, layout, distractors, description...).
        on_reset: Called with the first observation and info.
        before_step: Called with the coming step's index and its action, before the env steps.
        on_step: Called after every step with its :class:`Step`.
    """
    obs, info = env.reset(seed=seed, options=dict(options) if options is not None else None)
    if on_reset is not None:
        on_reset(obs, info)
    index = 0
    while True:
        action = act(obs)
        index += 1
        if before_step is not None:
            before_step(index, action)
        obs, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(Step(index, action, obs, float(reward), bool(terminated), bool(truncated), info))
        if terminated or truncated:
            return summarise(info)
