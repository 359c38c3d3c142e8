"""`rlcr/ParkingMujoco-v0`: one ego vehicle parks in the MuJoCo lot, contacts real, margins measured exactly.

    import gymnasium, rlcr
    env = gymnasium.make("rlcr/ParkingMujoco-v0", scenario="random", others="parked")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Options are the fields of `rlcr.sim.parking_config.ParkingEnvConfig` as keywords (scenario, ego, others,
seeds, time_limit, reward weights, ...), or `config=ParkingEnvConfig(...)`; `scenario` also takes a
`Scenario`. An option that cannot be used is a one-line `ConfigError`.

- Episode: the ego vehicle (`ego`, default the scenario's first) of a scenario (fixed, or with
  `scenario="random"` one drawn per `reset(seed=...)` from `seeds`: see `parking_config` for the disjoint
  training and evaluation ranges; `reset(options={"scenario_seed": s})` picks one) starts at rest at its
  start (or, with `reset(options={"ego_start": (x, y, psi, v, delta)})`, at that state for one episode) and
  must reach its target set. The other vehicles are `parked` (static boxes, like the parked rows)
  or driven by a controller of the harness (default the distributed MPC along their references, which
  avoids the ego through its broadcast prediction: the ego's last action held over the horizon with the
  vehicle model; `rlcr.sim.parking_others`).
- Action: Box(-1, 1, (2,)), scaled to (a, omega) = action * (a_max, omega_max); one step is one control
  period tau (0.1 s) of the MuJoCo plant (`rlcr.sim.mujoco_plant`), contacts included.
- Observation: a goal-conditioned Dict (`observation`, `achieved_goal`, `desired_goal`; layout in
  `rlcr.sim.parking_obs`), so hindsight experience replay works; `compute_reward(achieved, desired, info)` is
  vectorised over batches and gives exactly the step's reward.
- Reward (`ParkingReward`): r = -(d / s + 0.3 |dpsi| / pi + 0.1 |v| / v_max) ** 0.5 + 1 [success]
  - 2 [collision] - effort_weight |action|^2 / 2, with d the distance (m) of the rear axle to the target's
  centre and s = position_scale (10 m); weights are options.
- `info`: is_success, cost (Safety-Gymnasium: 1.0 when the exact FCL distance fell below d_min, or in
  contact, or outside the geofence), min_distance, contacts, contact_bodies, collision, fence_clearance,
  effort, goal_half_size, scenario, scenario_seed (see `rlcr.sim.parking_world`).
- Termination on success (the closed loop's rule: target box, heading within goal_heading, speed below
  goal_speed) and, with `terminate_on_collision`, on a collision; truncation at `time_limit`.
- `render_mode="rgb_array"`: frames of the off-screen renderer (`rlcr.sim.render`), the targets outlined in
  their vehicles' colours; `save_video(path)` writes the episode so far as mp4.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np

from rlcr.core.config import ConfigError
from rlcr.scenario import Scenario, VehicleSpec, load_scenario, random_scenario
from rlcr.sim.parking_config import ENV_ID, PARKED, RANDOM, ParkingEnvConfig, env_config
from rlcr.sim.parking_obs import action_input, action_space, goal_reward, observation_space
from rlcr.sim.parking_world import ParkingWorld

RENDER_MODES = ("rgb_array",)
RESET_OPTIONS = ("scenario_seed", "ego_start")
"""What `reset(options=...)` takes: the random scenario's seed, and a start state of the ego for this episode
(x, y, psi, v, delta in the lot's frame; default its start in the scenario, at rest), for curricula that
start nearer the goal."""


def start_state(value: Any, where: str) -> np.ndarray | None:
    """The reset option ego_start as a state (5,), or None; one-line ConfigError when it is not 5 finite
    numbers."""
    if value is None:
        return None
    try:
        state = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        state = None
    if state is None or state.shape != (5,) or not np.all(np.isfinite(state)):
        raise ConfigError(f"{where}: reset option ego_start must be 5 finite numbers (x, y, psi, v, delta), "
                          f"got {value!r}")
    return state


def scenario_option(options: dict) -> tuple[dict, Scenario | None]:
    """The options with a `Scenario` object taken out (its name left as `scenario`), and that scenario."""
    scenario = options.get("scenario")
    if not isinstance(scenario, Scenario):
        return options, None
    return {**options, "scenario": scenario.name or "scenario"}, scenario


def fixed_scenario(config: ParkingEnvConfig, given: Scenario | None, where: str) -> Scenario | None:
    """The scenario of every episode, or None for scenario "random"; one-line ConfigError when it cannot be
    loaded."""
    if given is None and config.scenario == RANDOM:
        return None
    try:
        return load_scenario(given if given is not None else config.scenario)
    except ConfigError as exc:
        raise ConfigError(f"{where}: scenario: {exc}") from None


def check_controller(name: str, where: str) -> None:
    """ConfigError (one line) when `name` is neither "parked" nor a controller the harness can find."""
    if name == PARKED:
        return
    from rlcr.control.controllers import find_factory

    try:
        find_factory(name)
    except ConfigError as exc:
        raise ConfigError(f"{where}: others: {exc}") from None


def draw_scenario(config: ParkingEnvConfig, fixed: Scenario | None, rng: np.random.Generator,
                  options: dict | None, world: ParkingWorld | None,
                  where: str) -> tuple[Scenario, int | None]:
    """(the scenario of a new episode, its random seed or None): the fixed one, or a random scenario with
    the reset option scenario_seed or a seed drawn from config.seeds with `rng` (the current world's scenario
    again when it has that seed)."""
    seed = (options or {}).get("scenario_seed")
    if fixed is not None:
        if seed is not None:
            raise ConfigError(f"{where}: reset option scenario_seed needs scenario {RANDOM!r}")
        return fixed, None
    if seed is None:
        seed = int(rng.integers(*config.seeds))
    elif isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ConfigError(f"{where}: reset option scenario_seed must be a whole number, got {seed!r}")
    name = f"random-{config.random_vehicles}v-seed{seed}"
    if world is not None and world.scenario.name == name:
        return world.scenario, int(seed)
    try:
        return random_scenario(config.random_vehicles, int(seed)), int(seed)
    except ConfigError as exc:
        raise ConfigError(f"{where}: scenario_seed: {exc}") from None


def target_outline(scenario: Scenario) -> tuple[np.ndarray, ...]:
    """Each vehicle's target box as a closed path (5, 2), drawn in its colour by the renderer."""
    paths = []
    for v in scenario.vehicles:
        (x0, x1), (y0, y1) = v.target.x_range, v.target.y_range
        paths.append(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]))
    return tuple(paths)


