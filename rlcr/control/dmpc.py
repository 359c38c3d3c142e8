"""One vehicle's distributed MPC, problem (11): a controller object that holds only its own state, its
reference, its solver and warm start, and the messages it received.

The NLP is built with a parameter vector (rlcr.control.dmpc_program). Its full layout holds K obstacle slots,
filled each period with the obstacles nearest to the predicted path (unused slots parked far away), and one
slot per other vehicle, filled with that vehicle's last broadcast prediction shifted to the current period;
each period solves the program of just the pairs near enough to bind (`MpcConfig.pair_reach`), and keeps the
plan only if the pairs left out keep their margins along it. A warm solver starts from the shifted solution,
duals included; a cold one (IPOPT's own barrier start) serves the first period, the period after a braking
plan, as one retry when the warm solve fails, and for a second start from the reference when a plan costs
too much (RecoveryConfig.restart_cost: a warm start can trap a plan behind a separating line it once
chose). Every solve is timed as the control loop sees it and its status is
checked; a failed solve is replaced by a braking plan, or by the rest of the plan broadcast the period before
where that keeps more clearance (rlcr.control.fallback), counted in the record.

Safety between samples: OBCA requires d_min plus a margin at every node (rlcr.control.clearance); the margin
is hard wherever the guess keeps it and relaxed, per node and solve, only by what the guess lacks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.control.clearance import pass_margins
from rlcr.control.dmpc_program import DmpcSolvers, PairMap, PairSet, fence_gap, pair_gaps, pairs_within
from rlcr.control.fallback import braking_plan
from rlcr.control.faults import held_prediction
from rlcr.control.jam import (
    Yield,
    cornered_by,
    cornered_decision,
    heard_since,
    higher_priority_partners,
    room_reference,
    stuck_beside,
    yield_reference,
)
from rlcr.control.margins import fence_bounds, fenced_ubg, margin_slack
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.mpc_problem import NodeBlocks, ObstacleSlots, dual_guesses
from rlcr.control.output import BUDGET_SPENT, HELD, ControlOutput, SolveRecord
from rlcr.core.dynamics import NU
from rlcr.core.geometry import body_corners
from rlcr.core.trajectory import Reference
from rlcr.planning.replan import Replanner
from rlcr.scenario import Scenario


@dataclass(frozen=True, eq=False)
class _Data:
    """The parameters of one period's problem, for the full program or any of its pairs."""

    state: np.ndarray  # (5,): the measured state, node 0
    z_ref: np.ndarray  # (N, 5): the reference at nodes 1..N
    slots: list[tuple[np.ndarray, np.ndarray]]  # (A, b) per obstacle slot, an unused one parked far away
    slotted: list[tuple[np.ndarray, np.ndarray] | None]  # the same, None for an unused slot
    others: list[np.ndarray]  # (N + 1, 5) per other vehicle: its prediction for this period on
    extra: np.ndarray  # (others, N): extra margin against each other vehicle per node
    fence_ub: np.ndarray | None = None  # (N, fence rows): their upper bounds (margins.fence_bounds)

    def params(self, pairs: PairSet) -> np.ndarray:
        """The parameter vector of the program of `pairs` (dmpc_program.DmpcProgram.nlp's p)."""
        return np.concatenate([self.state, self.z_ref.ravel(),
                               *[self.slots[s][0].ravel() for s in pairs.obstacles],
                               *[self.slots[s][1] for s in pairs.obstacles],
                               *[self.others[j][1:, :3].ravel() for j in pairs.vehicles],
                               self.extra[list(pairs.vehicles)].ravel()])


@dataclass(frozen=True, eq=False)
class _Solution:
    """A plan with its duals, node blocks as produced by the NLP."""

    x: np.ndarray  # (N, x_block)
    lam_x: np.ndarray  # (N, x_block)
    lam_g: np.ndarray  # (N, g_block)
    cost: float = float("nan")  # the objective, for a solution


