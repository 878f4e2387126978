"""Exact resume: what a periodic checkpoint must hold so that a resumed run is the run it interrupted.

A checkpoint is taken between two rollouts (after a PPO update, before the next collection). The
policy and its optimizer go into the SB3 zip; this module captures the rest as JSON, in the sidecar:

* every RNG the next rollout draws from: torch's (actions), numpy's global one (minibatch order),
  Python's, and each environment's own generator (the next episodes' tasks and scene seeds);
* each environment's unfinished episode, as its :class:`EpisodeJournal`: the task and scene seed it
  was reset with and every action taken since. Episodes are deterministic given both, so replaying
  the journal rebuilds the environment exactly (dynamics, traffic, the grounder's per-session cache);
* the observations and episode starts the policy acts on next (checked against the replay), and the
  outcome counters of the episode budget.

Restoring replays the journals, checks the observations bit for bit (a :class:`ConfigError` names
the first environment that differs, e.g. after a code change between the two runs), then sets the
RNG states, so the next rollout draws exactly what the uninterrupted run drew.
"""

from __future__ import annotations

import base64
import random
from collections import Counter, deque
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np

from services.errors import ConfigError

if TYPE_CHECKING:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv

    from training.ppo.callbacks import EpisodeOutcomeCallback

#: Bumped when the captured state changes shape; older sidecars resume the inexact way.
RESUME_FORMAT = 1


class EpisodeJournal(gymnasium.Wrapper):
    """Remembers the current episode's task, scene seed and actions, and can replay them."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        self._task: int | None = None
        self._seed: int | None = None
        self._actions: list[list[float]] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        observation, info = self.env.reset(seed=seed, options=options)
        inner = self.env.unwrapped
        self._task, self._seed = int(inner.scene.task), int(inner.episode_seed)
        self._actions = []
        return observation, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self._actions.append(np.asarray(action, np.float32).reshape(-1).tolist())
        return self.env.step(action)

    def journal(self) -> dict[str, Any]:
        """The unfinished episode: ``{"task", "seed", "actions"}`` (JSON-ready; float32 values exact)."""
        return {"task": self._task, "seed": self._seed, "actions": [list(a) for a in self._actions]}

    def replay(self, journal: dict[str, Any]) -> Any:
        """Reset to the journal's episode and take its actions again; returns the last observation."""
        observation, _ = self.reset(seed=int(journal["seed"]), options={"task": int(journal["task"])})
        for action in journal["actions"]:
            observation, _, terminated, truncated, _ = self.step(np.asarray(action, np.float32))
            if terminated or truncated:
                raise ConfigError(
                    f"replaying episode seed {journal['seed']} ended it after {len(self._actions)} of "
                    f"{len(journal['actions'])} actions: the environment no longer behaves as it did"
                )
        return observation

    def rng_state(self) -> dict[str, Any]:
        """The environment's own generator (tasks and scene seeds of later unseeded resets)."""
        return self.env.unwrapped.np_random.bit_generator.state

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self.env.unwrapped.np_random.bit_generator.state = state


def _encode_array(array: np.ndarray) -> dict[str, Any]:
    array = np.ascontiguousarray(array)
    return {
        "dtype": str(array.dtype),
        "shape": list(array.shape),
        "data": base64.b64encode(array.tobytes()).decode("ascii"),
    }


def _decode_array(data: dict[str, Any]) -> np.ndarray:
    raw = base64.b64decode(data["data"])
    return np.frombuffer(raw, dtype=np.dtype(data["dtype"])).reshape(data["shape"]).copy()


def _encode_observation(observation: Any) -> Any:
    if isinstance(observation, dict):
        return {key: _encode_array(value) for key, value in observation.items()}
    return _encode_array(observation)


def _decode_observation(data: dict[str, Any]) -> Any:
    if "dtype" in data:
        return _decode_array(data)
    return {key: _decode_array(value) for key, value in data.items()}


