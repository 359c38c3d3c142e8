"""A new reference for a vehicle that got stuck: problem (9) again, from where it stands, along what is left of
its strategy.

Not in the paper. A vehicle held up by the others falls behind its time-indexed reference; where the way back
onto it is round an obstacle corner (it reached a spot entrance at the wrong angle, say), the MPC's 3 s horizon
cannot see that backing up first pays off, and its tracking cost keeps it still for good. Re-solving the
reference from the measured state gives a manoeuvre that does back up. The vehicle is at rest meanwhile, so
the solve is not part of a control period's budget; it is counted and timed on its own.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rlcr.planning.reference import ReferenceConfig, ReferenceSolveError, solve_references
from rlcr.planning.trajectory import Reference
from rlcr.scenario import Pose, Scenario
from rlcr.strategy.core import Strategy, VehicleStrategy


@dataclass(frozen=True)
class Replanner:
    """What one vehicle needs to re-solve its own reference: the scenario, its strategy, the reference settings."""

    scenario: Scenario
    strategy: VehicleStrategy
    config: ReferenceConfig

    def replan(self, state: np.ndarray, reference: Reference, reference_time: float) -> Reference | None:
        """A reference from `state` (taken as at rest) through the strategy's sets from the step that
        `reference_time` of the current `reference` lies in; None if problem (9) has no solution from there."""
        placements = self.strategy.placements
        step_times = reference.step_times
        if len(placements) < 2:
            return None
        step = int(np.clip(np.searchsorted(step_times, reference_time, side="right") - 1, 0, len(placements) - 2))
        offset = len(self.strategy.placements) - len(step_times)  # a replanned reference covers the tail only
        remaining = placements[step + offset:]
        task = replace(self.scenario.task(self.strategy.vehicle_id), start=Pose(*map(float, state[:3])),
                       grid_start=remaining[0])
        scenario = replace(self.scenario, name=f"{self.scenario.name} (replanned)", vehicles=(task,))
        tail = Strategy(scenario.name, "replanned", (VehicleStrategy(task.id, remaining),))
        try:
            return solve_references(scenario, tail, self.config)[task.id].reference
        except ReferenceSolveError:
            return None
