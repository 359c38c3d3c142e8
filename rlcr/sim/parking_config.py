"""Settings of the MuJoCo parking environments (`rlcr/ParkingMujoco-v0` and `ParkingMujocoParallelEnv`).

Every option of the environments is a field of `ParkingEnvConfig` (or of its reward, `ParkingReward`), with
its default and what it means; the constructors take them as keywords. Options that cannot be used raise
`ConfigError` in one line.

Seeds. With `scenario="random"` every `reset` draws a scenario `random_scenario(random_vehicles, s)` with s
from `seeds`, a half-open range [first, end). Training uses `TRAIN_SEEDS` = [0, 1 000 000), the range rlcr's
grid-world training draws from too; evaluation uses `EVAL_SEEDS` = [61 000 000, 62 000 000), disjoint from
it and from the ranges rlcr's evaluation suites use (10 000 000 - 50 000 000, and random-1000's
60 000 000 - 60 000 999).
`reset(options={"scenario_seed": s})` picks one scenario seed directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

from rlcr.control.mpc_config import MpcConfig
from rlcr.core.config import ConfigError, config_from_table
from rlcr.sim.config import PlantConfig
from rlcr.sim.render import RenderConfig

ENV_ID = "rlcr/ParkingMujoco-v0"
"""The Gymnasium id of the single-agent environment."""
RANDOM = "random"
"""`scenario` value that draws a random scenario at every reset."""
PARKED = "parked"
"""`others` value: the other vehicles stay where they start, as static boxes."""
TRAIN_SEEDS = (0, 1_000_000)
"""Scenario seeds [first, end) for training: those of rlcr's grid-world training (rlcr.rl.config)."""
EVAL_SEEDS = (61_000_000, 62_000_000)
"""Scenario seeds [first, end) for held-out evaluation, disjoint from TRAIN_SEEDS and from the suites'."""
MAX_SEED = 70_000_000
"""Scenario seeds stay below this (rlcr never uses random-scenario seeds at or above it)."""
MAX_SLOTS = 16
"""Most obstacle or vehicle slots an observation holds (a scenario has at most 64 obstacles)."""


@dataclass(frozen=True)
class ParkingReward:
    """The step reward (see `rlcr.sim.parking_obs.goal_reward`):

        r = -(d / position_scale + heading_weight |dpsi| / pi + speed_weight |v| / v_max) ** exponent
            + success_reward [at goal] - collision_penalty [collision] - effort_weight |action|^2 / 2

    d is the rear axle's distance (m) to the target's centre, dpsi the heading error, v the speed; a
    collision is a contact with the ego in the step, a negative exact distance, or the body outside the lot's
    geofence at the end of the step."""

    heading_weight: float = 0.3
    """Weight of the heading error (per pi rad) against the distance (per position_scale m)."""
    speed_weight: float = 0.1
    """Weight of the speed (per v_max) in the goal term: arriving slowly is part of parking."""
    exponent: float = 0.5
    """Power of the weighted goal distance: below 1 it is steep near the goal (highway-env's parking uses
    0.5)."""
    success_reward: float = 1.0
    """Added in the step that ends at the goal (goal box, heading and speed as in the closed loop)."""
    collision_penalty: float = 2.0
    """Subtracted in every step with a collision: more than the goal term of any step in the lot."""
    effort_weight: float = 0.0
    """Weight of the action's squared norm (the action in [-1, 1]^2, halved: at most 1); 0: no effort term."""

    def __post_init__(self) -> None:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        bad = [f"{name} must be a finite number >= 0, got {value!r}" for name, value in values.items()
               if isinstance(value, bool) or not isinstance(value, int | float)
               or not (math.isfinite(value) and value >= 0)]
        if not bad and not 0 < self.exponent <= 4:
            bad.append(f"exponent must be in (0, 4], got {self.exponent}")
        if bad:
            raise ConfigError("ParkingReward: " + "; ".join(bad))


