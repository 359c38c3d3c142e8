"""The kinematic plant: the bicycle model integrated accurately, the simplest plant the closed loop can
drive."""

from __future__ import annotations

import numpy as np

from rlcr.core.dynamics import rk4
from rlcr.core.plant import PlantStep
from rlcr.scenario import Scenario, VehicleSpec


class KinematicPlant:
    """The kinematic bicycle integrated accurately (RK4 on a fine step), with inputs and steering clipped to
    the vehicle's limits as an actuator would; speed and steering saturate at their bounds."""

    def __init__(self, scenario: Scenario, samples_per_period: int = 10, substeps_per_sample: int = 4):
        self.vehicle_ids = scenario.vehicle_ids
        self.spec: VehicleSpec = scenario.vehicle
        self.samples_per_period = samples_per_period
        self.substeps_per_sample = substeps_per_sample
        self.time = 0.0
        self._states = np.stack([v.start.as_state() for v in scenario.vehicles])

    def reset(self, states: np.ndarray) -> None:
        self._states = np.array(states, dtype=float)
        self.time = 0.0

    @property
    def states(self) -> np.ndarray:
        return self._states.copy()

    def step(self, inputs: np.ndarray, duration: float) -> PlantStep:
        u = np.clip(np.asarray(inputs, dtype=float), self.spec.input_lower, self.spec.input_upper)
        h = duration / self.samples_per_period
        z = self._states
        out = []
        for _ in range(self.samples_per_period):
            z = rk4(z, u, h, self.spec.wheelbase, self.substeps_per_sample)
            z[:, 3:] = np.clip(z[:, 3:], self.spec.state_lower[3:], self.spec.state_upper[3:])
            out.append(z.copy())
        self._states = z
        times = self.time + h * np.arange(1, self.samples_per_period + 1)
        self.time += duration
        return PlantStep(times=times, states=np.stack(out))