def _same_observation(a: Any, b: Any, k: int) -> bool:
    if isinstance(a, dict):
        return all(np.array_equal(a[key][k], b[key][k]) for key in a)
    return bool(np.array_equal(a[k], b[k]))


def _stack(observations: list[Any]) -> Any:
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)


def capture(
    model: PPO, vec: VecEnv, outcomes: EpisodeOutcomeCallback, last_step: tuple[Any, Any] | None = None
) -> dict[str, Any]:
    """The state beside the model zip that makes a resume exact (JSON-ready).

    ``last_step``: the (observations, dones) of the step a stop inside a rollout ended on. SB3 returns
    from that step before it stores them as the next rollout's start, so the model's copy is a step
    behind the environments; the resumed run starts its next rollout from these instead.
    """
    import torch

    last_obs, episode_starts = (
        last_step if last_step is not None else (model._last_obs, model._last_episode_starts)
    )

    numpy_state = np.random.get_state()
    python_state = random.getstate()
    return {
        "format": RESUME_FORMAT,
        "torch_rng": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode("ascii"),
        "numpy_rng": [
            numpy_state[0],
            _encode_array(numpy_state[1]),
            int(numpy_state[2]),
            int(numpy_state[3]),
            float(numpy_state[4]),
        ],
        "python_rng": [python_state[0], list(python_state[1]), python_state[2]],
        "env_rngs": vec.env_method("rng_state"),
        "journals": vec.env_method("journal"),
        "last_obs": _encode_observation(last_obs),
        "last_episode_starts": _encode_array(np.asarray(episode_starts)),
        "outcomes": {
            "episodes": int(outcomes.episodes),
            "totals": dict(outcomes.totals),
            "recent": list(outcomes.recent),
            "recent_by_task": {str(task): list(recent) for task, recent in outcomes.recent_by_task.items()},
        },
    }


def restore(model: PPO, vec: VecEnv, outcomes: EpisodeOutcomeCallback, state: dict[str, Any]) -> None:
    """Bring ``model`` (already loaded, ``set_env(vec)`` done), ``vec`` and ``outcomes`` to ``state``.

    Raises:
        ConfigError: The checkpoint is for another number of envs, or a replayed episode does not
            reproduce the observation it recorded.
    """
    import torch

    journals = state["journals"]
    if len(journals) != vec.num_envs:
        raise ConfigError(
            f"the checkpoint holds {len(journals)} environments, this run has {vec.num_envs}: "
            "resume with the same --n-envs"
        )
    replayed = [vec.env_method("replay", journal, indices=[k])[0] for k, journal in enumerate(journals)]
    expected = _decode_observation(state["last_obs"])
    observations = _stack(replayed)
    for k in range(vec.num_envs):
        if not _same_observation(observations, expected, k):
            raise ConfigError(
                f"environment {k}: replaying episode seed {journals[k]['seed']} does not give the "
                "observation the checkpoint recorded (code or data changed since); start the run afresh"
            )
    for k, rng in enumerate(state["env_rngs"]):
        vec.env_method("set_rng_state", rng, indices=[k])
    model._last_obs = expected
    model._last_episode_starts = _decode_array(state["last_episode_starts"])
    torch_state = np.frombuffer(base64.b64decode(state["torch_rng"]), np.uint8).copy()
    torch.set_rng_state(torch.from_numpy(torch_state))
    name, keys, pos, has_gauss, cached = state["numpy_rng"]
    np.random.set_state((name, _decode_array(keys), pos, has_gauss, cached))
    version, internal, gauss_next = state["python_rng"]
    random.setstate((version, tuple(internal), gauss_next))
    counts = state["outcomes"]
    outcomes.episodes = int(counts["episodes"])
    outcomes.totals = Counter(counts["totals"])
    outcomes.recent = deque(counts["recent"], maxlen=outcomes.recent.maxlen)
    outcomes.recent_by_task = {
        int(task): deque(recent, maxlen=outcomes.recent.maxlen)
        for task, recent in counts["recent_by_task"].items()
    }