@dataclass(frozen=True)
class ParkingEnvConfig:
    """Every option of the MuJoCo parking environments; the envs take these as constructor keywords."""

    scenario: str = RANDOM
    """The scenario: "random", a new `random_scenario(random_vehicles, seed)` at every reset with the seed
    drawn from `seeds` (by default single-vehicle parking among the parked rows of the paper's lot), or a
    built-in (`paper-4v`), a random one by name (`random-3v-seed42`), a TOML file. The constructors also take
    a `Scenario` object."""
    ego: str = ""
    """The vehicle the single-agent env drives ("": the scenario's first); ignored by the parallel env."""
    random_vehicles: int = 1
    """Vehicles of the random scenarios (scenario "random"): 1 is single-vehicle parking among the parked
    rows."""
    seeds: tuple[int, int] = TRAIN_SEEDS
    """Scenario seeds [first, end) of scenario "random" (TRAIN_SEEDS; EVAL_SEEDS for held-out evaluation)."""
    others: str = "dmpc"
    """What drives the vehicles other than the ego in the single-agent env: "parked" (they stay where they
    start, static boxes like the parked rows), or a controller of the harness by name (rlcr.control.
    controllers: "dmpc", the distributed MPC along references through a strategy of the exact search, which
    avoids the ego through its broadcast prediction; "tracking"; an entry point; module:attribute)."""
    time_limit: float = 40.0
    """Simulated seconds before an episode is truncated (400 steps at tau 0.1 s)."""
    terminate_on_collision: bool = False
    """End the episode (terminated) in a step with a collision; by default the episode goes on (contacts
    are physical: the car is blocked, and pays collision_penalty per step)."""
    nearest_obstacles: int = 3
    """Static boxes (the lot's obstacles) in the observation, nearest first, each with its exact distance
    and nearest point."""
    vehicle_slots: int = 3
    """Other vehicles in the observation, nearest first (padded with zeros when there are fewer)."""
    goal_in_observation: bool = True
    """Put the goal relative to the ego into `observation` (as well as in `desired_goal`). Off for hindsight
    replay, which relabels desired_goal only."""
    goal_speed: float = 0.1
    """Speed (m/s) below which the ego in its target set counts as arrived (ClosedLoopConfig.goal_speed)."""
    goal_heading: float = 0.15
    """Heading error (rad) within which the ego in its target set counts as arrived
    (ClosedLoopConfig.goal_heading)."""
    position_scale: float = 10.0
    """Length (m) positions and distances are divided by in observations and goals: about a third of the
    paper's lot."""
    reward: ParkingReward = field(default_factory=ParkingReward)
    """The reward's weights (ParkingReward)."""
    mpc: MpcConfig = field(default_factory=MpcConfig)
    """The control period tau (s; one env step) and horizon of the broadcast predictions, and the others'
    distributed MPC settings."""
    physics: PlantConfig = field(default_factory=lambda: PlantConfig(samples_per_period=1))
    """The MuJoCo plant's physics (PlantConfig's) and how many states it reports per step: one, the state
    the step ends in (more only make saved videos follow the motion between steps more closely)."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """Picture size and quality of `render()` and `save_video` (fps is the video's)."""

    def __post_init__(self) -> None:
        problems = []
        if not isinstance(self.scenario, str) or not self.scenario:
            problems.append(f"scenario must be a scenario name or file, or {RANDOM!r}, got {self.scenario!r}")
        if not isinstance(self.ego, str):
            problems.append(f"ego must be a vehicle id or '', got {self.ego!r}")
        if not isinstance(self.others, str) or not self.others:
            problems.append(f"others must be {PARKED!r} or a controller name, got {self.others!r}")
        if not _whole(self.random_vehicles) or not 1 <= self.random_vehicles <= 8:
            problems.append(f"random_vehicles must be 1..8, got {self.random_vehicles!r}")
        seeds = self.seeds
        if (not isinstance(seeds, tuple) or len(seeds) != 2 or not all(_whole(s) for s in seeds)
                or not 0 <= seeds[0] < seeds[1] <= MAX_SEED):
            problems.append(f"seeds must be a range (first, end) with 0 <= first < end <= {MAX_SEED}, got "
                            f"{seeds!r}")
        for name in ("nearest_obstacles", "vehicle_slots"):
            value = getattr(self, name)
            if not _whole(value) or not 0 <= value <= MAX_SLOTS:
                problems.append(f"{name} must be 0..{MAX_SLOTS}, got {value!r}")
        for name in ("terminate_on_collision", "goal_in_observation"):
            if not isinstance(getattr(self, name), bool):
                problems.append(f"{name} must be true or false, got {getattr(self, name)!r}")
        positive = {"time_limit": self.time_limit, "position_scale": self.position_scale}
        non_negative = {"goal_speed": self.goal_speed, "goal_heading": self.goal_heading}
        problems += [f"{name} must be a positive finite number, got {value!r}"
                     for name, value in positive.items() if not _number(value) or not value > 0]
        problems += [f"{name} must be a finite number >= 0, got {value!r}"
                     for name, value in non_negative.items() if not _number(value) or not value >= 0]
        for name, kind in (("reward", ParkingReward), ("mpc", MpcConfig), ("physics", PlantConfig),
                           ("render", RenderConfig)):
            if not isinstance(getattr(self, name), kind):
                problems.append(f"{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")
        if not problems and self.time_limit / self.mpc.tau > 1e6:
            problems.append(f"time_limit must be at most a million steps, got {self.time_limit} s")
        if problems:
            raise ConfigError("; ".join(problems))

    @property
    def max_steps(self) -> int:
        """Steps before truncation: time_limit over tau, rounded up."""
        return max(1, math.ceil(self.time_limit / self.mpc.tau - 1e-9))


def _whole(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def env_config(config: ParkingEnvConfig | None, options: dict, where: str) -> ParkingEnvConfig:
    """`config` (default ParkingEnvConfig()) with the keyword `options` in place of its fields; one-line
    ConfigError for an unknown option or a value that cannot be used. Sub-settings (reward, mpc, physics,
    render) are given as instances or as dicts of their fields."""
    base = config if config is not None else ParkingEnvConfig()
    if not isinstance(base, ParkingEnvConfig):
        raise ConfigError(f"{where}: config must be a ParkingEnvConfig, got {type(base).__name__}")
    known = [f.name for f in fields(ParkingEnvConfig)]
    unknown = sorted(k for k in options if k not in known)
    if unknown:
        raise ConfigError(f"{where}: unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
                          f"(options: {', '.join(known)})")
    values = dict(options)
    if isinstance(values.get("seeds"), list):
        values["seeds"] = tuple(values["seeds"])
    subs = {k: v for k, v in values.items() if isinstance(v, dict)}
    if subs:  # dicts of a sub-setting's fields, checked as a settings table is
        base = config_from_table(base, subs, where)
    direct = {k: v for k, v in values.items() if k not in subs}
    try:
        return replace(base, **direct)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