class EpisodeRecord:
    """The states of every vehicle at the plant's sub-samples since reset, for `save_video`."""

    def __init__(self, world: ParkingWorld):
        self.world = world
        self.times: list[np.ndarray] = [np.zeros(1)]
        self.states: list[np.ndarray] = [world.states[:, None].copy()]

    def add(self) -> None:
        step, world = self.world.last_step, self.world
        full = np.repeat(world.states[:, None], len(step.times), axis=1)
        full[world.moving_rows] = np.swapaxes(step.states, 0, 1)
        self.times.append(np.asarray(step.times, dtype=float))
        self.states.append(full)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.times), np.concatenate(self.states, axis=1)


class EpisodePictures:
    """`render()` and `save_video(path)` of the parking envs, from their `world`, `record`, `render_mode` and
    `config`."""

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() without render_mode: make the env with render_mode='rgb_array'")
            return None
        if self.world is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            from rlcr.sim.render import OffscreenRenderer

            self._renderer = OffscreenRenderer(self.world.scenario, self.config.render)
        return self._renderer.render(self.world.states, self.world.time, target_outline(self.world.scenario))

    def save_video(self, path: Any) -> int:
        """Write the episode so far (every vehicle, the plant's sub-samples) as an mp4; the frame count."""
        if self.record is None:
            raise gymnasium.error.ResetNeeded("call reset() before save_video()")
        from rlcr.sim.render import Overlays, render_video

        t, states = self.record.arrays()
        if len(t) < 2:
            raise ValueError("save_video needs at least one step of the episode")
        overlays = Overlays(references=target_outline(self.world.scenario))
        return render_video(self.world.scenario, t, states, path, self.config.render, overlays)

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class ParkingMujocoEnv(EpisodePictures, gymnasium.Env):
    """The single-agent MuJoCo parking env (module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: ParkingEnvConfig | None = None,
                 **options: Any):
        options, given = scenario_option(options)
        self.config = env_config(config, options, ENV_ID)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ConfigError(f"{ENV_ID}: render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._fixed = fixed_scenario(self.config, given, ENV_ID)
        if self._fixed is not None:
            self.ego_of(self._fixed)
        check_controller(self.config.others, ENV_ID)
        self.metadata = {**self.metadata, "render_fps": round(1 / self.config.mpc.tau)}
        self.spec_vehicle = self._fixed.vehicle if self._fixed is not None else VehicleSpec()
        self.observation_space = observation_space(self.config)
        self.action_space = action_space()
        self.world: ParkingWorld | None = None
        self.others = None
        self.record: EpisodeRecord | None = None
        self.scenario_seed: int | None = None
        self.steps = 0
        self._renderer = None

    # ------------------------------------------------------------ episodes

    def ego_of(self, scenario: Scenario) -> str:
        ego = self.config.ego or scenario.vehicle_ids[0]
        if ego not in scenario.vehicle_ids:
            raise ConfigError(f"{ENV_ID}: ego {ego!r} is not a vehicle of scenario {scenario.name!r} (it has "
                              f"{', '.join(scenario.vehicle_ids)})")
        return ego

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        unknown = sorted(set(options or {}) - set(RESET_OPTIONS))
        if unknown:
            raise ConfigError(f"{ENV_ID}: unknown reset option {', '.join(map(str, unknown))} (options: "
                              f"{', '.join(RESET_OPTIONS)})")
        ego_start = start_state((options or {}).get("ego_start"), ENV_ID)
        scenario, self.scenario_seed = draw_scenario(self.config, self._fixed, self.np_random, options,
                                                     self.world, ENV_ID)
        self.ego = self.ego_of(scenario)
        parked = (tuple(v for v in scenario.vehicle_ids if v != self.ego) if self.config.others == PARKED
                  else ())
        if self.world is None or self.world.scenario is not scenario:
            if self.others is not None:
                self.others.close()
                self.others = None
            self.world = ParkingWorld(scenario, self.config, parked)
            self._close_renderer()
        self.world.reset(None if ego_start is None else {self.ego: ego_start})
        if self.config.others != PARKED and len(scenario.vehicles) > 1:
            from rlcr.sim.parking_others import OtherDrivers

            if self.others is None:
                self.others = OtherDrivers(self.world, self.ego, self.config)
            self.others.reset()
        self.steps = 0
        self.record = EpisodeRecord(self.world)
        obs, info = self.world.observe(self.ego)
        info["scenario_seed"] = self.scenario_seed
        return obs, info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        if self.world is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"the action must be 2 finite numbers in [-1, 1], got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        u = action_input(a, self.world.spec)
        inputs = np.zeros((len(self.world.moving), 2))
        inputs[self.world.moving.index(self.ego)] = u
        if self.others is not None:
            for v, others_input in self.others.inputs(u, self.steps).items():
                inputs[self.world.moving.index(v)] = others_input
        self.world.step(inputs)
        self.steps += 1
        self.record.add()
        obs, info = self.world.observe(self.ego, a)
        info["scenario_seed"] = self.scenario_seed
        reward = self.world.reward(obs, info)
        terminated = info["is_success"] or (self.config.terminate_on_collision and info["collision"])
        truncated = not terminated and self.steps >= self.config.max_steps
        return obs, reward, bool(terminated), bool(truncated), info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """The step reward for goals (5,) or batches (B, 5) with their infos (one dict or B of them): the
        same function the step uses, so a relabelled goal is rewarded as that goal would have been."""
        default = self.world.half_size(self.ego) if self.world is not None else np.array([1.25, 1.25])
        return goal_reward(achieved_goal, desired_goal, info, self.config, self.spec_vehicle, default)

    def close(self) -> None:
        self._close_renderer()
        if self.others is not None:
            self.others.close()
            self.others = None
