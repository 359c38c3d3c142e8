"""A new reference for a vehicle that got stuck: problem (9) again, from where it stands, along what is left of
its strategy.

Not in the paper. A vehicle held up by the others falls behind its time-indexed reference; where the way back
onto it is round an obstacle corner (it reached a spot entrance at the wrong angle, say), the MPC's 3 s horizon
cannot see that backing up first pays off, and its tracking cost keeps it still for good. Re-solving the
reference from the measured state gives a manoeuvre that does back up. The vehicle is at rest meanwhile, so
the solve is not part of a control period's budget; it is counted and timed on its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.core.trajectory import Reference
from rlcr.planning.reference import (
    ReferenceConfig,
    ReferenceSolution,
    ReferenceSolveError,
    solve_reference,
    solve_references,
)
from rlcr.scenario import Pose, Scenario
from rlcr.strategy.core import Strategy, VehicleStrategy

START_SLACK = 0.01  # m: of the distance to a neighbour at the start, kept as slack for the solver


REPLAN_EXTRA_MARGIN = 0.01  # m a replanned reference keeps from obstacles on top of the MPC's node margin
REPLAN_MAX_ITER = 300  # IPOPT iterations per replan solve: a wedged start that takes more rarely converges,
# and the vehicle waits at rest meanwhile


def replan_settings(config: ReferenceConfig, step_duration: float, mpc_obstacle_margin: float) -> ReferenceConfig:
    """The reference settings of replans during a run: the run's step duration (the shared clock, slowed only
    further), and at least the MPC's own node margin from obstacles. A replan is for a vehicle wedged where
    the MPC could not follow its reference, often round an obstacle corner that the reference cut at
    `obca_margin`, closer than the MPC keeps. At most REPLAN_MAX_ITER iterations: the vehicle waits at rest
    meanwhile."""
    solver = replace(config.solver, max_iter=min(config.solver.max_iter, REPLAN_MAX_ITER))
    return replace(config, step_duration=step_duration, solver=solver,
                   slower_step_durations=tuple(d for d in config.slower_step_durations if d > step_duration),
                   obca_margin=max(config.obca_margin, mpc_obstacle_margin + REPLAN_EXTRA_MARGIN))


@dataclass(frozen=True)
class Replanner:
    """What one vehicle needs to re-solve its own reference: the scenario, its strategy, the reference settings,
    and the other vehicles' references (every vehicle can compute them: the strategy is known to all)."""

    scenario: Scenario
    strategy: VehicleStrategy
    config: ReferenceConfig
    others: Mapping[str, Reference] = field(default_factory=dict)
    """The other vehicles' references on the shared clock. The new reference keeps away from them from the
    time of the replan on, as from earlier references (`ReferenceConfig.yield_to_earlier`); without them a
    replan can lead through a neighbour parked at its goal, into the same corner again and again."""

    def replan(self, state: np.ndarray, reference: Reference, reference_time: float,
               clock_time: float = 0.0) -> Reference | None:
        """A reference from `state` (taken as at rest) through the strategy's sets from the step that
        `reference_time` of the current `reference` lies in, keeping away from the others' references from
        `clock_time` (the shared clock now) on; None if problem (9) has no solution from there.

        Where it cannot keep away along those sets (wedged against a neighbour's corner, it must back out),
        it starts one strategy step earlier, back to the cells it came from; failing both, it is solved alone
        (from the first start that solves)."""
        placements = self.strategy.placements
        step_times = reference.step_times
        if len(placements) < 2:
            return None
        step = int(np.clip(np.searchsorted(step_times, reference_time, side="right") - 1, 0, len(placements) - 2))
        offset = len(self.strategy.placements) - len(step_times)  # a replanned reference covers the tail only
        others = {v: r.from_time(clock_time) for v, r in self.others.items() if v != self.strategy.vehicle_id}
        # stuck against a neighbour or an obstacle, it may stand inside the margin it would be asked to keep:
        # ask at first only for what it has (never less than d_min), or the first nodes are infeasible
        spec = self.scenario.vehicle
        body = body_corners(state, spec)
        vehicles = [polygon_distance(body, body_corners(r.sample([0.0])[0], spec)) for r in others.values()]
        obstacles = [polygon_distance(body, o.vertices) for o in self.scenario.lot.obstacle_polytopes]
        config = replace(self.config, start_vehicle_margin=self._room(vehicles, self.config.vehicle_margin),
                         start_obca_margin=self._room(obstacles, self.config.obca_margin))
        starts = tuple(dict.fromkeys((step + offset, max(step + offset - 1, 0))))
        for keep_away_from in (others, None):
            for first in starts:
                solution = self._solve(state, placements[first:], config, keep_away_from)
                if solution is not None:
                    return solution.reference
        return None

    def _room(self, gaps: list[float], margin: float) -> float:
        return float(np.clip(min(gaps, default=np.inf) - self.scenario.safety_distance - START_SLACK, 0.0, margin))

    def _solve(self, state: np.ndarray, remaining: tuple, config: ReferenceConfig,
               others: dict[str, Reference] | None) -> ReferenceSolution | None:
        """Problem (9) from `state` along `remaining`: keeping away from `others` at the run's step duration,
        or, with None, alone (at slower step durations too, if need be)."""
        task = replace(self.scenario.task(self.strategy.vehicle_id), start=Pose(*map(float, state[:3])),
                       grid_start=remaining[0])
        scenario = replace(self.scenario, name=f"{self.scenario.name} (replanned)", vehicles=(task,))
        tail = Strategy(scenario.name, "replanned", (VehicleStrategy(task.id, remaining),))
        try:
            if others is None:
                return solve_references(scenario, tail, config)[task.id]
            return solve_reference(scenario, tail.of(task.id), config, others, alone_if_infeasible=False)
        except ReferenceSolveError:
            return None
