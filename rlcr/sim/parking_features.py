"""A features extractor for stable-baselines3 policies in the parking envs: the goal in the ego's frame.

The env's goals are in the lot's frame (`rlcr.sim.parking_obs`): hindsight replay relabels `desired_goal`,
so the goal relative to the ego cannot sit in `observation` (goal_in_observation is off for it), and a
network fed both goals must learn the rotation into the ego's frame itself. `EgoGoalExtractor` computes it
from `achieved_goal` and `desired_goal` in the network, so it follows every relabelled goal: the features are
stable-baselines3's `CombinedExtractor`'s (every entry of the Dict, flattened) and four more,

    ahead, left    the desired position less the achieved one, turned into the ego's frame (x ahead, y left),
                   in position_scale units as the goals are;
    cos, sin       of the heading error (desired heading less the ego's).

    SAC("MultiInputPolicy", env, policy_kwargs={"features_extractor_class": EgoGoalExtractor})

Imports torch and stable-baselines3 (the `rlcr[sb3]` extra): import it only where a policy is made or loaded.
"""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import CombinedExtractor

EGO_GOAL_FEATURES = 4


def ego_goal(achieved: th.Tensor, desired: th.Tensor) -> th.Tensor:
    """(B, 4): the desired goal's position in the ego's frame and the heading error's cosine and sine, from
    goals (B, 5) of (x, y, cos psi, sin psi, v)."""
    c, s = achieved[:, 2], achieved[:, 3]
    dx, dy = desired[:, 0] - achieved[:, 0], desired[:, 1] - achieved[:, 1]
    cos_error = desired[:, 2] * c + desired[:, 3] * s
    sin_error = desired[:, 3] * c - desired[:, 2] * s
    return th.stack([c * dx + s * dy, -s * dx + c * dy, cos_error, sin_error], dim=1)


class EgoGoalExtractor(CombinedExtractor):
    """CombinedExtractor's features and `ego_goal` (module docstring)."""

    def __init__(self, observation_space: spaces.Dict):
        super().__init__(observation_space)
        self._features_dim += EGO_GOAL_FEATURES

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        extra = ego_goal(observations["achieved_goal"], observations["desired_goal"])
        return th.cat([super().forward(observations), extra], dim=1)
