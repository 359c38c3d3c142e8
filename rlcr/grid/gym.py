"""Gymnasium views of the grid world, for training.

- `SharedPolicyVectorEnv`: every agent of every copy of the world is one slot of a vector environment, so that
  one network with shared parameters learns from all vehicles at once (the paper's training set-up).
- `ParkingGridEgoEnv`, registered as `rlcr/ParkingGrid-v0`: a single-agent env in which one vehicle (the ego)
  learns and the other vehicles follow a policy passed in (by default they stop).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from rlcr.grid.env import RENDER_PIXELS_PER_CELL, ParkingGridEnv
from rlcr.grid.episode import MAX_STEPS, GridEpisode, GridFrames
from rlcr.grid.observe import Observer
from rlcr.grid.render import render_global
from rlcr.grid.world import N_ACTIONS, STOP, GridTask, Rewards
from rlcr.scenario import Scenario, ScenarioError, load_scenario

ENV_ID = "rlcr/ParkingGrid-v0"
DEFAULT_MAX_VEHICLES = 4  # slots per world when scenarios come from a sampler (random_scenario draws 1 to 4)

ScenarioSampler = Callable[[np.random.Generator], Scenario]
ScenarioSource = Scenario | str | ScenarioSampler


@dataclass(frozen=True)
class EpisodeStats:
    """How one world's episode ended."""

    world: int  # index of the world in the vector env
    scenario: str  # the scenario's name
    returns: np.ndarray  # float (n_vehicles,): undiscounted return of each vehicle
    reached: np.ndarray  # bool (n_vehicles,): which vehicles reached their goal
    success: bool  # every vehicle reached its goal
    length: int  # steps taken


@dataclass(frozen=True)
class SlotStep:
    """One step of every slot; arrays have n_slots rows. See `SharedPolicyVectorEnv` for the contract."""

    obs: np.ndarray  # (n_slots, C, H, W): observation to act on next (a new episode's where the world reset)
    reward: np.ndarray  # float32 (n_slots,)
    terminated: np.ndarray  # bool (n_slots,): the slot's agent reached its goal in this step
    truncated: np.ndarray  # bool (n_slots,): the episode cap ended this step while the agent still drove
    active: np.ndarray  # bool (n_slots,): the slot carried a live agent in this step (other rows are padding)
    next_obs: np.ndarray  # (n_slots, C, H, W): the true next observation of this step (before any reset)
    alive: np.ndarray  # bool (n_slots,): the slot carries a live agent now, i.e. `active` of the next step
    episodes: tuple[EpisodeStats, ...]  # the worlds whose episode ended in this step


def pool_sampler(scenarios: Sequence[Scenario]) -> ScenarioSampler:
    """A sampler drawing uniformly from prepared scenarios (random_scenario itself takes tens of ms per
    call)."""
    pool = tuple(scenarios)
    if not pool:
        raise ScenarioError("the scenario pool is empty")
    return lambda rng: pool[int(rng.integers(len(pool)))]


