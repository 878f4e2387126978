"""Deterministic policy inference at control rate, without SB3's per-call bookkeeping.

``PPO.predict`` builds a distribution object and checks shapes on every call (~0.3 ms); the control
loop needs only the Gaussian mean, clipped to the action bounds, which is exactly what
``predict(obs, deterministic=True)`` returns.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.contract import Z_DIM


class PolicyRunner:
    """Runs one SB3 actor-critic policy's deterministic action.

    Args:
        model: A PPO model (``model.policy`` an ``ActorCriticPolicy`` or its multi-input variant).
    """

    def __init__(self, model: Any) -> None:
        import torch

        self._torch = torch
        self.policy = model.policy
        self.policy.set_training_mode(False)
        space = model.action_space
        self.low = np.asarray(space.low, dtype=np.float32)
        self.high = np.asarray(space.high, dtype=np.float32)
        self.observation_space = model.observation_space
        self.is_dict = hasattr(self.observation_space, "spaces")

    @property
    def vector_dim(self) -> int | None:
        """Length of the vector observation ``[o_env, z_t]`` (None for dict observations)."""
        return None if self.is_dict else int(self.observation_space.shape[0])

    @property
    def o_env_dim(self) -> int:
        """Length of ``o_env`` this policy was trained on."""
        if self.is_dict:
            return int(self.observation_space["state"].shape[0])
        return int(self.observation_space.shape[0]) - Z_DIM

    def act(self, observation: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """The action ``[delta, v_cmd]`` (float32, clipped to [-1, 1]) for one observation."""
        torch = self._torch
        with torch.inference_mode():
            if self.is_dict:
                tensor, _ = self.policy.obs_to_tensor(observation)
            else:
                tensor = torch.from_numpy(np.asarray(observation, dtype=np.float32)).unsqueeze(0)
            features = self.policy.extract_features(tensor, self.policy.pi_features_extractor)
            latent = self.policy.mlp_extractor.forward_actor(features)
            mean = self.policy.action_net(latent)
        return np.clip(mean.numpy()[0], self.low, self.high)
