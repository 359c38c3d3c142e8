"""The vehicles other than the ego in `rlcr/ParkingMujoco-v0`, driven by a controller of the harness.

At the first reset in a scenario the exact joint search (`rlcr.strategy.search`, with `SEARCH`) gives a
strategy for every vehicle, the ego included, and `solve_references` a reference for each (kept for later
resets in the same scenario). Each other vehicle is then driven by the controller `others` names
(`rlcr.control.controllers`; by default "dmpc", the paper's distributed MPC tracking its reference), guarded
by the harness (`rlcr.control.harness.ControllerUnit`: a controller that raises or misbehaves brakes
instead).

Messages go over a `Bus` as in the closed loop: in period k every controller reads the predictions of
period k - 1 and publishes its own. The ego broadcasts too, so that the distributed MPC avoids it: its
prediction is its action of the period held over the horizon with the vehicle model
(`rlcr.control.harness.broadcast_prediction`); before the first period, standing at its start.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rlcr.control.bus import Bus, PredictionMessage
from rlcr.control.controllers import ControllerContext, find_factory, is_joint
from rlcr.control.harness import ControllerUnit, FaultReport, broadcast_prediction
from rlcr.core.trajectory import Reference
from rlcr.planning.reference import solve_references
from rlcr.planning.reference_config import ReferenceConfig
from rlcr.scenario import Scenario
from rlcr.sim.parking_config import ParkingEnvConfig
from rlcr.sim.parking_world import ParkingWorld
from rlcr.strategy.search import SearchConfig, search_strategy

SEARCH = SearchConfig(body_gap=0.3)
"""The exact search of the others' strategy: the bodies kept 0.3 m apart, not just their cells, as `rlcr run`
does by default (RunConfig.search), so that the references it leads to do not overlap (on paper-4v: 8 s of
reference solves instead of 28)."""


def scenario_references(scenario: Scenario) -> dict[str, Reference]:
    """A reference for every vehicle of the scenario, through the exact search's strategy."""
    strategy = search_strategy(scenario, SEARCH).strategy
    return {v: s.reference for v, s in solve_references(scenario, strategy, ReferenceConfig()).items()}


class OtherDrivers:
    """The other vehicles' controllers and the bus between them and the ego (module docstring)."""

    def __init__(self, world: ParkingWorld, ego: str, config: ParkingEnvConfig):
        self.world, self.ego, self.config = world, ego, config
        self.scenario = world.scenario
        self.others = tuple(v for v in world.ids if v != ego)
        self.name = config.others
        self.tau, self.horizon = config.mpc.tau, config.mpc.horizon
        self.references = scenario_references(self.scenario) if self.others else {}
        self.units: list[ControllerUnit] = []
        self.bus = Bus(world.ids)
        self.faults: list[FaultReport] = []

    def reset(self) -> None:
        """New controllers for a new episode, and their first messages on a fresh bus."""
        self.close()
        context = ControllerContext(self.config.mpc, {}, self.name)
        factory = find_factory(self.name)
        groups = [self.others] if is_joint(factory) else [(v,) for v in self.others]
        self.units = [ControllerUnit(self.name, self.scenario, ids, self.references, replace(context),
                                     factory) for ids in groups if ids]
        self.bus = Bus(self.world.ids)
        self.faults = []
        for unit in self.units:
            for message in unit.initial_messages():
                self.bus.publish(message)
        start = self.world.states[self.world.ids.index(self.ego)]
        self.bus.publish(self._ego_message(start, np.zeros(2), -1))
        self.bus.close_period()

    def _ego_message(self, state: np.ndarray, u: np.ndarray, step: int) -> PredictionMessage:
        states = broadcast_prediction(state, u[None], self.scenario.vehicle, self.tau, self.horizon)
        return PredictionMessage(self.ego, step, step * self.tau, states)

    def inputs(self, ego_input: np.ndarray, step: int) -> dict[str, np.ndarray]:
        """The other vehicles' inputs of period `step`, by id, the ego applying `ego_input` (a, omega)."""
        ids, states = self.world.ids, self.world.states
        measured = {v: states[ids.index(v)].copy() for v in ids}
        inboxes = {v: self.bus.inbox(v) for v in self.others}
        found: dict[str, np.ndarray] = {}
        for unit in self.units:
            outputs, fault = unit.step(measured, inboxes, step)
            if fault is not None:
                self.faults.append(fault)
            for out in outputs:
                self.bus.publish(out.message)
                found[out.vehicle_id] = np.asarray(out.input, dtype=float)
        self.bus.publish(self._ego_message(measured[self.ego], np.asarray(ego_input, dtype=float), step))
        self.bus.close_period()
        return found

    def close(self) -> None:
        for unit in self.units:
            unit.close()
        self.units = []
