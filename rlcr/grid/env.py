"""`ParkingGridEnv`: the paper's discrete parking-lot world as a PettingZoo parallel environment.

    env = ParkingGridEnv("paper-4v", obs_mode="grid")
    observations, infos = env.reset()
    while env.agents:
        actions = {agent: policy(observations[agent]) for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

Agents are the scenario's vehicle ids. Actions are `Discrete(7)` (see `rlcr.grid.world.ACTION_NAMES`). An
agent that reaches its goal is terminated and leaves `agents`, but its vehicle stays parked on the goal and
keeps blocking it. After `max_steps` steps every agent still driving is truncated.

`reset(options={"scenario": s})` starts the episode in another scenario `s` (a `Scenario` or a name for
`load_scenario`), which stays the env's scenario from then on; `possible_agents` and the spaces follow it.
This is how one env is trained on random scenarios; other option keys are ignored. The world is
deterministic: `seed` is accepted for the API and has no effect on the rollout.

`infos[agent]` holds `front` and `back` (cells as (x, y) tuples, after the step), and for steps also
`wall_hit`, `collided` (the move was undone) and `reached` (the agent arrived this step).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np
from gymnasium import logger, spaces
from pettingzoo import ParallelEnv

from rlcr.grid.episode import MAX_STEPS, EpisodeStep, GridEpisode, GridFrames
from rlcr.grid.observe import Observer
from rlcr.grid.render import render_global
from rlcr.grid.world import N_ACTIONS, GridTask, Rewards
from rlcr.scenario import Scenario, load_scenario

RENDER_PIXELS_PER_CELL = 10  # the global picture at the paper's scale; upscale it for display


class ParkingGridEnv(ParallelEnv):
    metadata: ClassVar[dict] = {"name": "rlcr_parking_grid_v0", "render_modes": ["rgb_array"],
                                "is_parallelizable": True}

    def __init__(self, scenario: Scenario | str, obs_mode: str = "grid", render_mode: str | None = None,
                 max_steps: int = MAX_STEPS, rewards: Rewards = Rewards(), pixels_per_cell: int = 10):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.observer = Observer(obs_mode, pixels_per_cell)
        self.render_mode = render_mode
        self.max_steps = max_steps
        self.rewards = rewards
        self._set_scenario(scenario)
        self._episode: GridEpisode | None = None
        self.agents: list[str] = []

    def _set_scenario(self, scenario: Scenario | str) -> None:
        self.scenario = load_scenario(scenario)  # validates a Scenario passed in, too
        self.task = GridTask.from_scenario(self.scenario)
        self.possible_agents = list(self.task.vehicle_ids)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = self.observer.space(self.task.walls)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    @property
    def episode(self) -> GridEpisode:
        if self._episode is None:
            raise RuntimeError("call reset() before using the environment")
        return self._episode

    def reset(self, seed: int | None = None, options: Mapping | None = None):
        # Other keys are left alone: PettingZoo's API test passes options of its own.
        if options and "scenario" in options:
            self._set_scenario(options["scenario"])
        self._episode = GridEpisode(self.task, self.rewards, self.max_steps)
        self.agents = list(self.possible_agents)
        observations = self._observe(self.agents)
        infos = {a: self._cells_info(i) for i, a in enumerate(self.possible_agents)}
        return observations, infos

    def step(self, actions: Mapping[str, int]):
        episode = self.episode
        if not self.agents:
            raise RuntimeError("the episode is over; call reset()")
        missing, extra = set(self.agents) - set(actions), set(actions) - set(self.agents)
        if missing or extra:
            raise ValueError(f"step needs one action for each live agent {self.agents}; "
                             f"missing {sorted(missing)}, not live {sorted(extra)}")
        index = self._index
        joint = [0] * episode.n_vehicles
        for agent, action in actions.items():
            joint[index[agent]] = _checked_action(agent, action)
        result = episode.step(joint)
        acting = self.agents
        observations = self._observe(acting)
        rewards = {a: float(result.rewards[index[a]]) for a in acting}
        terminations = {a: bool(result.reached[index[a]]) for a in acting}
        truncations = {a: result.truncated and not terminations[a] for a in acting}
        infos = {a: self._step_info(index[a], result) for a in acting}
        self.agents = [a for a in acting if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def frames(self) -> GridFrames:
        """The current state as a one-world batch of frames."""
        return GridFrames.from_episodes(self.task.walls, [self.episode], self.episode.n_vehicles)

    def _observe(self, agents: list[str]) -> dict[str, np.ndarray]:
        obs = self.observer(self.frames())[0]
        return {a: obs[i] for i, a in enumerate(self.possible_agents) if a in agents}

    def _cells_info(self, i: int) -> dict:
        p = self.episode.placements[i]
        return {"front": p.front, "back": p.back}

    def _step_info(self, i: int, result: EpisodeStep) -> dict:
        return {**self._cells_info(i), "wall_hit": bool(result.wall_hit[i]),
                "collided": bool(result.collided[i]), "reached": bool(result.reached[i])}

    def render(self) -> np.ndarray | None:
        """The global picture, uint8 (ny * 10, nx * 10, 3), when render_mode is "rgb_array"."""
        if self.render_mode is None:
            logger.warn("render() called with render_mode None; pass render_mode='rgb_array' to get pictures")
            return None
        return render_global(self.frames(), RENDER_PIXELS_PER_CELL)

    def close(self) -> None:
        pass


def _checked_action(agent: str, action) -> int:
    if isinstance(action, bool) or not isinstance(action, int | np.integer) or not 0 <= action < N_ACTIONS:
        raise ValueError(f"agent {agent!r}: action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
    return int(action)
