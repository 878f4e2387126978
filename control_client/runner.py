"""Deterministic policy inference at control rate, without SB3's per-call bookkeeping.

``PPO.predict`` builds a distribution object and checks shapes on every call (~0.3 ms); the control
loop needs only the Gaussian mean, clipped to the action bounds, which is exactly what
``predict(obs, deterministic=True)`` returns. MLP actors run as numpy matrix products.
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
        # A 28-256-256-2 MLP is ~70k multiply-adds: numpy does it in tens of microseconds, where a torch
        # call costs a few hundred in dispatch alone. Dict (image) policies keep the torch path.
        self._layers = self._numpy_actor()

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

    def _numpy_actor(self) -> list[tuple[np.ndarray, np.ndarray, bool]] | None:
        """The actor as (weight, bias, tanh?) layers in numpy, for MLP policies over a flat vector."""
        from torch import nn

        if self.is_dict:
            return None
        layers: list[tuple[np.ndarray, np.ndarray, bool]] = []
        for module in self.policy.mlp_extractor.policy_net:
            if isinstance(module, nn.Linear):
                layers.append(
                    (module.weight.detach().numpy().T.copy(), module.bias.detach().numpy().copy(), False)
                )
            elif isinstance(module, nn.Tanh) and layers:
                layers[-1] = (layers[-1][0], layers[-1][1], True)
            else:
                return None  # another activation: use the torch path
        head = self.policy.action_net
        layers.append((head.weight.detach().numpy().T.copy(), head.bias.detach().numpy().copy(), False))
        return layers

    def act(self, observation: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """The action ``[delta, v_cmd]`` (float32, clipped to [-1, 1]) for one observation."""
        if self._layers is not None:
            x = np.asarray(observation, dtype=np.float32).reshape(-1)
            for weight, bias, squash in self._layers:
                x = x @ weight + bias
                if squash:
                    x = np.tanh(x)
            return np.clip(x, self.low, self.high)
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
