"""The simulated plant's settings: a run's `[physics]` (`RunConfig.physics`).

`PlantConfig` is the MuJoCo vehicles' physics (`rlcr.sim.mjcf.VehiclePhysics`: mass, actuator time constants,
collision-box height, physics step) and how densely a plant reports states. The kinematic plant uses only
`samples_per_period`; the audit builds its boxes with the same `collision_height`. Cheap to import (no
MuJoCo), so that settings can be read before MUJOCO_GL is checked.
"""

from __future__ import annotations

from dataclasses import dataclass

from rlcr.core.config import ConfigError
from rlcr.sim.mjcf import VehiclePhysics

MAX_SAMPLES_PER_PERIOD = 1000
"""Most states a plant reports per control period (one every 0.1 ms at the paper's period)."""


@dataclass(frozen=True)
class PlantConfig(VehiclePhysics):
    """The plant the MPC drives: VehiclePhysics's fields (for the MuJoCo plant) and the states reported."""

    samples_per_period: int = 10
    """States the plant reports per control period (one every 10 ms at tau 0.1 s): the driven trajectories
    the audit checks, interpolated further where it samples more densely. With the MuJoCo plant a control
    period must be a whole multiple of this many physics steps."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 1 <= self.samples_per_period <= MAX_SAMPLES_PER_PERIOD:
            raise ConfigError(f"samples_per_period must be 1..{MAX_SAMPLES_PER_PERIOD}, got "
                              f"{self.samples_per_period}")

    def check_period(self, tau: float, plant: str) -> None:
        """ConfigError when `plant` (`mujoco` or `kinematic`) cannot report samples_per_period states in a
        control period of `tau` seconds: MuJoCo's must be a whole multiple of samples_per_period physics
        steps (`MpcConfig` keeps tau finite, in [0.01, 1] s)."""
        if plant != "mujoco":
            return
        steps = round(tau / self.timestep)
        if steps < 1 or abs(steps * self.timestep - tau) > 1e-9 or steps % self.samples_per_period:
            raise ConfigError(f"the control period tau = {tau} s must be a whole multiple of "
                              f"samples_per_period ({self.samples_per_period}) physics steps of timestep "
                              f"{self.timestep} s")
