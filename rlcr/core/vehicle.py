"""The vehicle: its body and its limits (the same for every vehicle of a scenario)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleSpec:
    """Body and limits of the (identical) vehicles; state (x, y, psi, v, delta) at the rear axle."""

    wheelbase: float = 2.5
    front_overhang: float = 0.8
    rear_overhang: float = 0.6
    width: float = 1.8
    v_min: float = -2.5
    v_max: float = 2.5
    delta_max: float = 0.85
    a_max: float = 1.5
    omega_max: float = 1.0

    @property
    def length(self) -> float:
        return self.rear_overhang + self.wheelbase + self.front_overhang

    @property
    def front_length(self) -> float:
        """Distance from the rear axle to the front bumper."""
        return self.wheelbase + self.front_overhang

    @property
    def body_extents(self) -> tuple[float, float, float, float]:
        """Distances from the rear axle to the front, left, rear and right sides."""
        return (self.front_length, self.width / 2, self.rear_overhang, self.width / 2)

    @property
    def state_lower(self) -> np.ndarray:
        return np.array([-np.inf, -np.inf, -np.inf, self.v_min, -self.delta_max])

    @property
    def state_upper(self) -> np.ndarray:
        return np.array([np.inf, np.inf, np.inf, self.v_max, self.delta_max])

    @property
    def input_lower(self) -> np.ndarray:
        return np.array([-self.a_max, -self.omega_max])

    @property
    def input_upper(self) -> np.ndarray:
        return np.array([self.a_max, self.omega_max])
