"""Plants: what the controllers drive. The closed loop only sees this interface.

A plant holds the true states of all vehicles. Each control period it takes one input per vehicle, advances
by `duration`, and reports the states at sub-samples inside the period (the audit checks margins between
control steps) and any contacts the plant detected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class PlantStep:
    """States at the end of a control period and at `times` inside it (the last sample is the end)."""

    times: np.ndarray  # (S,) absolute times of the sub-samples, ending at the period's end
    states: np.ndarray  # (S, V, 5)
    contacts: dict[tuple[str, str], int] = field(default_factory=dict)  # (body, body) -> contacts seen

    @property
    def final(self) -> np.ndarray:
        return self.states[-1]


class Plant(Protocol):
    vehicle_ids: tuple[str, ...]
    time: float

    def reset(self, states: np.ndarray) -> None: ...

    @property
    def states(self) -> np.ndarray: ...

    def step(self, inputs: np.ndarray, duration: float) -> PlantStep: ...
