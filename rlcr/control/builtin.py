"""rlcr's own controllers, as factories of the public interface (rlcr.control.controllers), registered by
name like any other package's (the entry points of pyproject.toml): `dmpc`, `tracking` and `replay` here,
`centralized` in rlcr.control.centralized.

- `dmpc`: the paper's distributed MPC, problem (11) (rlcr.control.dmpc), one per vehicle: the default.
- `tracking`: the same MPC without the vehicle-vehicle constraints. Each vehicle tracks its reference and
  avoids only the obstacles; it reads no messages (no shared clock, no replanning against the others): the
  baseline that shows what coordination buys. Where the references alone would collide, it does.
- `replay`: the reference's inputs, open loop (u(step * tau), within the limits); after the reference ends,
  braking to rest with the steering held.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.control.controllers import ControllerContext, ControllerError
from rlcr.control.dmpc import VehicleController
from rlcr.control.output import ControlOutput
from rlcr.core.trajectory import Reference
from rlcr.scenario import Scenario


def _reference_of(name: str, vehicle_id: str, reference: Reference | None) -> Reference:
    if reference is None:
        raise ControllerError(f"controller {name!r} tracks a reference, and vehicle {vehicle_id!r} has none")
    return reference


def dmpc(scenario: Scenario, vehicle_id: str, reference: Reference | None, *,
         context: ControllerContext | None = None) -> VehicleController:
    """The paper's distributed MPC for `vehicle_id`, with the run's MPC settings and the vehicle's
    replanner."""
    context = context or ControllerContext()
    return VehicleController(scenario, vehicle_id, _reference_of("dmpc", vehicle_id, reference), context.mpc,
                             context.replanners.get(vehicle_id), context.dmpc_solvers)


class TrackingController:
    """The distributed MPC of a scenario reduced to its own vehicle: obstacles only, no messages read."""

    def __init__(self, scenario: Scenario, vehicle_id: str, reference: Reference, context: ControllerContext):
        self.vehicle_id = vehicle_id
        self._mpc = VehicleController(scenario.subset([vehicle_id]), vehicle_id, reference, context.mpc,
                                      solvers=context.dmpc_solvers)

    def initial_message(self) -> PredictionMessage:
        return self._mpc.initial_message()

    def step(self, state: np.ndarray, inbox: Mapping[str, PredictionMessage], step: int) -> ControlOutput:
        return self._mpc.step(state, {}, step)


def tracking(scenario: Scenario, vehicle_id: str, reference: Reference | None, *,
             context: ControllerContext | None = None) -> TrackingController:
    """Reference tracking with obstacle avoidance only (see the module docstring)."""
    context = context or ControllerContext()
    return TrackingController(scenario, vehicle_id, _reference_of("tracking", vehicle_id, reference), context)


class ReplayController:
    """The reference's inputs at each period's start, clipped to the limits; braking to rest after its end."""

    def __init__(self, scenario: Scenario, reference: Reference, tau: float):
        self.reference, self.spec, self.tau = reference, scenario.vehicle, tau

    def step(self, state: np.ndarray, inbox: Mapping[str, PredictionMessage], step: int) -> np.ndarray:
        t = step * self.tau
        if t < self.reference.duration:
            u = self.reference.sample_inputs([t])[0]
        else:
            u = np.array([-state[3] / self.tau, 0.0])
        return np.clip(u, [-self.spec.a_max, -self.spec.omega_max], [self.spec.a_max, self.spec.omega_max])


def replay(scenario: Scenario, vehicle_id: str, reference: Reference | None, *,
           context: ControllerContext | None = None) -> ReplayController:
    """The reference's inputs, open loop (see the module docstring)."""
    context = context or ControllerContext()
    return ReplayController(scenario, _reference_of("replay", vehicle_id, reference), context.mpc.tau)