class SharedPolicyVectorEnv:
    """Many copies ("worlds") of the grid world; each vehicle of each world is one slot of a vector env.

    Contract (shared-parameter DQN):

    - `SharedPolicyVectorEnv(scenarios, n_worlds, max_vehicles=None, obs_mode="grid", max_steps=500,
      seed=None)`. `scenarios` is a `Scenario`, a name for `load_scenario`, or a sampler `rng -> Scenario`
      called with the env's own generator at every world reset (keep it cheap: see `pool_sampler`).
      `max_vehicles` defaults to the fixed scenario's vehicle count, or 4 for a sampler; a sampled scenario
      with more vehicles, or with another lot, raises `ScenarioError`.
    - `n_slots = n_worlds * max_vehicles`; slot `s` is vehicle `s % max_vehicles` (scenario order) of world
      `s // max_vehicles`. Worlds with fewer vehicles leave their last slots empty.
    - `reset(seed=None) -> (obs, alive)`: obs `(n_slots, *obs_shape)` (float32 for `grid`, uint8 for `rgb`;
      channels-first, see `rlcr.grid.observe`), alive bool `(n_slots,)`.
    - `step(actions) -> SlotStep`, actions int `(n_slots,)` in 0..6. Only the actions of alive slots are used
      (others may hold anything). A transition `(obs[s], actions[s], reward[s], next_obs[s], terminated[s])`
      is real only where `active[s]`; discard the other rows. Bootstrap on `terminated` only: `truncated`
      means the 500-step cap cut the episode. An agent that reached its goal is dead (not alive) until its
      world resets; its vehicle stays parked on the goal and keeps blocking it.
    - A world resets automatically in the step in which its episode ends (every vehicle reached its goal, or
      the cap was hit). Then `next_obs` holds the true last observation and `obs` the new episode's first;
      elsewhere `obs` equals `next_obs`. The ended world's statistics are in `episodes`.
    - Arrays returned are fresh each step (safe to keep). The world is deterministic; the seed only drives
      the sampler.
    """

    def __init__(self, scenarios: ScenarioSource, n_worlds: int = 8, max_vehicles: int | None = None,
                 obs_mode: str = "grid", max_steps: int = MAX_STEPS, rewards: Rewards = Rewards(),
                 pixels_per_cell: int = 10, seed: int | None = None):
        if isinstance(n_worlds, bool) or not isinstance(n_worlds, int) or n_worlds < 1:
            raise ValueError(f"n_worlds must be a positive integer, got {n_worlds!r}")
        if callable(scenarios) and not isinstance(scenarios, Scenario):
            self._sampler: ScenarioSampler | None = scenarios
            self._fixed: Scenario | None = None
            default_slots = DEFAULT_MAX_VEHICLES
        else:
            self._sampler = None
            self._fixed = load_scenario(scenarios)  # validates a Scenario passed in, too
            default_slots = len(self._fixed.vehicles)
        self.max_vehicles = default_slots if max_vehicles is None else max_vehicles
        if (isinstance(self.max_vehicles, bool) or not isinstance(self.max_vehicles, int)
                or self.max_vehicles < 1):
            raise ValueError(f"max_vehicles must be a positive integer, got {max_vehicles!r}")
        self.n_worlds = n_worlds
        self.n_slots = n_worlds * self.max_vehicles
        self.max_steps = max_steps
        self.rewards = rewards
        self.observer = Observer(obs_mode, pixels_per_cell)
        self.rng = np.random.default_rng(seed)
        self.walls: np.ndarray | None = None
        self.walls = self._draw_task()[0].walls  # one draw, to learn the lot every world must share
        self.obs_shape = self.observer.shape(self.walls)
        self.single_observation_space = self.observer.space(self.walls)
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.episodes: list[GridEpisode] = []
        self.scenario_names: list[str] = []
        self._alive = np.zeros(self.n_slots, dtype=bool)

    def _draw_task(self) -> tuple[GridTask, str]:
        scenario = self._fixed if self._sampler is None else self._sampler(self.rng)
        if not isinstance(scenario, Scenario):
            raise ScenarioError(f"the scenario sampler returned {type(scenario).__name__}, not a Scenario")
        if len(scenario.vehicles) > self.max_vehicles:
            raise ScenarioError(f"scenario {scenario.name!r} has {len(scenario.vehicles)} vehicles, "
                                f"more than max_vehicles={self.max_vehicles}")
        task = GridTask.from_scenario(scenario)
        if (self.walls is not None and task.walls is not self.walls
                and not np.array_equal(task.walls, self.walls)):
            raise ScenarioError(f"sampled scenario {scenario.name!r} has another lot than the first; all "
                                "worlds must share one lot")
        return task, scenario.name

    def _new_episode(self) -> tuple[GridEpisode, str]:
        task, name = self._draw_task()
        return GridEpisode(task, self.rewards, self.max_steps), name

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.episodes, self.scenario_names = [], []
        for _ in range(self.n_worlds):
            episode, name = self._new_episode()
            self.episodes.append(episode)
            self.scenario_names.append(name)
        frames = self.frames()
        self._alive = (frames.present & ~frames.parked).reshape(self.n_slots)
        return self._observe(frames), self._alive.copy()

    def frames(self, worlds: Sequence[int] | None = None) -> GridFrames:
        chosen = self.episodes if worlds is None else [self.episodes[w] for w in worlds]
        return GridFrames.from_episodes(self.walls, chosen, self.max_vehicles)

    def _observe(self, frames: GridFrames) -> np.ndarray:
        obs = self.observer(frames)
        return obs.reshape(-1, *obs.shape[2:])

    def step(self, actions: np.ndarray) -> SlotStep:
        if not self.episodes:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.n_slots,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers of shape ({self.n_slots},), got {actions.dtype} "
                             f"{actions.shape}")
        active = self._alive
        used = actions[active]
        if used.size and (used.min() < 0 or used.max() >= N_ACTIONS):
            raise ValueError(f"actions of alive slots must be in 0..{N_ACTIONS - 1}, got "
                             f"{used.min()}..{used.max()}")
        v = self.max_vehicles
        per_world = np.where(active, actions, STOP).reshape(self.n_worlds, v).tolist()
        reward = np.zeros(self.n_slots, dtype=np.float32)
        terminated = np.zeros(self.n_slots, dtype=bool)
        truncated = np.zeros(self.n_slots, dtype=bool)
        ended = []
        for w, episode in enumerate(self.episodes):
            n = episode.n_vehicles
            result = episode.step(per_world[w][:n])
            rows = slice(w * v, w * v + n)
            reward[rows] = result.rewards
            terminated[rows] = result.reached
            if result.truncated:
                truncated[rows] = result.acted & ~result.reached
            if episode.done:
                ended.append(w)
        frames = self.frames()
        next_obs = self._observe(frames)
        alive = (frames.present & ~frames.parked).reshape(self.n_worlds, v)
        stats = []
        obs = next_obs
        if ended:
            for w in ended:
                old = self.episodes[w]
                stats.append(EpisodeStats(w, self.scenario_names[w], old.returns.copy(),
                                          np.array(old.parked), old.success, old.t))
                self.episodes[w], self.scenario_names[w] = self._new_episode()
            fresh = self.frames(ended)
            obs = next_obs.copy()
            obs.reshape(self.n_worlds, v, *self.obs_shape)[ended] = self.observer(fresh)
            alive[ended] = fresh.present & ~fresh.parked
        self._alive = alive.reshape(self.n_slots)
        return SlotStep(obs, reward, terminated, truncated, active, next_obs, self._alive.copy(),
                        tuple(stats))


