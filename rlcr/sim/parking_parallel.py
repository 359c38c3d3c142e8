"""`ParkingMujocoParallelEnv`: every vehicle of a scenario an agent, on the MuJoCo plant (PettingZoo's
parallel API).

    from rlcr.sim import ParkingMujocoParallelEnv
    env = ParkingMujocoParallelEnv(scenario="paper-4v")
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

The world, the options and every agent's spaces, observation, reward and `info` are those of the
single-agent `rlcr/ParkingMujoco-v0` (`rlcr.sim.parking_env`), for each vehicle as its own ego; `ego` and
`others` do not apply. With scenario "random" the agents are v0 .. v{random_vehicles - 1}. Each step takes
an action for every live agent. An agent is done when it reaches its goal (terminated; with
`terminate_on_collision` also in a collision) or at the time limit (truncated); its vehicle stays in the
lot and brakes to rest with the steering held, an obstacle for the others. `compute_reward(achieved,
desired, info)` is the single-agent env's. `reset(options={"scenario_seed": s})` picks a random scenario;
other reset options are ignored (PettingZoo's API test passes some).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from rlcr.core.config import ConfigError
from rlcr.scenario import Scenario, VehicleSpec
from rlcr.sim.parking_config import ParkingEnvConfig, env_config
from rlcr.sim.parking_env import (
    RENDER_MODES,
    EpisodePictures,
    EpisodeRecord,
    draw_scenario,
    fixed_scenario,
    scenario_option,
)
from rlcr.sim.parking_obs import action_space, goal_reward, observation_space
from rlcr.sim.parking_world import ParkingWorld

NAME = "rlcr_parking_mujoco_v0"


class ParkingMujocoParallelEnv(EpisodePictures, ParallelEnv):
    """Every vehicle of the scenario an agent (module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES), "name": NAME,
                                          "is_parallelizable": True, "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: ParkingEnvConfig | None = None,
                 **options: Any):
        options, given = scenario_option(options)
        self.config = env_config(config, options, NAME)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ConfigError(f"{NAME}: render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._fixed = fixed_scenario(self.config, given, NAME)
        if self._fixed is not None:
            self.possible_agents = list(self._fixed.vehicle_ids)
        else:
            self.possible_agents = [f"v{k}" for k in range(self.config.random_vehicles)]
        self.agents: list[str] = []
        self._observation_space = observation_space(self.config)
        self._action_space = action_space()
        self.world: ParkingWorld | None = None
        self.record: EpisodeRecord | None = None
        self.scenario_seed: int | None = None
        self.steps = 0
        self._renderer = None
        self._rng = np.random.default_rng()

    def observation_space(self, agent: str) -> spaces.Dict:
        """The same space object for every agent and call (PettingZoo's API test asks for one per agent)."""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        scenario, self.scenario_seed = draw_scenario(self.config, self._fixed, self._rng, options, self.world,
                                                     NAME)
        self._check_agents(scenario)
        if self.world is None or self.world.scenario is not scenario:
            self.world = ParkingWorld(scenario, self.config)
            self._close_renderer()
        self.world.reset()
        self.agents = list(self.possible_agents)
        self.steps = 0
        self.record = EpisodeRecord(self.world)
        observations, infos = {}, {}
        for agent in self.agents:
            observations[agent], infos[agent] = self.world.observe(agent)
            infos[agent]["scenario_seed"] = self.scenario_seed
        return observations, infos

    def _check_agents(self, scenario: Scenario) -> None:
        if list(scenario.vehicle_ids) != self.possible_agents:
            raise ConfigError(f"{NAME}: scenario {scenario.name!r} has vehicles "
                              f"{', '.join(scenario.vehicle_ids)}, not the agents "
                              f"{', '.join(self.possible_agents)}")

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for the live agent(s) {', '.join(missing)}")
        world, spec = self.world, self.world.spec
        scale = np.array([spec.a_max, spec.omega_max])
        inputs, applied = np.zeros((len(world.moving), 2)), {}
        for k, v in enumerate(world.moving):
            if v in self.agents:
                a = np.asarray(actions[v], dtype=float).reshape(-1)
                if a.shape != (2,) or not np.all(np.isfinite(a)):
                    raise ValueError(f"the action of {v} must be 2 finite numbers in [-1, 1], got "
                                     f"{actions[v]!r}")
                applied[v] = np.clip(a, -1.0, 1.0)
                inputs[k] = applied[v] * scale
            else:  # done: brake to rest, steering held
                speed = world.states[world.ids.index(v), 3]
                inputs[k] = [np.clip(-speed / self.config.mpc.tau, -spec.a_max, spec.a_max), 0.0]
        world.step(inputs)
        self.steps += 1
        self.record.add()
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            obs, info = world.observe(agent, applied[agent])
            info["scenario_seed"] = self.scenario_seed
            observations[agent], infos[agent] = obs, info
            rewards[agent] = world.reward(obs, info)
            terminations[agent] = bool(info["is_success"]
                                       or (self.config.terminate_on_collision and info["collision"]))
            truncations[agent] = not terminations[agent] and self.steps >= self.config.max_steps
        self.agents = [a for a in self.agents if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """The step reward of goals (5,) or batches (B, 5) with their infos, as the single-agent env's."""
        return goal_reward(achieved_goal, desired_goal, info, self.config,
                           self._fixed.vehicle if self._fixed is not None else VehicleSpec(),
                           np.array([1.25, 1.25]))

    def state(self) -> np.ndarray:
        """The global state: every vehicle's (x, y, psi, v, delta), (V * 5,)."""
        if self.world is None:
            raise RuntimeError("call reset() before state()")
        return self.world.states.ravel().copy()

    def close(self) -> None:
        self._close_renderer()
