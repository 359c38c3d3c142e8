"""The Q-networks: a small CNN for the grid observation and the paper's Nature CNN for its RGB images."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from rlcr.grid.world import N_ACTIONS
from rlcr.rl.config import NETWORKS, ConfigError


class GridCNN(nn.Module):
    """Two 3x3 convolutions (the second with stride 2) and one hidden layer: small enough for a 2-core CPU."""

    def __init__(self, obs_shape: Sequence[int], n_actions: int, channels: int = 16, hidden: int = 128):
        super().__init__()
        c, h, w = obs_shape
        self.features = nn.Sequential(
            nn.Conv2d(c, channels, 3, padding=1), nn.ReLU(),
            nn.Conv2d(channels, 2 * channels, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.features(torch.zeros(1, c, h, w)).shape[1]
        self.head = nn.Sequential(nn.Linear(n_flat, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(obs.float()))


class NatureCNN(nn.Module):
    """The DQN network of Mnih et al. (2015), which the paper trains on its RGB images (8/4, 4/2, 3/1
    convolutions)."""

    def __init__(self, obs_shape: Sequence[int], n_actions: int):
        super().__init__()
        c, h, w = obs_shape
        self.features = nn.Sequential(
            nn.Conv2d(c, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.features(torch.zeros(1, c, h, w)).shape[1]
        self.head = nn.Sequential(nn.Linear(n_flat, 512), nn.ReLU(), nn.Linear(512, n_actions))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(obs.float() / 255.0))


def build_network(name: str, obs_shape: Sequence[int], n_actions: int = N_ACTIONS) -> nn.Module:
    """The network called `name` (one of NETWORKS) for channels-first observations of shape (C, H, W)."""
    obs_shape = tuple(int(s) for s in obs_shape)
    if len(obs_shape) != 3:
        raise ConfigError(f"networks take channels-first images (C, H, W), got observation shape {obs_shape}")
    if name == "grid-cnn":
        return GridCNN(obs_shape, n_actions)
    if name == "nature-cnn":
        return NatureCNN(obs_shape, n_actions)
    raise ConfigError(f"unknown network {name!r}; known: {', '.join(NETWORKS)}")