OthersPolicy = Callable[[Mapping[str, np.ndarray], np.random.Generator], Mapping[str, int]]


def stop_policy(observations: Mapping[str, np.ndarray], rng: np.random.Generator) -> dict[str, int]:
    """Every other vehicle stops."""
    return {agent: STOP for agent in observations}


def random_policy(observations: Mapping[str, np.ndarray], rng: np.random.Generator) -> dict[str, int]:
    """Every other vehicle takes a uniformly random action."""
    return {agent: int(rng.integers(N_ACTIONS)) for agent in observations}


class ParkingGridEgoEnv(gymnasium.Env):
    """One vehicle (`ego`, default the scenario's first) learns; the others act by `others_policy`.

    `others_policy(observations, rng) -> actions` gets the observations of the other live agents and the env's
    seeded generator, and returns one action per agent. The episode ends when the ego reaches its goal
    (terminated) or at the step cap (truncated); others that reach their goal park there. Observations,
    rewards and infos are the ego's, as in `ParkingGridEnv`; `reset(options={"scenario": s})` switches
    scenario as there (the ego must be one of its vehicles).
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scenario: Scenario | str = "paper-4v", ego: str | None = None,
                 others_policy: OthersPolicy = stop_policy, obs_mode: str = "grid",
                 render_mode: str | None = None, max_steps: int = MAX_STEPS, rewards: Rewards = Rewards(),
                 pixels_per_cell: int = 10):
        self.world = ParkingGridEnv(scenario, obs_mode, None, max_steps, rewards, pixels_per_cell)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.render_mode = render_mode
        self.ego = self.world.possible_agents[0] if ego is None else ego
        if self.ego not in self.world.possible_agents:
            raise ScenarioError(f"ego {self.ego!r} is not a vehicle of scenario "
                                f"{self.world.scenario.name!r}; it has {self.world.possible_agents}")
        self.others_policy = others_policy
        self.observation_space = self.world.observation_space(self.ego)
        self.action_space = self.world.action_space(self.ego)
        self._others_obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        observations, infos = self.world.reset(seed=seed, options=options)
        if self.ego not in observations:
            raise ScenarioError(f"ego {self.ego!r} is not a vehicle of scenario "
                                f"{self.world.scenario.name!r}")
        if self.world.observation_space(self.ego) != self.observation_space:
            raise ScenarioError(f"scenario {self.world.scenario.name!r} has another grid shape than this "
                                f"env's")
        self._others_obs = {a: o for a, o in observations.items() if a != self.ego}
        return observations[self.ego], infos[self.ego]

    def step(self, action):
        others = dict(self.others_policy(self._others_obs, self.np_random))
        missing = set(self._others_obs) - set(others)
        if missing:
            raise ValueError(f"others_policy gave no action for {sorted(missing)}")
        joint = {self.ego: action, **{a: others[a] for a in self._others_obs}}
        observations, rewards, terminations, truncations, infos = self.world.step(joint)
        self._others_obs = {a: observations[a] for a in self.world.agents if a != self.ego}
        return (observations[self.ego], rewards[self.ego], terminations[self.ego], truncations[self.ego],
                infos[self.ego])

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode None; pass render_mode='rgb_array'")
            return None
        return render_global(self.world.frames(), RENDER_PIXELS_PER_CELL)
