"""The in-process vectorised env of training: stable-baselines3's ``DummyVecEnv`` without its
per-step deep copy of every ``info``.

``DummyVecEnv.step_wait`` deep-copies the list of info dicts each step, in case an env hands out
the same dict twice. ``HarbourEnv`` builds a new info dict on every ``step`` and ``reset`` (and
``Monitor`` only adds keys to it), so a shallow copy of the list is enough; the deep copy cost
about a fifth of a No-Target training step.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn


class FreshInfoVecEnv(DummyVecEnv):
    """``DummyVecEnv`` for envs whose ``step`` returns a new info dict each call."""

    def step_wait(self) -> VecEnvStepReturn:
        for env_idx in range(self.num_envs):
            obs, self.buf_rews[env_idx], terminated, truncated, info = self.envs[env_idx].step(
                self.actions[env_idx]
            )
            self.buf_dones[env_idx] = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[env_idx]:
                info["terminal_observation"] = obs
                obs, self.reset_infos[env_idx] = self.envs[env_idx].reset()
            self.buf_infos[env_idx] = info
            self._save_obs(env_idx, obs)
        return self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones), list(self.buf_infos)
