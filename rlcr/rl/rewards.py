"""The rewards as the learner sees them: the paper's, scaled, plus a potential-based shaping term.

The environment reports the paper's values (+10000 goal, -1000 collision, -1 per step, -10 stop, minus the
distance to the goal). The learner multiplies them by `reward_scale` (1e-3 by default) so that the Q-values
stay of order 1-10; the greedy policy does not change under a positive scaling of the rewards.

For learning only, the shaping term (`potential_shaping`) rewards progress towards the goal; it leaves the
optimal policy unchanged and gives a signal long before the first goal is reached.
"""

from __future__ import annotations

import numpy as np

from rlcr.grid.observe import GRID_CHANNELS
from rlcr.rl.config import DQNConfig

EGO_CHANNELS = tuple(GRID_CHANNELS.index(name) for name in ("ego front", "ego back", "ego goal front",
                                                             "ego goal back"))
"""The channels of the ego's and its goal's cells, the same in the `grid` and `grid-paired` observations."""


def ego_goal_distance(obs: np.ndarray) -> np.ndarray:
    """Per `grid` observation, the grid distance from the ego's centre to its goal's centre (as in the
    reward)."""
    b, _, h, w = obs.shape
    flat = obs[:, EGO_CHANNELS].reshape(b, 4, h * w).argmax(axis=2)
    rows, cols = np.divmod(flat, w)
    ego = np.stack([rows[:, 0] + rows[:, 1], cols[:, 0] + cols[:, 1]], axis=1) / 2
    goal = np.stack([rows[:, 2] + rows[:, 3], cols[:, 2] + cols[:, 3]], axis=1) / 2
    return np.hypot(*(ego - goal).T)


def shaping_bonus(weight: float, gamma: float, obs: np.ndarray, next_obs: np.ndarray,
                  terminated: np.ndarray) -> np.ndarray:
    """Potential-based shaping gamma * phi(o') - phi(o) with phi = -weight * ego_goal_distance, phi = 0 at the
    goal. Adding it to the rewards leaves the optimal policy unchanged (Ng, Harada and Russell, 1999)."""
    phi = -weight * ego_goal_distance(obs)
    phi_next = np.where(terminated, 0.0, -weight * ego_goal_distance(next_obs))
    return gamma * phi_next - phi


def learning_rewards(config: DQNConfig, rewards: np.ndarray, obs: np.ndarray, next_obs: np.ndarray,
                     terminated: np.ndarray) -> np.ndarray:
    """The paper's `rewards` of the transitions (obs, next_obs, terminated) scaled by `reward_scale`, plus the
    shaping bonus when `potential_shaping` is on."""
    scaled = rewards * config.reward_scale
    if config.potential_shaping:
        scaled = scaled + shaping_bonus(config.potential_shaping, config.gamma, obs, next_obs, terminated)
    return scaled
