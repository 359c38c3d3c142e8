"""Strategy-guided reference trajectories: problem (9) of the paper, one vehicle at a time.

    solutions = solve_references(scenario, strategy)          # {vehicle id: ReferenceSolution}
    solutions["v1"].reference.sample(times)                    # states (x, y, psi, v, delta) at any times

Bicycle dynamics, state and input limits, the start state at rest, the target box and heading at the end
(speed and steering zero), the strategy-guided sets (8) at the strategy step times, and OBCA (7) against the
obstacles with d_min, discretised by Radau collocation on finite elements and solved by IPOPT (MUMPS).

The problem's layout, variables and constraints are in `reference_problem`; the checks between nodes, and the
check points they add (at most `max_refinements` times, each solve warm started from the last, primal and
dual), in `reference_checks`.

Heading: the strategy's cell headings are unwrapped along the cell sequence from the start heading, and the
target heading is the equivalent (target + 2 pi k) nearest to the last of them, so a vehicle turning from pi
to -pi/2 through the south-west ends at 3 pi / 2. The reference's psi is continuous, not wrapped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from rlcr.core.trajectory import Reference
from rlcr.planning.reference_checks import (
    Clearance,
    clearance_dips,
    hold_dips,
    obstacle_clearance,
    refine_check_points,
    vehicle_clearance,
    vehicle_dips,
)
from rlcr.planning.reference_config import SUCCESS_STATUSES, ReferenceConfig, ReferenceSolveError
from rlcr.planning.reference_problem import (
    Guess,
    Layout,
    build_nlp,
    diagnosis,
    initial_guess,
    nearby_references,
    problem_layout,
    solved_reference,
    violations,
)
from rlcr.scenario import Scenario
from rlcr.strategy.core import Strategy, VehicleStrategy

__all__ = ["SUCCESS_STATUSES", "Clearance", "ReferenceConfig", "ReferenceSolution", "ReferenceSolveError",
           "ReferenceSolveRecord", "obstacle_clearance", "solve_reference", "solve_references",
           "vehicle_clearance"]


@dataclass(frozen=True)
class ReferenceSolveRecord:
    """What the solve cost and chose."""

    vehicle_id: str
    build_s: float  # building the NLP (all rounds)
    solve_s: float  # IPOPT (all rounds)
    wall_s: float  # the whole call, warm start and checks included
    iterations: int  # IPOPT iterations, all rounds
    rounds: int  # solves: 1 + refinements
    status: str
    step_durations: np.ndarray
    n_variables: int
    n_constraints: int
    obstacles_per_step: tuple[tuple[str, ...], ...]
    clearance: float  # smallest exact body-obstacle distance, sampled every check_dt, metres
    yielded_to: tuple[str, ...] = ()  # the earlier references it keeps away from (yield_to_earlier)
    alone_because: str = ""  # why it was solved alone although there were earlier references
    vehicle_clearance: float = math.inf  # smallest exact distance to the earlier references it yielded to, at
    # equal times sampled every check_dt, metres


@dataclass(frozen=True)
class ReferenceSolution:
    reference: Reference
    record: ReferenceSolveRecord



# ---------------------------------------------------------------- entry points


class SolveMemo:
    """The solves of one `solve_references` call (one scenario and strategy), by vehicle, settings (the step
    duration) and the earlier references kept away from (the very objects). Reordering solves many of them
    again with the same inputs (the vehicle solved alone after a failed yield goes first, alone, in the next
    order), and IPOPT, started from the same guess, gives the same answer: each is solved once. Errors are
    remembered too."""

    def __init__(self) -> None:
        self._outcomes: dict[tuple, ReferenceSolution | ReferenceSolveError] = {}
        self._kept: list[dict[str, Reference]] = []  # the references keyed by identity stay alive

    def solve(self, vehicle_id: str, config: ReferenceConfig, earlier: dict[str, Reference],
              compute: Callable[[], ReferenceSolution]) -> ReferenceSolution:
        key = (vehicle_id, config, tuple((v, id(r)) for v, r in earlier.items()))
        if key not in self._outcomes:
            self._kept.append(earlier)
            try:
                self._outcomes[key] = compute()
            except ReferenceSolveError as exc:
                self._outcomes[key] = exc
        outcome = self._outcomes[key]
        if isinstance(outcome, ReferenceSolveError):
            raise outcome
        return outcome


def solve_reference(scenario: Scenario, strategy: VehicleStrategy,
                    config: ReferenceConfig = ReferenceConfig(),
                    earlier: dict[str, Reference] | None = None,
                    alone_if_infeasible: bool = True, memo: SolveMemo | None = None) -> ReferenceSolution:
    """Problem (9) for one vehicle's strategy; raises ReferenceSolveError unless IPOPT solved it and it is
    safe between nodes. With `earlier` references (and `config.yield_to_earlier`), it also keeps away from
    them; if that is infeasible, it is solved alone and the record says why (or, without
    `alone_if_infeasible`, the error is raised). `memo`: solves already made with the same inputs."""
    started = time.perf_counter()
    memo = SolveMemo() if memo is None else memo
    layout = problem_layout(scenario, strategy, config)

    def alone() -> ReferenceSolution:
        return memo.solve(layout.vehicle_id, config, {}, lambda: _solve(scenario, layout, config, started))

    if earlier and config.yield_to_earlier and not config.free_step_durations:
        yielding = replace(layout, others=nearby_references(layout, config, earlier))
        try:
            return memo.solve(layout.vehicle_id, config, earlier,
                              lambda: _solve(scenario, yielding, config, started))
        except ReferenceSolveError as exc:
            if exc.status == "not solved" or not alone_if_infeasible:
                raise
            solution = alone()
            record = replace(solution.record, alone_because=f"{exc.status}: {exc.detail}")
            return ReferenceSolution(solution.reference, record)
    return alone()


def _solve(scenario: Scenario, layout: Layout, config: ReferenceConfig, started: float) -> ReferenceSolution:
    guess = initial_guess(layout, config)
    check_points: dict[int, list[tuple[float, int]]] = {}
    build_s = solve_s = 0.0
    iterations = 0
    for round_ in range(config.max_refinements + 1):
        t0 = time.perf_counter()
        nlp = build_nlp(layout, config, check_points, guess)
        t1 = time.perf_counter()
        result = nlp.solver(x0=nlp.w0, lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg)
        t2 = time.perf_counter()
        build_s, solve_s = build_s + t1 - t0, solve_s + t2 - t1
        stats = nlp.solver.stats()
        iterations += int(stats["iter_count"])
        status = str(stats["return_status"])
        x, g = np.asarray(result["x"]).ravel(), np.asarray(result["g"]).ravel()
        worst = float(violations(nlp, g).max(initial=0.0))
        if status not in SUCCESS_STATUSES or worst > config.constraint_tolerance:
            worst_steps = diagnosis(nlp, g, np.asarray(result["lam_g"]).ravel(), config.constraint_tolerance)
            raise ReferenceSolveError(layout.vehicle_id, status,
                                      f"largest violation {worst:.3g}; {worst_steps}")
        reference = solved_reference(layout, config, nlp, x)
        dips = clearance_dips(layout, reference, config.check_dt, layout.d_min - config.check_tolerance / 2)
        close = vehicle_dips(layout, reference, config)
        held = hold_dips(layout, reference, config)
        if not dips and not close and not held:
            break
        if round_ == config.max_refinements:
            # near-misses of the earlier references' margin are kept; only an obstacle dip or d_min fails
            gap = vehicle_clearance(reference, layout.others, layout.spec, config.check_dt)
            if not dips and gap.distance >= layout.d_min:
                break
            clearance = obstacle_clearance(reference, scenario, config.check_dt) if dips else gap
            raise ReferenceSolveError(layout.vehicle_id, "between-node clearance",
                                      f"after {round_ + 1} solves the body still comes "
                                      f"{clearance.distance:.4f} m from {clearance.obstacle!r} at "
                                      f"t = {clearance.time:.2f} s "
                                      f"(step {int(np.searchsorted(reference.step_times, clearance.time))})")
        refine_check_points(check_points, dips, reference, config.check_dt)
        element_length = config.step_duration / config.elements_per_step
        layout = replace(layout, others=tuple(
            o.with_checks(close.get(o.vehicle_id, []), element_length, layout.spec)
            .with_holds(held.get(o.vehicle_id, []), layout.spec) for o in layout.others))
        duals = {key: (x[lam], x[mu]) for key, (lam, mu) in nlp.dual_index.items()}
        guess = Guess(x[nlp.state_index], x[nlp.input_index], x[nlp.duration_index], duals)
    clearance = obstacle_clearance(reference, scenario, config.check_dt)
    record = ReferenceSolveRecord(
        vehicle_id=layout.vehicle_id, build_s=build_s, solve_s=solve_s, wall_s=time.perf_counter() - started,
        iterations=iterations, rounds=round_ + 1, status=status, step_durations=np.diff(reference.step_times),
        n_variables=len(nlp.w0), n_constraints=len(nlp.lbg),
        obstacles_per_step=tuple(tuple(layout.obstacle_names[m] for m in r) for r in layout.relevant),
        clearance=clearance.distance, yielded_to=tuple(o.vehicle_id for o in layout.others),
        vehicle_clearance=vehicle_clearance(reference, layout.others, layout.spec, config.check_dt).distance)
    return ReferenceSolution(reference, record)


def solve_references(scenario: Scenario, strategy: Strategy, config: ReferenceConfig = ReferenceConfig(),
                     progress: Callable[[int, int], None] | None = None,
                     keep_away_from: dict[str, Reference] | None = None) -> dict[str, ReferenceSolution]:
    """References for every vehicle of a strategy, in the scenario's vehicle order, all with one step
    duration.

    Solved shortest strategy first (ties in scenario order), each keeping away from those before it when
    `config.yield_to_earlier`. The first of `step_duration`, then `slower_step_durations`, at which every
    vehicle's reference solves is used (with free step durations: only `step_duration`'s guess), and where
    some reference could not yield, the first order and duration at which all do (`config.yield_reorders`;
    else the first set with the fewest references solved alone). Vehicles run
    on one clock, so they must agree on the duration: in a distributed deployment that is one round of
    messages ("feasible at Ts?") before anyone moves. `progress(done, total)` is called as vehicles finish.
    `keep_away_from` holds references of vehicles outside the strategy that every vehicle yields to as to an
    earlier one (a replan yields to the others' references).
    Raises the ReferenceSolveError of the last duration tried, noting the durations that failed before it.
    """
    strategy.check_against(scenario)
    ids = scenario.vehicle_ids
    first_order = tuple(sorted(ids, key=lambda v: (strategy.of(v).n_steps, ids.index(v))))
    durations = (config.step_duration,) if config.free_step_durations else (config.step_duration,
                                                                             *config.slower_step_durations)
    error = None
    fewest_alone: tuple[int, dict[str, ReferenceSolution]] | None = None
    memo = SolveMemo()
    for duration in durations:
        step_config = replace(config, step_duration=duration, slower_step_durations=())
        order, orders_tried = first_order, {first_order}
        for _ in range(config.yield_reorders + 1):
            solutions: dict[str, ReferenceSolution] = {}
            try:
                for vid in order:
                    earlier = {**(keep_away_from or {}),
                               **{v: solution.reference for v, solution in solutions.items()}}
                    solutions[vid] = solve_reference(scenario, strategy.of(vid), step_config, earlier,
                                                     memo=memo)
                    if progress is not None:
                        progress(len(solutions), len(ids))
            except ReferenceSolveError as exc:
                if exc.status == "not solved":  # the strategy itself does not fit: no duration helps
                    raise
                error = exc
                break
            alone = [vid for vid in order if solutions[vid].record.alone_because]
            if not alone or config.yield_reorders == 0:
                return {vid: solutions[vid] for vid in ids}
            if fewest_alone is None or len(alone) < fewest_alone[0]:
                fewest_alone = (len(alone), solutions)
            order = (alone[0], *(vid for vid in order if vid != alone[0]))
            if order in orders_tried:
                break  # the reorders go round in a circle
            orders_tried.add(order)
    if fewest_alone is not None:
        return {vid: fewest_alone[1][vid] for vid in ids}
    if len(durations) == 1:
        raise error
    tried = ", ".join(f"{d:g}" for d in durations[:-1])
    raise ReferenceSolveError(error.vehicle_id, error.status, f"{error.detail} (at step duration "
                              f"{durations[-1]:g} s; it also failed at {tried} s)")