class VehicleController:
    """Problem (11) for vehicle `vehicle_id` of `scenario`, tracking `reference`."""

    def __init__(self, scenario: Scenario, vehicle_id: str, reference: Reference,
                 config: MpcConfig = MpcConfig(), replanner: Replanner | None = None,
                 solvers: DmpcSolvers | None = None):
        if vehicle_id not in scenario.vehicle_ids:
            raise ValueError(f"vehicle {vehicle_id!r} is not in scenario {scenario.name!r} "
                             f"({list(scenario.vehicle_ids)})")
        if reference.vehicle_id != vehicle_id:
            raise ValueError(f"reference of {reference.vehicle_id!r} given to the controller of "
                             f"{vehicle_id!r}")
        self.vehicle_id = vehicle_id
        self.reference = reference
        self.config = config
        self.replanner = replanner  # re-solves the reference when the vehicle is stuck (resync_after)
        self.solvers = solvers if solvers is not None else DmpcSolvers()  # the vehicles of a loop may share
        self.spec = scenario.vehicle
        self.d_min = scenario.safety_distance
        self.others = tuple(v for v in scenario.vehicle_ids if v != vehicle_id)
        self._obstacles = ObstacleSlots(scenario.lot.obstacle_polytopes, config.obstacle_slots, self.spec,
                                       config.slot_reach)
        self._build(scenario)
        self._guess: _Solution | None = None
        self._guess_is_solution = False  # True when the guess is a shifted optimal solution, duals included
        self._failures = 0  # failed periods in a row (RecoveryConfig.margin_slack, retry_max_periods)
        self._retry_at = 0  # the period of the next solve after failures
        self._warm_at = 0  # the first period that may solve warm again (cold_after_warm_failure)
        self._restart_at = 0  # the first period a costly plan may be solved again from the reference
        self._restart_wait = config.recovery.restart_every  # periods from one restart to the next
        # the inputs of the plan broadcast last period; a failed solve may go on with them
        # (rlcr.control.fallback)
        self._broadcast_inputs = np.zeros((0, NU))
        self._held = 0.0  # s the shared clock has been held back from step * tau (ClockConfig.slow_lag)
        self._offset = 0.0  # s of the shared clock at which this vehicle's reference starts (resync_after)
        self._lag = 0.0  # m off the reference point at the last period, broadcast for the shared clock
        self._recent: list[np.ndarray] = []  # positions of the last periods, for the stuck test
        # s standing still before the stuck test fires (RecoveryConfig.resync_backoff)
        self._patience = config.recovery.resync_after
        self._unstuck_at: np.ndarray | None = None  # where it stood when the stuck test last fired
        self._order = scenario.vehicle_ids  # the jam priority: the first vehicle has the right of way
        self._targets = {task.id: task.target for task in scenario.vehicles}
        self._yield: Yield | None = None  # giving way in a jam (rlcr.control.jam)
        self._cornered: tuple[str, ...] = ()  # partners it has no room to back off for (JamConfig.min_room)
        self._cornered_since: int | None = None  # the first period its messages said so
        self._stale: set[tuple[str, int]] = set()  # pairs ("o", slot) or ("v", vehicle) left out of the last
        # solve: their duals in the guess are not a solution's, and are guessed afresh when they join

    # ------------------------------------------------------------ problem

    def _build(self, scenario: Scenario) -> None:
        """The full program (every slot, every other vehicle): its layout holds guesses and solutions."""
        self._fence = scenario.lot.geofence if self.config.geofence else None
        self._all_pairs = PairSet(tuple(range(self._obstacles.n_slots)), tuple(range(len(self.others))))
        _, full = self._program(len(self._all_pairs.obstacles), len(self._all_pairs.vehicles))
        self._nodes, self._layout = full.nodes, full.layout
        # per pair set solved: its program's key, node blocks and map into the full layout
        self._maps: dict[PairSet, tuple[tuple, NodeBlocks, PairMap]] = {}

    def _program(self, n_obstacles: int, n_vehicles: int, fenced: bool = True):
        return self.solvers.program(self.spec, self.d_min, self._fence if fenced else None, self.config,
                                    self._obstacles.rows, n_obstacles, n_vehicles)

    # ------------------------------------------------------------ messages

    def initial_message(self) -> PredictionMessage:
        """Algorithm 1, lines 9-10: N + 1 states sampled from the reference, labelled as made at period -1."""
        N, tau = self.config.horizon, self.config.tau
        times = np.clip((np.arange(N + 1) - 1) * tau, 0.0, None)
        return PredictionMessage(self.vehicle_id, -1, -tau, self.reference.sample(times))

    # ------------------------------------------------------------ control

    def step(self, state: np.ndarray, inbox: dict[str, PredictionMessage], step: int) -> ControlOutput:
        """Problem (11) at period `step` from the measured `state`, against the other vehicles' messages."""
        start, built_before = time.perf_counter(), self.solvers.build_s
        cfg, N = self.config, self.config.horizon
        self.solvers.budget.left = cfg.recovery.period_max_iter
        state = np.asarray(state, dtype=float)
        missing = [j for j in self.others if j not in inbox]
        if missing:
            raise ValueError(f"vehicle {self.vehicle_id!r} at period {step} has no prediction from {missing}")
        # (N + 1, 5) each, entry k for period step + k; an old prediction (lost or late messages) is held and
        # inflated by how far the other could have gone, or, its sender having lost the bus, held at rest
        held = [held_prediction(inbox[j], step, self.spec, cfg.tau, cfg.link.lost_after) for j in self.others]
        others = [states for states, _ in held]
        ages = [inbox[j].age(step) for j in self.others]
        inflation = np.array([margin for _, margin in held])
        rate = self._clock_rate(inbox, step)
        now, unstuck, replan_s = self._reference_time(state, step, inbox)
        if self._yield is not None:  # backing off along the reference, or holding where it backed off to
            clock = step * cfg.tau - self._held
            times = self._yield.node_times(clock, cfg.tau, N)
            z_ref = yield_reference(self.reference, times, self._yield.to_time)[0]
            self._lag = self._off_reference(state, self.reference.sample([now])[0])
        else:
            times = now + rate * np.arange(1, N + 1) * cfg.tau  # the clock's time at each node, today's rate
            samples = self.reference.sample(np.concatenate([[now], times]))
            z_ref = samples[1:]
            self._lag = self._off_reference(state, samples[0])
        self._held += (1.0 - rate) * cfg.tau
        warm = self._guess is not None and self._guess_is_solution and step >= self._warm_at
        guess = self._guess or self._reference_guess(times)
        path = guess.x[:, self._layout.vehicle.z]
        nodes = np.vstack([state, path])
        overflow = self._obstacles.assign(nodes)
        self._mark_stale(guess)
        extra = np.repeat(inflation[:, None], N, axis=1)  # (others, N)
        if cfg.pass_margin and others:
            extra += pass_margins(nodes, np.array(others), self.spec)
        data = _Data(state, z_ref, [self._obstacles.polytope(s) for s in range(self._obstacles.n_slots)],
                     [None if i is None else self._obstacles.polytopes[i] for i in self._obstacles.slots],
                     others, extra, fence_bounds(path, self._fence, self.spec, cfg.obstacle_margin(self.spec),
                                                 cfg.relax_threshold))
        # failed again and again at rest: hold the braking plan a while before the next try. Not while moving:
        # a held braking plan follows its steering, which may lead towards an obstacle
        n_pairs = 0
        if step < self._retry_at and abs(state[3]) <= cfg.recovery.hold_speed:
            sol, status, success, iterations = None, HELD, False, 0
        else:
            ubx = partial(self._margin_slack, path, others, extra, self._failures > 0)
            sol, status, success, iterations, n_pairs = self._solve(warm, guess, data, ubx)
            if warm and not success:  # the shifted solution was a poor start: one more try from IPOPT's own
                self._warm_at = step + 1 + cfg.recovery.cold_after_warm_failure
                cold = _Solution(guess.x, np.zeros_like(guess.lam_x), np.zeros_like(guess.lam_g))
                ubx = partial(self._margin_slack, path, others, extra, True)
                sol, status, success, more, n_pairs = self._solve(False, cold, data, ubx)
                iterations += more
            if success and self._restart_due(step, sol):
                sol, more, restart_pairs = self._restart_from_reference(sol, times, data, ubx)
                iterations += more
                self._restart_after(step, helped=restart_pairs is not None)
                n_pairs = n_pairs if restart_pairs is None else restart_pairs
            self._failures = 0 if success else self._failures + 1
            if self._failures:
                self._retry_at = step + min(2 ** (self._failures - 1), cfg.recovery.retry_max_periods)
        if success:
            plan_states = np.vstack([state, sol.x[:, self._layout.vehicle.z]])
            plan_inputs = sol.x[:, self._layout.vehicle.u].copy()
            self._guess = self._shifted(sol)
            self._guess_is_solution = True
        else:
            plan = braking_plan(state, self.spec, cfg.tau, N, self._obstacles.active_vertices(), others,
                                self._broadcast_inputs[1:])
            plan_states, plan_inputs = plan.states, plan.inputs
            self._guess = self._plan_guess(plan.states[1:], plan.inputs, shift=True)
            self._guess_is_solution = False
        self._broadcast_inputs = plan_inputs
        stuck = self._unstuck_at is not None or self._yield is not None
        message = PredictionMessage(self.vehicle_id, step, step * cfg.tau, plan_states, self._lag, stuck,
                                    cornered=self._cornered)
        stale_note = ", ".join(f"{j} {a} periods +{e:.2f} m"
                               for j, a, e in zip(self.others, ages, inflation) if e > 0)
        build_s = self.solvers.build_s - built_before
        wall_time = time.perf_counter() - start - replan_s - build_s
        record = SolveRecord(self.vehicle_id, step, wall_time, iterations, status, success, not success,
                             overflow, n_pairs, stale_note, unstuck, replan_s, build_s, self._lag, rate)
        return ControlOutput(self.vehicle_id, plan_inputs[0].copy(), plan_inputs, message, record)

    def _clock_rate(self, inbox: dict[str, PredictionMessage], step: int) -> float:
        """How fast the shared clock runs this period, 0..1 (ClockConfig.slow_lag), from the largest lag
        broadcast in the period before. A message older than ClockConfig.message_age holds no clock: its
        sender may have fallen silent."""
        cfg = self.config
        if cfg.clock.slow_lag is None:
            return 1.0
        clock = cfg.clock
        lags = [self._lag, *(m.lag for m in inbox.values() if m.age(step) * cfg.tau <= clock.message_age)]
        return float(np.clip((clock.stop_lag - max(lags)) / (clock.stop_lag - clock.slow_lag), 0.0, 1.0))

    def _off_reference(self, state: np.ndarray, point: np.ndarray) -> float:
        """How far (m) the rear or the front axle is from the reference point `point` (x, y, psi, ...)."""
        axle = self.spec.wheelbase * np.array([np.cos(point[2]) - np.cos(state[2]),
                                               np.sin(point[2]) - np.sin(state[2])])
        rear = point[:2] - state[:2]
        return float(max(np.hypot(*rear), np.hypot(*(rear + axle))))

    def _reference_time(self, state: np.ndarray, step: int,
                        inbox: dict[str, PredictionMessage] | None = None) -> tuple[float, str, float]:
        """The reference time of period `step`: the shared clock (step * tau in the paper, less the time it
        was held) less the shared time at which this vehicle's reference starts. Stuck (`resync_after`) in a
        jam with a vehicle of higher priority, it yields (rlcr.control.jam); otherwise it gets a new
        reference from its replanner, starting now; without one, or if that fails, its reference goes back to
        the point nearest its state. Returns the time, a note of what was done, and the seconds spent
        replanning."""
        cfg, rec = self.config, self.config.recovery
        clock = step * cfg.tau - self._held
        inbox = inbox or {}
        if self._yield is not None:
            # cornered, it gives way only until the partners it gives way to have heard so: they yield then
            heard = set(self._yield.partners) <= set(self._cornered) and heard_since(
                self.vehicle_id, self._cornered, self._cornered_since, inbox)
            if not self._yield.over(clock) and not heard:
                return self._yield.reference_time(clock), "", 0.0
            # given way: on along the reference from the point it backed off to, with patience as at first
            self._offset = clock - self._yield.reference_time(clock)
            self._yield, self._recent, self._patience = None, [], rec.resync_after
            self._guess, self._guess_is_solution = None, False
            note = "jam: cornered, its partners heard so: " if heard else "jam: "
            return clock - self._offset, note + "goes on along its reference", 0.0
        now = clock - self._offset
        room = self._make_room(state, step, inbox, clock, now)
        if room:
            return 0.0, room, 0.0
        if rec.resync_after is None:
            return now, "", 0.0
        if self._unstuck_at is not None and np.hypot(*(state[:2] - self._unstuck_at)) >= rec.resync_lag:
            self._patience, self._unstuck_at = rec.resync_after, None  # it got away: patience as at first
            self._cornered, self._cornered_since = (), None
        window = round(self._patience / cfg.tau)
        self._recent = [*self._recent, state[:2].copy()][-(window + 1):]
        if len(self._recent) <= window:
            return now, "", 0.0
        # net, like the closed loop's deadlock test: a vehicle rocking to and fro in place is stuck too
        moved = float(np.hypot(*(self._recent[0] - state[:2])))
        if moved >= rec.resync_motion:
            return now, "", 0.0
        lag = self._off_reference(state, self.reference.sample([now])[0])
        # at rest after its reference ended, near its end but not at its goal (a heading off, say): stuck too
        short = (rec.stuck_off_goal and now >= self.reference.duration
                 and not self._targets[self.vehicle_id].contains(state, cfg.jam.arrived_heading))
        if lag <= rec.resync_lag and not short:
            return now, "", 0.0
        what = f"stuck {lag:.2f} m behind" if lag > rec.resync_lag else "stuck short of its goal"
        self._recent = []
        # until it gets resync_lag away from here, it waits longer before the next try
        self._patience = min(self._patience * rec.resync_backoff, rec.resync_max_after)
        self._unstuck_at = state[:2].copy()
        # the warm start is the stuck plan itself (wedged against a corner, say): start from the reference
        self._guess, self._guess_is_solution = None, False
        times = np.arange(0.0, now + cfg.tau / 2, cfg.tau)
        samples = self.reference.sample(times)
        # nearest in position, with a heading mismatch counted as the front axle's displacement
        heading_gap = self.spec.wheelbase * np.abs(np.sin((samples[:, 2] - state[2]) / 2)) * 2
        nearest = float(times[np.argmin(np.hypot(*(samples[:, :2] - state[:2]).T) + heading_gap)])
        partners = () if not cfg.jam.enabled else higher_priority_partners(
            self.vehicle_id, state, inbox, step, self._order, self._targets, self.spec, cfg.tau,
            cfg.jam, cfg.link.lost_after)
        # with too little of its reference behind it to back off, it asks them to yield (JamConfig.min_room)
        since = self._cornered_since if partners == self._cornered else None
        self._cornered, self._cornered_since, keeps = cornered_decision(
            partners, min(cfg.jam.back_off, nearest), since, step, self.vehicle_id, inbox, cfg.jam)
        if keeps:
            what, partners = f"{what}, cornered: keeps the right of way", ()
        if cfg.jam.enabled and cfg.jam.min_room is not None:
            partners = tuple(sorted({*partners, *cornered_by(self.vehicle_id, inbox)}))
        if partners:
            self._yield = Yield.begin(partners, clock, nearest, cfg.jam)
            back = nearest - self._yield.to_time
            return nearest, (f"{what}, in a jam: yields to {', '.join(partners)}, backs off {back:.1f} s "
                             "of its reference"), 0.0
        started = time.perf_counter()
        replanner = self.replanner
        fresh = None if replanner is None else replanner.replan(state, self.reference, nearest, clock)
        replan_s = time.perf_counter() - started
        if fresh is not None:
            self.reference, self._offset = fresh, clock
            return 0.0, f"{what}: new reference from here", replan_s
        self._offset += now - nearest
        note = "replan failed, " if self.replanner is not None else ""
        return nearest, f"{what}: {note}clock set back {now - nearest:.1f} s", replan_s

    def _make_room(self, state: np.ndarray, step: int, inbox: dict[str, PredictionMessage], clock: float,
                   now: float) -> str:
        """Parked on its goal (its reference over, at rest in its target set) beside a vehicle stuck there, it
        takes a reference out of the way and back (rlcr.control.jam.room_reference), starting now. Returns
        what was done, or ""."""
        cfg, jam = self.config, self.config.jam
        if (not jam.enabled or now < self.reference.duration or abs(state[3]) > jam.standing_speed
                or not self._targets[self.vehicle_id].contains(state, jam.arrived_heading)):
            return ""
        stuck = stuck_beside(self.vehicle_id, state, inbox, step, self._targets, self.spec, cfg.tau, jam)
        if not stuck:
            return ""
        bodies = [body_corners(inbox[v].shifted(step)[0, :3], self.spec) for v in stuck]
        room = room_reference(self.vehicle_id, state, bodies, self.spec, jam, cfg.tau)
        if room is None:
            return ""
        self.reference, self._offset = room, clock
        self._recent, self._patience, self._unstuck_at = [], cfg.recovery.resync_after, None
        self._guess, self._guess_is_solution = None, False
        return (f"parked beside {', '.join(stuck)}, stuck: makes room, {jam.room_distance:g} m out and back "
                f"after {jam.hold:g} s")

    def _solve(self, warm: bool, guess: _Solution, data: _Data,
               ubx: Callable[[PairSet], np.ndarray]) -> tuple[_Solution | None, str, bool, int, int]:
        """Problem (11) from `guess` (warm: from its duals too) with the pairs near enough to bind along the
        guess, more joining while the plan leaves a pair outside short of its margin (see
        rlcr.control.dmpc_program); with `MpcConfig.pair_reach` None, with every pair. `ubx(pairs)` gives the
        variables' upper bounds, margin slacks set for those pairs (_margin_slack). Returns the solution
        in the full layout (None when unusable), the status, whether it is usable, the iterations spent and
        the pairs of the last solve."""
        cfg, reach = self.config, self.config.pair_reach
        path = guess.x[:, self._layout.vehicle.z]
        pairs = self._all_pairs if reach is None else pairs_within(
            *self._gaps(path, data), reach, self._fence_gap(data, path), cfg.fence_reach)
        iterations, stale = 0, set(self._stale)
        while True:
            guess = self._wake(guess, data, pairs)
            sol, status, usable, its = self._solve_pairs(warm, guess, data, ubx(pairs), pairs)
            iterations += its
            if not usable or pairs == self._all_pairs:
                break
            plan = sol.x[:, self._layout.vehicle.z]
            grown = pairs | pairs_within(*self._gaps(plan, data), 0.0, self._fence_gap(data, plan), 0.0)
            if grown == pairs:
                break
            pairs = grown
        if usable:
            self._stale = self._all_pairs.keys() - pairs.keys()
        else:
            self._stale = stale  # the guesses woken for this solve go with it
        return (sol if usable else None), status, usable, iterations, len(pairs)

    def _gaps(self, path: np.ndarray, data: _Data) -> tuple[np.ndarray, np.ndarray]:
        """Each pair's distance beyond its constraint along the plan `path` (N, 5) (pair_gaps)."""
        cfg = self.config
        return pair_gaps(np.vstack([data.state, path]), data.slotted, data.others, data.extra, self.spec,
                         self.d_min, cfg.obstacle_margin(self.spec), cfg.vehicle_margin(self.spec))

    def _fence_gap(self, data: _Data, path: np.ndarray) -> float:
        """How far `path` keeps inside the fence's rows; -inf (rows in every solve) if unused or unfenced."""
        cfg = self.config
        if cfg.fence_reach is None or self._fence is None:
            return -np.inf
        margin = cfg.obstacle_margin(self.spec)
        return fence_gap(np.vstack([data.state, path]), self._fence, self.spec, margin)

    def _solve_pairs(self, warm: bool, guess: _Solution, data: _Data, ubx: np.ndarray,
                     pairs: PairSet) -> tuple[_Solution, str, bool, int]:
        """One solve of the program of `pairs`, picked out of and written back into the full layout (the
        pairs left out keep the guess's values, their multipliers zero)."""
        if pairs not in self._maps:
            key, program = self._program(len(pairs.obstacles), len(pairs.vehicles), pairs.fence)
            self._maps[pairs] = key, program.nodes, PairMap.of(self._layout, program.layout, pairs,
                                                               program.nodes), program.layout.vehicle.geofence
        key, nodes, where, fence_rows = self._maps[pairs]
        full, sub = where.full_columns, where.columns

        def pick(blocks: np.ndarray, size: int, to: np.ndarray, of: np.ndarray) -> np.ndarray:
            out = np.zeros((len(blocks), size))
            out[:, to] = blocks[:, of]
            return out.ravel()

        x0 = pick(guess.x, nodes.x_block, sub, full)
        lam_x0 = pick(guess.lam_x, nodes.x_block, sub, full)
        lam_g0 = pick(guess.lam_g, nodes.g_block, where.rows, where.full_rows)
        ub = pick(self._nodes.blocks(ubx, "x"), nodes.x_block, sub, full)
        solved = self.solvers.solve(key, warm, x0=x0, lam_x0=lam_x0, lam_g0=lam_g0, p=data.params(pairs),
                                    lbx=nodes.lbx, ubx=ub, lbg=nodes.lbg,
                                    ubg=fenced_ubg(nodes, fence_rows, data.fence_ub))
        if solved is None:
            return guess, BUDGET_SPENT, False, 0
        raw, stats = solved
        status = str(stats["return_status"])
        usable = bool(stats["success"]) and status in self.config.solver.success_statuses
        x, lam_x = guess.x.copy(), np.zeros_like(guess.lam_x)
        lam_g = np.zeros_like(guess.lam_g)
        x[:, full] = nodes.blocks(raw["x"].full().ravel(), "x")[:, sub]
        lam_x[:, full] = nodes.blocks(raw["lam_x"].full().ravel(), "x")[:, sub]
        lam_g[:, where.full_rows] = nodes.blocks(raw["lam_g"].full().ravel(), "g")[:, where.rows]
        return _Solution(x, lam_x, lam_g, float(raw["f"])), status, usable, int(stats["iter_count"])

    def _wake(self, guess: _Solution, data: _Data, pairs: PairSet) -> _Solution:
        """The guess with fresh dual guesses for the pairs of `pairs` left out of the last solve."""
        slots = [s for s in pairs.obstacles if ("o", s) in self._stale]
        vehicles = [j for j in pairs.vehicles if ("v", j) in self._stale]
        if not slots and not vehicles:
            return guess
        self._stale -= {("o", s) for s in slots} | {("v", j) for j in vehicles}
        path = guess.x[:, self._layout.vehicle.z]
        return self._guess_duals(guess, data.state, path, data.others, slots, vehicles)

    def _restart_due(self, step: int, sol: _Solution) -> bool:
        """Whether the solved plan costs so much (RecoveryConfig.restart_cost) that a start from the reference
        is tried: at most every restart_every periods, less often while restarts give no cheaper plan."""
        rec = self.config.recovery
        if rec.restart_cost is None:
            return False
        if sol.cost <= rec.restart_cost:
            self._restart_wait = rec.restart_every
            return False
        return step >= self._restart_at

    def _restart_after(self, step: int, helped: bool) -> None:
        """The next restart's period after one at `step`: the wait grows by restart_backoff (up to
        restart_max_every) if the restart gave no cheaper plan, and is restart_every again if it did."""
        rec = self.config.recovery
        if helped:
            self._restart_wait = rec.restart_every
        else:
            grown = math.ceil(self._restart_wait * rec.restart_backoff)
            self._restart_wait = min(grown, rec.restart_max_every)
        self._restart_at = step + self._restart_wait

    def _restart_from_reference(self, sol: _Solution, times: np.ndarray, data: _Data,
                                ubx: Callable[[PairSet], np.ndarray]) -> tuple[_Solution, int, int | None]:
        """The same problem solved cold from the reference (nodes at `times`); returns the plan kept, the
        cheaper one, the iterations spent and the restart's pairs (None when its plan is not kept). Kept
        only if no obstacle outside the slots comes within reach of its path (the slots were filled for the
        warm plan's path; the swept lines hold for slotted ones only)."""
        path, inputs = self._reference_nodes(times)
        guess = _Solution(self._primal(path, inputs),
                          np.zeros((self._nodes.n_nodes, self._nodes.x_block)),
                          np.zeros((self._nodes.n_nodes, self._nodes.g_block)))
        # no duals yet: every pair's are guessed as it joins the solve
        stale, self._stale = self._stale, self._all_pairs.keys()
        alt, _, success, iterations, pairs = self._solve(False, guess, data, ubx)
        if not success or alt.cost >= sol.cost:
            self._stale = stale  # the warm plan is kept, and with it its pairs' duals
            return sol, iterations, None
        plan = alt.x[:, self._layout.vehicle.z]
        if not self._obstacles.covers(np.vstack([data.state, plan])):
            self._stale = stale
            return sol, iterations, None
        return alt, iterations, pairs

    def _margin_slack(self, path: np.ndarray, others: list[np.ndarray], extra: np.ndarray,
                      recovering: bool = False, pairs: PairSet | None = None) -> np.ndarray:
        """Upper bounds of the variables, each node's margin slack set from the guess for the `pairs`
        (default every pair; rlcr.control.margins.margin_slack)."""
        return margin_slack(path, others, extra, self._all_pairs if pairs is None else pairs, self._nodes,
                            self._layout, self._obstacles, self.spec, self.d_min, self.config, recovering)

    # ------------------------------------------------------------ warm start

    def _shifted(self, sol: _Solution) -> _Solution:
        """Algorithm 1, line 16: the solution one period ahead; the new last node repeats the old last pose
        (like the shifted predictions of the others) with zero input.

        It does not coast on: a coasted node can lie inside an obstacle's margin, the margin is then relaxed
        there, and period by period the relaxation creeps forward to the first node.
        """
        last = sol.x[-1].copy()
        last[self._layout.vehicle.u] = 0.0
        shift = NodeBlocks.shift
        return _Solution(shift(sol.x, last), shift(sol.lam_x), shift(sol.lam_g))

    def _primal(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Node blocks holding a plan's inputs and states (nodes 1..N), every dual zero."""
        x = np.zeros((self._nodes.n_nodes, self._nodes.x_block))
        x[:, self._layout.vehicle.u], x[:, self._layout.vehicle.z] = inputs, states
        return x

    def _plan_guess(self, states: np.ndarray, inputs: np.ndarray, shift: bool) -> _Solution:
        """A primal guess from a plan (nodes 1..N); duals to be guessed as the pairs join (_mark_stale)."""
        x = self._primal(states, inputs)
        guess = _Solution(x, np.zeros_like(x), np.zeros((self._nodes.n_nodes, self._nodes.g_block)))
        self._obstacles.reset()  # all duals must be guessed again
        return self._shifted(guess) if shift else guess

    def _reference_guess(self, times: np.ndarray) -> _Solution:
        states, inputs = self._reference_nodes(times)
        return self._plan_guess(states, inputs, shift=False)

    def _reference_nodes(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The reference's states at the nodes' `times` and the inputs that lead to them; while yielding,
        the way back along it (rlcr.control.jam.yield_reference)."""
        if self._yield is not None:
            return yield_reference(self.reference, times, self._yield.to_time)
        return self.reference.sample(times), self.reference.sample_inputs(times - self.config.tau)

    def _mark_stale(self, guess: _Solution) -> None:
        """Newly filled obstacle slots and, on a cold start (a guess without duals), every pair need dual
        guesses from the path's geometry: _wake makes them when the pair joins a solve."""
        if not np.any(guess.x[:, self._layout.duals]):
            self._stale |= self._all_pairs.keys()
        else:
            self._stale |= {("o", s) for s in self._obstacles.fresh}

    def _guess_duals(self, guess: _Solution, state: np.ndarray, path: np.ndarray, others: list[np.ndarray],
                     slots, vehicles) -> _Solution:
        """The guess with dual guesses from the path's geometry for the obstacle `slots` and the other
        `vehicles` (indices), their multipliers zero."""
        x, lam_x, lam_g = guess.x.copy(), guess.lam_x.copy(), guess.lam_g.copy()
        previous = np.vstack([state, path[:-1]])  # the body before each node: the swept-line duals
        for s in slots:
            slot, polytope = self._layout.obstacles[s], self._obstacles.polytope(s)
            x[:, slot.lam], x[:, slot.mu] = dual_guesses(path, self.spec, polytope)
            x[:, slot.lam_prev] = dual_guesses(previous, self.spec, polytope)[0]
            lam_x[:, slot.columns] = 0.0  # multipliers of the previous obstacle mean nothing here
            lam_g[:, slot.constraint_rows] = 0.0
        for j in vehicles:
            pair = self._layout.vehicles[j]
            x[:, pair.lam], x[:, pair.mu] = dual_guesses(path, self.spec, others[j][1:])
            lam_x[:, pair.columns] = 0.0
            lam_g[:, pair.constraint_rows] = 0.0
        return _Solution(x, lam_x, lam_g)

