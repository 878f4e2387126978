"""The Vision-Only policy's feature extractor: a small NatureCNN-style network over 84x84 images.

SB3's default ``CombinedExtractor`` uses the full NatureCNN (a 3136x256 linear layer, ~3 MB of weights);
global pooling after the same three convolutions keeps the shipped checkpoint small.
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

#: Spatial size of the convolution output after adaptive pooling (cells per side).
POOLED_CELLS = 3


class StateImageExtractor(BaseFeaturesExtractor):
    """Features of a ``{"state": Box(n), "image": Box uint8 (3, H, W)}`` observation.

    Args:
        observation_space: The Dict space; images arrive already scaled to [0, 1] by SB3.
        cnn_features: Width of the image embedding.
    """

    def __init__(self, observation_space: gymnasium.spaces.Dict, cnn_features: int = 128) -> None:
        state_dim = int(observation_space["state"].shape[0])
        super().__init__(observation_space, features_dim=state_dim + cnn_features)
        channels = int(observation_space["image"].shape[0])
        self.cnn = nn.Sequential(
            nn.Conv2d(channels, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(POOLED_CELLS),
            nn.Flatten(),
            nn.Linear(64 * POOLED_CELLS * POOLED_CELLS, cnn_features),
            nn.ReLU(),
        )

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Concatenate the state vector with the image embedding."""
        return torch.cat([observations["state"].float(), self.cnn(observations["image"].float())], dim=1)
