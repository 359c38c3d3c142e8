"""A new reference for a vehicle that got stuck: problem (9) again, from where it stands, along what is left
of its strategy.

Not in the paper. A vehicle held up by the others falls behind its time-indexed reference; where the way back
onto it is round an obstacle corner (it reached a spot entrance at the wrong angle, say), the MPC's 3 s
horizon cannot see that backing up first pays off, and its tracking cost keeps it still for good. Re-solving
the reference from the measured state gives a manoeuvre that does back up. The vehicle is at rest meanwhile,
so the solve is not part of a control period's budget; it is counted and timed on its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from rlcr.core.config import ConfigError
from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.core.solver import MAX_IPOPT_ITERATIONS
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


@dataclass(frozen=True)
class ReplanConfig:
    """How a stuck vehicle's reference is solved again during a run (`replan_settings`, `Replanner`)."""

    start_slack: float = 0.01
    """Of the room (m) a stuck vehicle has beyond d_min to a neighbour or an obstacle, how much its first
    element leaves unasked, so that the start it is given is strictly feasible for the solver."""
    extra_margin: float = 0.01
    """Distance (m) a replanned reference keeps from obstacles on top of the MPC's node margin, so that the
    MPC can follow it round the corner where the vehicle got stuck."""
    max_iter: int = 300
    """IPOPT iterations per replan solve at most (the run's `ReferenceConfig.solver.max_iter` if lower): a
    wedged start that takes more rarely converges, and the vehicle waits at rest meanwhile."""

    def __post_init__(self) -> None:
        problems = []
        for name in ("start_slack", "extra_margin"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                problems.append(f"{name} must be a finite number >= 0 m, got {value}")
        if not 1 <= self.max_iter <= MAX_IPOPT_ITERATIONS:
            problems.append(f"max_iter must be 1..{MAX_IPOPT_ITERATIONS}, got {self.max_iter}")
        if problems:
            raise ConfigError("ReplanConfig: " + "; ".join(problems))


def replan_settings(config: ReferenceConfig, replan: ReplanConfig, step_duration: float,
                    mpc_obstacle_margin: float) -> ReferenceConfig:
    """The reference settings of replans during a run: the run's step duration (the shared clock, slowed only
    further), and at least the MPC's own node margin (plus `replan.extra_margin`) from obstacles. A replan is
    for a vehicle wedged where the MPC could not follow its reference, often round an obstacle corner that
    the reference cut at `obca_margin`, closer than the MPC keeps. At most `replan.max_iter` iterations: the
    vehicle waits at rest meanwhile."""
    cap = min(config.solver.max_iter, replan.max_iter)
    warm = config.solver.warm_max_iter
    solver = replace(config.solver, max_iter=cap, warm_max_iter=None if warm is None else min(warm, cap))
    return replace(config, step_duration=step_duration, solver=solver,
                   slower_step_durations=tuple(d for d in config.slower_step_durations if d > step_duration),
                   obca_margin=max(config.obca_margin, mpc_obstacle_margin + replan.extra_margin))


@dataclass(frozen=True)
class Replanner:
    """What one vehicle needs to re-solve its own reference: the scenario, its strategy, the reference
    settings, and the other vehicles' references (every vehicle can compute them: the strategy is known to
    all)."""

    scenario: Scenario
    strategy: VehicleStrategy
    config: ReferenceConfig
    others: Mapping[str, Reference] = field(default_factory=dict)
    """The other vehicles' references on the shared clock. The new reference keeps away from them from the
    time of the replan on, as from earlier references (`ReferenceConfig.yield_to_earlier`); without them a
    replan can lead through a neighbour parked at its goal, into the same corner again and again."""
    replan_config: ReplanConfig = field(default_factory=ReplanConfig)
    """The replan settings; the replanner uses `start_slack`, the rest is in `config` (`replan_settings`)."""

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
        step = int(np.clip(np.searchsorted(step_times, reference_time, side="right") - 1,
                           0, len(placements) - 2))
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
        room = min(gaps, default=np.inf) - self.scenario.safety_distance - self.replan_config.start_slack
        return float(np.clip(room, 0.0, margin))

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
