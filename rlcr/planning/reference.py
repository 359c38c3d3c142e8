"""Strategy-guided reference trajectories: problem (9) of the paper, one vehicle at a time.

    solutions = solve_references(scenario, strategy)          # {vehicle id: ReferenceSolution}
    solutions["v1"].reference.sample(times)                    # states (x, y, psi, v, delta) at any times

Bicycle dynamics, state and input limits, the start state at rest, the target box and heading at the end
(speed and steering zero), the strategy-guided sets (8) at the strategy step times, and OBCA (7) against the
obstacles with d_min, discretised by Radau collocation on finite elements and solved by IPOPT (MUMPS).

Which obstacles are in the problem: during strategy step l the rear axle is kept in a corridor, the bounding
box of the cells of steps l and l+1 grown by `corridor_margin` (the strategy moves a vehicle by one cell per
step, so this only forbids wandering off the strategy). Every body point then lies within the body's reach
(largest distance from the rear axle to a body corner) of the corridor, plus the distance the vehicle can
travel between two nodes; an obstacle farther than that plus d_min cannot be touched during that step, and is
left out of that step's OBCA constraints.

Between nodes OBCA is not enforced, so the nodes ask for d_min + `obca_margin`, and after each solve the
reference is sampled every `check_dt` seconds and the exact body-obstacle distance computed. Where it still
falls below d_min, OBCA constraints are added at the check times of that element (the state there is a linear
combination of the element's node values) and the problem is solved again from the previous solution, primal
and dual, at most `max_refinements` times; then the check must pass or the solve fails.

Heading: the strategy's cell headings are unwrapped along the cell sequence from the start heading, and the
target heading is the equivalent (target + 2 pi k) nearest to the last of them, so a vehicle turning from pi
to -pi/2 through the south-west ends at 3 pi / 2. The reference's psi is continuous, not wrapped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from rlcr.control.obca import body_dual_guesses, body_G_g, geofence_rows, obca_dual_guess, obca_pair
from rlcr.dynamics import NU, NX, bicycle_casadi
from rlcr.errors import RlcrFailure
from rlcr.geometry import Polytope, body_corners, body_halfspaces, polygon_distances, polytope_distance
from rlcr.planning.trajectory import PiecewisePolynomial, Reference
from rlcr.planning.warm_start import StrategyPath, strategy_path
from rlcr.scenario import Scenario, VehicleSpec
from rlcr.strategy.core import Strategy, VehicleStrategy
from rlcr.strategy.sets import StrategySets, strategy_sets

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class ReferenceSolveError(RlcrFailure):
    """A reference that could not be computed: names the vehicle, the IPOPT status and the worst strategy steps."""

    def __init__(self, vehicle_id: str, status: str, detail: str):
        self.vehicle_id = vehicle_id
        self.status = status
        self.detail = detail
        super().__init__(f"vehicle {vehicle_id!r}: reference failed ({status}): {detail}")


@dataclass(frozen=True)
class ReferenceConfig:
    """How problem (9) is discretised, weighted and solved.

    Timing: by default every strategy step lasts the same fixed `step_duration` (the paper's Ts = 3 s) for
    every vehicle. The strategies of all vehicles share one clock, and it is the joint timing (vehicle i
    leaves a cell at step l, vehicle j enters it at step l + 1) that keeps them apart; if each vehicle chose
    its own step durations, vehicles solved independently would drift apart in time from the strategy.
    `free_step_durations` makes each step's duration a decision variable within `step_duration_bounds`, for
    single-vehicle use or for experiments.

    Stage cost: the paper writes psi^2 + v^2 omega^2 + a^2 + 1. psi^2 penalises the absolute heading, which
    depends on where 0 rad points and charges a vehicle whose target heading is pi for its whole trajectory;
    we use delta^2 in its place (as the authors' code did): the squared steering angle, which penalises
    curvature, is frame-free and measures the same comfort. v^2 omega^2 (steering rate scaled by speed), a^2
    and the time term 1 follow the paper; with fixed durations the time term is a constant.
    """

    step_duration: float = 3.0
    """Duration of a strategy step in seconds (paper: Ts = 3 s); the initial guess when durations are free."""
    slower_step_durations: tuple[float, ...] = (3.5, 4.0, 5.0, 6.0)
    """If some vehicle's reference cannot be solved at `step_duration` (IPOPT proves it infeasible, say: a car
    that must stop, reverse and swing its wheels through a spot entrance within one step), `solve_references`
    solves every vehicle's again at each of these longer durations in turn, all vehicles on the same clock.
    Slowing a feasible trajectory down uniformly keeps it feasible, so a longer duration can only help. On the
    100 random scenarios of the `random-100` suite, 23 strategies need more than 3 s, none more than 5 s.
    Empty: the paper's fixed Ts only. Not used with free step durations."""
    free_step_durations: bool = False
    """Let IPOPT choose each step's duration within `step_duration_bounds` (desynchronises the vehicles)."""
    step_duration_bounds: tuple[float, float] = (1.0, 6.0)
    """Bounds on a free step duration, seconds."""
    elements_per_step: int = 3
    """Finite elements per strategy step (the paper: 1; the authors' code: 5). With 1, paper-4v's v0 reference
    drifts 0.08 m per second from its own inputs integrated exactly (a degree-5 polynomial cannot follow a
    3 s manoeuvre); with 3 the drift is below 0.1 mm and the solve still takes about a second."""
    degree: int = 5
    """Degree of the Radau collocation polynomials (paper: 5)."""
    shrink: float = 0.25
    """Strategy cells are shrunk inwards by this many metres to give the sets of (8). The authors used 0.5 m
    (the paper gives no value). With 0.5 m, the exact search's strategy for paper-4v has a step no vehicle can
    drive in 3 s (v0 backs out of the top spot onto a diagonal: IPOPT proves the step infeasible, the front
    axle cannot reach its set); 0.25 m admits it and still keeps both axles well inside their cells."""
    steer_weight: float = 1.0
    """Weight of delta^2 in the stage cost (in place of the paper's psi^2, see above)."""
    steer_rate_weight: float = 1.0
    """Weight of v^2 omega^2 in the stage cost (paper: 1)."""
    accel_weight: float = 1.0
    """Weight of a^2 in the stage cost (paper: 1)."""
    time_weight: float = 1.0
    """Weight of the constant 1 in the stage cost, i.e. of the duration (paper: 1)."""
    yield_to_earlier: bool = True
    """Not in the paper. `solve_references` solves the vehicles one after another, shortest strategy first,
    and each keeps its body `d_min + vehicle_margin` away from the references already solved, at its
    collocation nodes (OBCA against the other body at the same time; a finished vehicle holds its end pose,
    so shortest-first covers every pair for as long as either moves). The paper solves every reference alone:
    strategy cells are vehicle-sized, so independent references of neighbouring vehicles can overlap in space
    and time, and the distributed MPC must then undo the overlap, sometimes into a deadlock. Every vehicle can
    compute the earlier references itself (the strategy is known to all), so this stays distributed. Where
    the constraints make a reference infeasible, that vehicle's reference is solved alone instead, and its
    record says so."""
    vehicle_margin: float = 0.1
    """Extra distance (metres) on top of d_min between a reference and an earlier one, at the nodes."""
    start_vehicle_margin: float | None = None
    """Not in the paper. `vehicle_margin` during the first element only (None: the same). A replan starts a
    stuck vehicle where it stands, which may be closer to a neighbour than vehicle_margin; asked for that
    little all along, its reference hugged the neighbour closer than the MPC keeps (random-3v-seed20000028's
    v2, replanned three times along the corner of a car parked at its goal, never moved)."""
    start_obca_margin: float | None = None
    """Not in the paper. `obca_margin` during the first element only (None: the same), for the same reason."""
    corridor_margin: float = 1.25
    """The rear axle stays within the cells of steps l and l+1 grown by this much (metres) during step l."""
    obca_margin: float = 0.01
    """Extra distance (metres) on top of d_min required at the nodes: absorbs most of the between-node dip, so
    that refinement solves are rare. Less than the distributed MPC's own node margin (0.028 m at the paper's
    settings, `MpcConfig.obstacle_margin`), so round a corner the MPC cannot follow the reference exactly.
    0.04 m was tried: random-2v-seed20000066's v1 no longer wedged at a spot entrance, but
    random-3v-seed20000010's v0 and v1 then passed head-on at 4 m/s and dipped 0.03 m below d_min between
    samples (the MPC's vehicle-vehicle OBCA holds at its nodes only)."""
    check_dt: float = 0.025
    """Sampling interval (s) at which the solved reference is checked against the obstacles between nodes."""
    check_tolerance: float = 1e-3
    """A reference may come this close (metres) below d_min between nodes before points are added."""
    max_refinements: int = 3
    """How many times constraint points may be added and the problem solved again."""
    max_iter: int = 1000
    """IPOPT iteration limit per solve."""
    tol: float = 1e-6
    """IPOPT convergence tolerance."""
    constraint_tolerance: float = 1e-6
    """Largest constraint violation accepted in a returned solution."""
    print_level: int = 0
    """IPOPT print level (0 silent, 5 verbose)."""

    def __post_init__(self) -> None:
        problems = []
        lo, hi = self.step_duration_bounds
        if not (0 < lo <= hi and math.isfinite(hi)):
            problems.append(f"step_duration_bounds must satisfy 0 < lo <= hi < inf, got {self.step_duration_bounds}")
        if not (self.step_duration > 0 and math.isfinite(self.step_duration)):
            problems.append(f"step_duration must be a positive number, got {self.step_duration}")
        durations = (self.step_duration, *self.slower_step_durations)
        if not all(math.isfinite(d) for d in durations) or any(b <= a for a, b in zip(durations, durations[1:])):
            problems.append(f"slower_step_durations must be finite and increase from step_duration, got "
                            f"{self.slower_step_durations} after {self.step_duration}")
        elif self.free_step_durations and not lo <= self.step_duration <= hi:
            problems.append(f"step_duration {self.step_duration} (the guess) is outside step_duration_bounds")
        if self.elements_per_step < 1:
            problems.append(f"elements_per_step must be >= 1, got {self.elements_per_step}")
        if not 1 <= self.degree <= 9:
            problems.append(f"degree must be in 1..9, got {self.degree}")
        for name in ("steer_weight", "steer_rate_weight", "accel_weight", "time_weight", "corridor_margin",
                     "obca_margin", "check_tolerance", "vehicle_margin"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("vehicle_margin", "obca_margin"):
            start = getattr(self, f"start_{name}")
            if start is not None and not 0 <= start <= getattr(self, name):
                problems.append(f"start_{name} must be in [0, {name} = {getattr(self, name)}] or None, got {start}")
        if not self.check_dt > 0:
            problems.append(f"check_dt must be > 0, got {self.check_dt}")
        if self.max_refinements < 0 or self.max_iter < 1:
            problems.append("max_refinements must be >= 0 and max_iter >= 1")
        if problems:
            raise ValueError("ReferenceConfig: " + "; ".join(problems))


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


@dataclass(frozen=True)
class Clearance:
    """Smallest exact body-obstacle distance of a reference over sampled times."""

    distance: float
    time: float
    obstacle: str


# ---------------------------------------------------------------- collocation


@dataclass(frozen=True, eq=False)
class Radau:
    """Radau collocation of a degree: nodes tau_0 = 0 < tau_1 < ... < tau_d = 1 on the unit element."""

    tau: np.ndarray  # (d+1,)
    basis: np.ndarray  # (d+1, d+1): polynomial coefficients (highest power first) of the state basis l_r
    derivative: np.ndarray  # (d+1, d+1): D[r, j] = l_r'(tau_j)
    weights: np.ndarray  # (d,): quadrature weights on tau_1..tau_d

    @classmethod
    def of_degree(cls, degree: int) -> Radau:
        tau = np.append(0.0, ca.collocation_points(degree, "radau"))
        basis = _lagrange_coefficients(tau)
        derivative = np.array([[np.polyval(np.polyder(c), t) for t in tau] for c in basis])
        weights = np.array([np.polyval(np.polyint(c), 1.0) for c in _lagrange_coefficients(tau[1:])])
        return cls(tau, basis, derivative, weights)

    def state_basis(self, s: float) -> np.ndarray:
        """Values of the state basis polynomials at local time s in [0, 1]: (d+1,)."""
        return self.basis @ s ** np.arange(len(self.tau) - 1, -1, -1)


def _lagrange_coefficients(nodes: np.ndarray) -> np.ndarray:
    """Row r: coefficients of the Lagrange polynomial that is 1 at nodes[r] and 0 at the other nodes."""
    rows = []
    for r, node in enumerate(nodes):
        others = np.delete(nodes, r)
        rows.append(np.poly(others) / np.prod(node - others))
    return np.array(rows)


# ---------------------------------------------------------------- problem layout


@dataclass(frozen=True, eq=False)
class _Earlier:
    """An earlier vehicle's reference as this problem sees it: its body's half-spaces at this problem's nodes
    where the bodies may meet, and at the check points added where they came close between nodes."""

    vehicle_id: str
    reference: Reference
    nodes: np.ndarray  # node indices at which the constraint applies (the bodies may come near there)
    A: np.ndarray  # (n, 4, 2) unit-normal rows of the other body at those nodes
    b: np.ndarray  # (n, 4)
    checks: tuple[tuple[int, float], ...] = ()  # (element, local time in (0, 1)) between nodes
    check_A: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))
    check_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def with_checks(self, checks: list[tuple[int, float]], element_length: float, spec: VehicleSpec) -> _Earlier:
        """This constraint set with more check points; the other body is taken at their times."""
        new = [c for c in checks if c not in self.checks]
        if not new:
            return self
        times = np.array([(e + s) * element_length for e, s in new])
        poses = self.reference.sample(times)
        G, g = body_halfspaces(poses[:, 0], poses[:, 1], poses[:, 2], spec)
        return replace(self, checks=self.checks + tuple(new),
                       check_A=np.concatenate([self.check_A, np.moveaxis(np.array(G), 2, 0)]),
                       check_b=np.concatenate([self.check_b, np.array(g).T]))


@dataclass(frozen=True, eq=False)
class _Layout:
    """Everything about one vehicle's problem that does not depend on the added check points."""

    vehicle_id: str
    spec: VehicleSpec
    d_min: float
    sets: StrategySets
    start: np.ndarray
    target_box: np.ndarray  # (2, 2) rear-axle box at the end
    target_psi: float  # unwrapped: the equivalent nearest the strategy's heading path
    corridors: np.ndarray  # (L, 2, 2) rear-axle box during each step
    relevant: tuple[tuple[int, ...], ...]  # obstacle indices per step
    obstacles: tuple[Polytope, ...]  # unit-normal rows
    obstacle_names: tuple[str, ...]
    radau: Radau
    path: StrategyPath
    fence: Polytope  # the lot's geofence, unit-normal rows
    others: tuple[_Earlier, ...] = ()

    @property
    def n_steps(self) -> int:
        return self.sets.n_steps


def _layout(scenario: Scenario, strategy: VehicleStrategy, config: ReferenceConfig) -> _Layout:
    task = scenario.task(strategy.vehicle_id)
    vid, spec, grid = task.id, scenario.vehicle, scenario.lot.grid
    if strategy.n_steps < 1:
        raise ReferenceSolveError(vid, "not solved", "the strategy has no steps")
    if strategy.placements[0] != task.grid_start or strategy.placements[-1] != task.grid_goal:
        raise ReferenceSolveError(vid, "not solved", f"the strategy runs from {strategy.placements[0]} to "
                             f"{strategy.placements[-1]}, not from the vehicle's grid_start to its grid_goal")
    sets = strategy_sets(strategy, grid, config.shrink)
    L, K = strategy.n_steps, config.elements_per_step
    start = task.start.as_state()
    path = strategy_path(strategy.placements, start, task.target, config.step_duration * np.arange(L + 1), grid, spec)
    target_box = np.array([task.target.x_range, task.target.y_range], dtype=float)
    end_box = np.stack([np.maximum(target_box[:, 0], sets.back[-1][:, 0]),
                        np.minimum(target_box[:, 1], sets.back[-1][:, 1])], axis=1)
    if np.any(end_box[:, 0] > end_box[:, 1]):
        raise ReferenceSolveError(vid, "not solved", f"the target box {target_box.tolist()} does not meet the last "
                             f"strategy set {sets.back[-1].tolist()} of step {L}")

    corridors = np.empty((L, 2, 2))
    for l in range(L):
        boxes = np.concatenate([sets.back[l:l + 2], sets.front[l:l + 2]])
        corridors[l, :, 0] = boxes[:, :, 0].min(0) - config.shrink - config.corridor_margin
        corridors[l, :, 1] = boxes[:, :, 1].max(0) + config.shrink + config.corridor_margin
    reach = math.hypot(max(spec.front_length, spec.rear_overhang), spec.width / 2)
    longest_step = config.step_duration_bounds[1] if config.free_step_durations else config.step_duration
    radau = Radau.of_degree(config.degree)
    # between two nodes a point is at most half their gap in travel from the nearer one
    travel_between_nodes = max(abs(spec.v_min), spec.v_max) * longest_step / K * np.diff(radau.tau).max() / 2
    horizon = reach + travel_between_nodes + scenario.safety_distance + config.obca_margin
    obstacles = tuple(p.normalized() for p in scenario.lot.obstacle_polytopes)
    relevant = tuple(
        tuple(m for m, obstacle in enumerate(obstacles)
              if polytope_distance(Polytope.box(tuple(c[0]), tuple(c[1])), obstacle) <= horizon)
        for c in corridors)
    return _Layout(vid, spec, scenario.safety_distance, sets, start, end_box, float(path.poses[-1, 2]), corridors,
                   relevant, obstacles, tuple(o.name for o in scenario.lot.obstacles), radau, path,
                   scenario.lot.geofence.normalized())


STRAY_FROM_GUESS = 1.5  # m: how far a solved body centre may lie from the guess's (about a set's width)
DualKey = tuple  # ("node", node, obstacle), ("check", element, s, obstacle) or ("vehicle", node, vehicle id)


@dataclass(frozen=True, eq=False)
class _Guess:
    """A primal (and partly dual) starting point: node states, inputs per element, step durations, duals."""

    states: np.ndarray  # (1 + E d, 5)
    inputs: np.ndarray  # (E, d, 2)
    durations: np.ndarray  # (L,)
    duals: dict[DualKey, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class _Nlp:
    solver: ca.Function
    w0: np.ndarray
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    row_step: np.ndarray  # per constraint row: the strategy step (1-based: step l ends at time l Ts) it concerns
    row_kind: tuple[str, ...]
    state_index: np.ndarray  # (1 + E d, 5): positions of the node states in w
    input_index: np.ndarray  # (E, d, 2)
    duration_index: np.ndarray  # (L,)
    dual_index: dict[DualKey, tuple[np.ndarray, np.ndarray]]  # positions of lam and mu in w


class _Builder:
    """Collects variables and constraints with their bounds, guesses and tags."""

    def __init__(self) -> None:
        self.w: list[ca.SX] = []
        self.lbw: list[np.ndarray] = []
        self.ubw: list[np.ndarray] = []
        self.w0: list[np.ndarray] = []
        self.g: list[ca.SX] = []
        self.lbg: list[np.ndarray] = []
        self.ubg: list[np.ndarray] = []
        self.row_step: list[int] = []
        self.row_kind: list[str] = []
        self.size = 0

    def variable(self, name: str, lb: np.ndarray, ub: np.ndarray, guess: np.ndarray) -> tuple[ca.SX, np.ndarray]:
        lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
        n = len(lb)
        self.w.append(ca.SX.sym(name, n))
        self.lbw.append(lb)
        self.ubw.append(ub)
        self.w0.append(np.clip(np.asarray(guess, dtype=float), lb, ub))
        index = np.arange(self.size, self.size + n)
        self.size += n
        return self.w[-1], index

    def constraint(self, expr: ca.SX, lb: np.ndarray | float, ub: np.ndarray | float, step: int, kind: str) -> None:
        n = expr.shape[0]
        self.g.append(expr)
        self.lbg.append(np.broadcast_to(np.asarray(lb, dtype=float), (n,)))
        self.ubg.append(np.broadcast_to(np.asarray(ub, dtype=float), (n,)))
        self.row_step += [step] * n
        self.row_kind += [kind] * n


def _node_bounds(layout: _Layout, config: ReferenceConfig) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the node states: limits, start, corridors, rear-axle sets at the step ends, the target."""
    spec, L, K, d = layout.spec, layout.n_steps, config.elements_per_step, config.degree
    n_nodes = 1 + L * K * d
    lb, ub = np.tile(spec.state_lower, (n_nodes, 1)), np.tile(spec.state_upper, (n_nodes, 1))
    lb[0] = ub[0] = layout.start
    for l in range(L):
        rows = slice(1 + l * K * d, 1 + (l + 1) * K * d)
        lb[rows, :2], ub[rows, :2] = layout.corridors[l][:, 0], layout.corridors[l][:, 1]
    for l in range(1, L + 1):
        n = l * K * d
        box = layout.target_box if l == L else layout.sets.back[l]
        lb[n, :2] = np.maximum(lb[n, :2], box[:, 0])
        ub[n, :2] = np.minimum(ub[n, :2], box[:, 1])
    lb[-1, 2:] = ub[-1, 2:] = (layout.target_psi, 0.0, 0.0)
    return lb, ub


def _element_function(spec: VehicleSpec, radau: Radau, config: ReferenceConfig) -> ca.Function:
    """Collocation defects (5 d) and cost of one element from its node states (5, d+1), inputs (2, d), length h."""
    d = len(radau.tau) - 1
    Z, U, h = ca.SX.sym("z", NX, d + 1), ca.SX.sym("u", NU, d), ca.SX.sym("h")
    slopes = ca.mtimes(Z, ca.DM(radau.derivative))  # column j: the state polynomial's slope at tau_j
    defects, cost = [], 0
    for j in range(1, d + 1):
        z, u = Z[:, j], U[:, j - 1]
        defects.append(slopes[:, j] - h * bicycle_casadi(z, u, spec.wheelbase))
        stage = (config.steer_weight * z[4] ** 2 + config.steer_rate_weight * (z[3] * u[1]) ** 2
                 + config.accel_weight * u[0] ** 2 + config.time_weight)
        cost += h * radau.weights[j - 1] * stage
    return ca.Function("element", [Z, U, h], [ca.vertcat(*defects), cost])


def _obca_function(spec: VehicleSpec, obstacle: Polytope, d_safe: float) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """OBCA rows of the body at state z against one obstacle, with their bounds."""
    z, lam, mu = ca.SX.sym("z", NX), ca.SX.sym("lam", 4), ca.SX.sym("mu", len(obstacle.b))
    G, g = body_G_g(z, spec)
    pair = obca_pair(G, g, obstacle.A, obstacle.b, lam, mu, d_safe)
    return ca.Function("obca", [z, lam, mu], [pair.expr]), pair.lb, pair.ub


def _vehicle_obca_function(spec: VehicleSpec, d_safe: float) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """OBCA rows of the body at state z against another body given by its half-spaces (A flattened row-major)."""
    z, lam, mu = ca.SX.sym("z", NX), ca.SX.sym("lam", 4), ca.SX.sym("mu", 4)
    A_flat, b_other = ca.SX.sym("A", 8), ca.SX.sym("b", 4)
    A = ca.reshape(A_flat, 2, 4).T  # row-major (4, 2) from the flattened rows
    G, g = body_G_g(z, spec)
    pair = obca_pair(G, g, A, b_other, lam, mu, d_safe)
    return ca.Function("obca_vehicle", [z, lam, mu, A_flat, b_other], [pair.expr]), pair.lb, pair.ub


def _build(layout: _Layout, config: ReferenceConfig, check_points: dict[int, list[tuple[float, int]]],
           guess: _Guess) -> _Nlp:
    """The NLP with OBCA at every collocation node and at the added check points (element -> (s, obstacle))."""
    spec, radau, L, K, d = layout.spec, layout.radau, layout.n_steps, config.elements_per_step, config.degree
    E = L * K
    element_step = np.arange(E) // K + 1  # step l is the move from placement l-1 to placement l
    b = _Builder()
    lo, hi = config.step_duration_bounds if config.free_step_durations else (config.step_duration,) * 2
    durations, duration_index = b.variable("T", np.full(L, lo), np.full(L, hi), guess.durations)
    node_lb, node_ub = _node_bounds(layout, config)
    Z, state_index = b.variable("z", node_lb.ravel(), node_ub.ravel(), guess.states.ravel())
    Z = ca.reshape(Z, NX, 1 + E * d)  # column n is node n (casadi reshapes column-major)
    U, input_index = b.variable("u", np.tile(spec.input_lower, E * d), np.tile(spec.input_upper, E * d),
                                guess.inputs.ravel())
    U = ca.reshape(U, NU, E * d)

    blocks = ca.horzcat(*[Z[:, e * d: e * d + d + 1] for e in range(E)])
    lengths = ca.horzcat(*[durations[l - 1] / K for l in element_step])
    defects, costs = _element_function(spec, radau, config).map(E)(blocks, U, lengths)
    b.constraint(ca.vec(defects), 0.0, 0.0, 0, "dynamics")
    b.row_step[-NX * d * E:] = np.repeat(element_step, NX * d).tolist()
    for l in range(1, L + 1):
        z, box = Z[:, l * K * d], layout.sets.front[l]
        axle = ca.vertcat(z[0] + spec.wheelbase * ca.cos(z[2]), z[1] + spec.wheelbase * ca.sin(z[2]))
        b.constraint(axle, box[:, 0], box[:, 1], l, "front-axle set")
    # the body inside the lot at every node: yielding to an earlier reference, or in a corridor that reaches past
    # the lot's edge, a reference could leave it where the MPC's geofence cannot follow
    fence_bound = np.tile(layout.fence.b - config.obca_margin, 4)  # the MPC's geofence keeps a margin too
    for n in range(1, 1 + E * d):
        b.constraint(geofence_rows(Z[:, n], spec, layout.fence), -np.inf, fence_bound, min((n - 1) // d // K + 1, L),
                     "geofence")

    dual_index: dict[DualKey, tuple[np.ndarray, np.ndarray]] = {}
    d_safe = layout.d_min + config.obca_margin
    for m, obstacle in enumerate(layout.obstacles):
        keys, columns, poses, elements = [], [], [], []
        for e in range(E):
            if m in layout.relevant[e // K]:
                for j in range(1, d + 1):
                    keys.append(("node", e * d + j, m))
                    columns.append(Z[:, e * d + j])
                    poses.append(guess.states[e * d + j])
                    elements.append(e)
            for s, mm in check_points.get(e, []):
                if mm == m:
                    weights = radau.state_basis(s)
                    keys.append(("check", e, s, m))
                    columns.append(ca.mtimes(Z[:, e * d: e * d + d + 1], ca.DM(weights)))
                    poses.append(weights @ guess.states[e * d: e * d + d + 1])
                    elements.append(e)
        if not keys:
            continue
        n, k = len(keys), len(obstacle.b)
        lam0, mu0 = body_dual_guesses(np.array(poses), spec, obstacle.A, obstacle.b)
        for i, key in enumerate(keys):
            if key in guess.duals:
                lam0[i], mu0[i] = guess.duals[key]
        lam, lam_index = b.variable("lam", np.zeros(4 * n), np.full(4 * n, np.inf), lam0.ravel())
        mu, mu_index = b.variable("mu", np.zeros(k * n), np.full(k * n, np.inf), mu0.ravel())
        for i, key in enumerate(keys):
            dual_index[key] = (lam_index[4 * i: 4 * i + 4], mu_index[k * i: k * i + k])
        function, lb, ub = _obca_function(spec, obstacle, d_safe)
        rows = function.map(n)(ca.horzcat(*columns), ca.reshape(lam, 4, n), ca.reshape(mu, k, n))
        lower = _first_element_relief(lb, elements, config.obca_margin, config.start_obca_margin)
        b.constraint(ca.vec(rows), lower, np.tile(ub, n), 0, f"OBCA {layout.obstacle_names[m]}")
        b.row_step[-len(lb) * n:] = np.repeat(element_step[elements], len(lb)).tolist()

    if layout.others:
        function, lb, ub = _vehicle_obca_function(spec, layout.d_min + config.vehicle_margin)
    for other in layout.others:
        keys = [("vehicle", int(node), other.vehicle_id) for node in other.nodes]
        columns = [Z[:, int(node)] for node in other.nodes]
        poses = [guess.states[int(node)] for node in other.nodes]
        elements = [(int(node) - 1) // d for node in other.nodes]
        for e, s in other.checks:
            weights = radau.state_basis(s)
            keys.append(("vehicle check", e, s, other.vehicle_id))
            columns.append(ca.mtimes(Z[:, e * d: e * d + d + 1], ca.DM(weights)))
            poses.append(weights @ guess.states[e * d: e * d + d + 1])
            elements.append(e)
        A, b_other = np.concatenate([other.A, other.check_A]), np.concatenate([other.b, other.check_b])
        n = len(keys)
        G0, g0 = body_halfspaces(*np.array(poses)[:, :3].T, spec)
        G0, g0 = np.moveaxis(np.array(G0), 2, 0), np.array(g0).T
        duals = [guess.duals[key] if key in guess.duals else obca_dual_guess(G0[i], g0[i], A[i], b_other[i])
                 for i, key in enumerate(keys)]
        lam0, mu0 = np.array([lam for lam, _ in duals]), np.array([mu for _, mu in duals])
        lam, lam_index = b.variable("lam", np.zeros(4 * n), np.full(4 * n, np.inf), lam0.ravel())
        mu, mu_index = b.variable("mu", np.zeros(4 * n), np.full(4 * n, np.inf), mu0.ravel())
        for i, key in enumerate(keys):
            dual_index[key] = (lam_index[4 * i: 4 * i + 4], mu_index[4 * i: 4 * i + 4])
        rows = function.map(n)(ca.horzcat(*columns), ca.reshape(lam, 4, n), ca.reshape(mu, 4, n),
                               ca.DM(A.reshape(n, 8).T), ca.DM(b_other.T))
        lower = _first_element_relief(lb, elements, config.vehicle_margin, config.start_vehicle_margin)
        b.constraint(ca.vec(rows), lower, np.tile(ub, n), 0, f"OBCA vehicle {other.vehicle_id}")
        steps = np.minimum(np.array(elements) // config.elements_per_step + 1, L)
        b.row_step[-len(lb) * n:] = np.repeat(steps, len(lb)).tolist()

    nlp = {"x": ca.vertcat(*b.w), "f": ca.sum2(costs), "g": ca.vertcat(*b.g)}
    options = {"ipopt.print_level": config.print_level, "print_time": False, "ipopt.sb": "yes",
               "ipopt.max_iter": config.max_iter, "ipopt.tol": config.tol, "ipopt.linear_solver": "mumps",
               "ipopt.mu_strategy": "adaptive"}
    solver = ca.nlpsol(f"reference_{layout.vehicle_id}", "ipopt", nlp, options)
    return _Nlp(solver, np.concatenate(b.w0), np.concatenate(b.lbw), np.concatenate(b.ubw),
                np.concatenate(b.lbg), np.concatenate(b.ubg), np.array(b.row_step), tuple(b.row_kind),
                state_index.reshape(1 + E * d, NX), input_index.reshape(E, d, NU), duration_index, dual_index)


def _first_element_relief(lb: np.ndarray, elements: list[int], margin: float, start: float | None) -> np.ndarray:
    """Lower bounds of OBCA rows (lb per pair, pairs in the given elements), the separation row asking only for
    `start` instead of `margin` in the first element."""
    lower = np.tile(lb, (len(elements), 1))
    if start is not None:
        lower[np.array(elements) == 0, 0] -= margin - start
    return lower.ravel()


def _node_times(n_steps: int, radau: Radau, config: ReferenceConfig) -> np.ndarray:
    """Times of the collocation nodes (1 + E d,) when every step lasts `step_duration`."""
    K, d = config.elements_per_step, len(radau.tau) - 1
    element_starts = np.repeat(config.step_duration / K * np.arange(n_steps * K), d)
    return np.append(0.0, element_starts + np.tile(radau.tau[1:], n_steps * K) * config.step_duration / K)


def _earlier(layout: _Layout, config: ReferenceConfig, earlier: dict[str, Reference]) -> tuple[_Earlier, ...]:
    """The earlier references at this problem's nodes where the two bodies may meet: body centres (guessed for
    this vehicle) closer than two body radii, the required distance and how far the solution may stray from
    the guess (`STRAY_FROM_GUESS`)."""
    spec = layout.spec
    times = _node_times(layout.n_steps, layout.radau, config)
    mine = layout.path.guess(times, spec)[0]
    radius = math.hypot(spec.length, spec.width) / 2
    reach = 2 * radius + layout.d_min + config.vehicle_margin + STRAY_FROM_GUESS
    out = []
    for vid, reference in earlier.items():
        theirs = reference.sample(times)
        gaps = body_corners(mine, spec).mean(axis=1) - body_corners(theirs, spec).mean(axis=1)
        near = np.flatnonzero(np.hypot(*gaps.T) < reach)
        near = near[near > 0]  # the start is fixed
        if near.size:
            G, g = body_halfspaces(theirs[near, 0], theirs[near, 1], theirs[near, 2], layout.spec)
            out.append(_Earlier(vid, reference, near, np.moveaxis(np.array(G), 2, 0), np.array(g).T))
    return tuple(out)


def _initial_guess(layout: _Layout, config: ReferenceConfig) -> _Guess:
    """The strategy path sampled at the nodes, with the step duration as the duration of every step."""
    L, K, d = layout.n_steps, config.elements_per_step, config.degree
    durations = np.full(L, config.step_duration)
    node_times = _node_times(L, layout.radau, config)
    states, inputs = layout.path.guess(node_times, layout.spec)
    return _Guess(states, inputs[1:].reshape(L * K, d, NU), durations)


# ---------------------------------------------------------------- solution


def _reference(layout: _Layout, config: ReferenceConfig, nlp: _Nlp, x: np.ndarray) -> Reference:
    L, K, d = layout.n_steps, config.elements_per_step, config.degree
    durations = x[nlp.duration_index]
    states = x[nlp.state_index]
    breaks = np.append(0.0, np.cumsum(np.repeat(durations / K, K)))
    element_states = np.stack([states[e * d: e * d + d + 1] for e in range(L * K)])
    return Reference(
        vehicle_id=layout.vehicle_id,
        states=PiecewisePolynomial(breaks, layout.radau.tau, element_states),
        inputs=PiecewisePolynomial(breaks, layout.radau.tau[1:], x[nlp.input_index]),
        step_times=np.append(0.0, np.cumsum(durations)),
    )


def _violations(nlp: _Nlp, g: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(nlp.lbg - g, g - nlp.ubg), 0.0)


def _diagnosis(nlp: _Nlp, g: np.ndarray, lam_g: np.ndarray, tolerance: float) -> str:
    """The (up to three) strategy steps with the largest constraint violations, or, when the last iterate is
    feasible, the steps where the constraints bind hardest (largest multipliers)."""
    violation = _violations(nlp, g)
    feasible = violation.max(initial=0.0) <= tolerance
    score, what = (np.abs(lam_g), "binding, multiplier") if feasible else (violation, "violated by")
    worst: dict[int, int] = {}
    for row in np.argsort(-score):
        if len(worst) == 3 or (not feasible and score[row] <= tolerance):
            break
        worst.setdefault(int(nlp.row_step[row]), int(row))
    return "; ".join(f"step {step}: {nlp.row_kind[row]} {what} {score[row]:.3g}" for step, row in worst.items())


def obstacle_clearance(reference: Reference, scenario: Scenario, dt: float) -> Clearance:
    """The smallest exact distance between the body along the reference (sampled every dt) and any obstacle."""
    times = _check_times(reference, dt)
    corners = body_corners(reference.sample(times), scenario.vehicle)
    return _closest(times, corners, ((o.name, o.polytope.vertices) for o in scenario.lot.obstacles))


def vehicle_clearance(reference: Reference, others: tuple[_Earlier, ...], spec: VehicleSpec, dt: float) -> Clearance:
    """The smallest exact distance between the body along the reference and the earlier references' bodies at
    the same times (sampled every dt)."""
    times = _check_times(reference, dt)
    corners = body_corners(reference.sample(times), spec)
    return _closest(times, corners, ((f"vehicle {o.vehicle_id}", body_corners(o.reference.sample(times), spec))
                                     for o in others))


def _closest(times: np.ndarray, corners: np.ndarray, hazards: Iterable[tuple[str, np.ndarray]]) -> Clearance:
    """The smallest distance from the bodies `corners` (T, 4, 2) at `times` to named hazards: one polygon's
    vertices, or one per time."""
    best = Clearance(math.inf, 0.0, "")
    for name, vertices in hazards:
        distances = polygon_distances(corners, vertices)
        k = int(np.argmin(distances))
        if distances[k] < best.distance:
            best = Clearance(float(distances[k]), float(times[k]), name)
    return best


def _vehicle_dips(layout: _Layout, reference: Reference, config: ReferenceConfig) -> dict[str, list[tuple[int, float]]]:
    """Where the body comes closer than the nodes' d_min + vehicle_margin to an earlier reference between nodes:
    vehicle id -> (element, local time) check points. The first time an element dips, all its check times
    (one point only moves the dip), its dip times after that."""
    breaks = reference.states.breaks
    times = _check_times(reference, config.check_dt)
    start = config.vehicle_margin if config.start_vehicle_margin is None else config.start_vehicle_margin
    margin = np.where(times < breaks[1], start, config.vehicle_margin)
    below = layout.d_min + margin - config.check_tolerance / 2
    corners = body_corners(reference.sample(times), layout.spec)
    out: dict[str, list[tuple[int, float]]] = {}
    for other in layout.others:
        distances = polygon_distances(corners, body_corners(other.reference.sample(times), layout.spec))
        checked = {e for e, _ in other.checks}
        points: set[tuple[int, float]] = set()
        for e, s in _dips(times, distances, breaks, below):
            points.update((e, t) for t in (_element_check_times(e, times, breaks) if e not in checked else [s])
                          if 1e-9 < t < 1 - 1e-9)
            checked.add(e)
        if points:
            out[other.vehicle_id] = sorted(points)
    return out


def _check_times(reference: Reference, dt: float) -> np.ndarray:
    return np.append(np.arange(0.0, reference.duration, dt), reference.duration)


def _dips(times: np.ndarray, distances: np.ndarray, breaks: np.ndarray,
          below: float | np.ndarray) -> list[tuple[int, float]]:
    """Local minima below `below` of distances sampled at `times`, as (element, local time in [0, 1])."""
    padded = np.concatenate([[np.inf], distances, [np.inf]])
    out = []
    for k in np.nonzero((distances < below) & (distances <= padded[:-2]) & (distances <= padded[2:]))[0]:
        e = int(np.clip(np.searchsorted(breaks, times[k], side="right") - 1, 0, len(breaks) - 2))
        out.append((e, float((times[k] - breaks[e]) / (breaks[e + 1] - breaks[e]))))
    return out


def _element_check_times(e: int, times: np.ndarray, breaks: np.ndarray) -> list[float]:
    """The local times of the check times strictly inside element e."""
    inside = times[(times > breaks[e]) & (times < breaks[e + 1])]
    return [float(s) for s in (inside - breaks[e]) / (breaks[e + 1] - breaks[e])]


def _clearance_dips(layout: _Layout, reference: Reference, dt: float, below: float) -> dict[tuple[int, int], list[float]]:
    """Local minima below `below` of the sampled body-obstacle distance: (element, obstacle) -> local times."""
    breaks = reference.states.breaks
    times = _check_times(reference, dt)
    corners = body_corners(reference.sample(times), layout.spec)
    dips: dict[tuple[int, int], list[float]] = {}
    for m, obstacle in enumerate(layout.obstacles):
        for e, s in _dips(times, polygon_distances(corners, obstacle.vertices), breaks, below):
            dips.setdefault((e, m), []).append(s)
    return dips


def _refine(check_points: dict[int, list[tuple[float, int]]], dips: dict[tuple[int, int], list[float]],
            reference: Reference, dt: float) -> None:
    """Add OBCA points for the dips: every check time inside the element the first time an (element,
    obstacle) pair dips (a single point only moves the dip), the dip times themselves after that."""
    breaks = reference.states.breaks
    times = _check_times(reference, dt)
    for (e, m), local_times in dips.items():
        points = check_points.setdefault(e, [])
        if not any(mm == m for _, mm in points):
            local_times = _element_check_times(e, times, breaks)
        points.extend((s, m) for s in local_times if 1e-9 < s < 1.0 - 1e-9 and (s, m) not in points)


# ---------------------------------------------------------------- entry points


def solve_reference(scenario: Scenario, strategy: VehicleStrategy, config: ReferenceConfig = ReferenceConfig(),
                    earlier: dict[str, Reference] | None = None,
                    alone_if_infeasible: bool = True) -> ReferenceSolution:
    """Problem (9) for one vehicle's strategy; raises ReferenceSolveError unless IPOPT solved it and it is safe
    between nodes. With `earlier` references (and `config.yield_to_earlier`), it also keeps away from them;
    if that is infeasible, it is solved alone and the record says why (or, without `alone_if_infeasible`,
    the error is raised)."""
    started = time.perf_counter()
    layout = _layout(scenario, strategy, config)
    if earlier and config.yield_to_earlier and not config.free_step_durations:
        yielding = replace(layout, others=_earlier(layout, config, earlier))
        try:
            return _solve(scenario, yielding, config, started)
        except ReferenceSolveError as exc:
            if exc.status == "not solved" or not alone_if_infeasible:
                raise
            solution = _solve(scenario, layout, config, started)
            record = replace(solution.record, alone_because=f"{exc.status}: {exc.detail}")
            return ReferenceSolution(solution.reference, record)
    return _solve(scenario, layout, config, started)


def _solve(scenario: Scenario, layout: _Layout, config: ReferenceConfig, started: float) -> ReferenceSolution:
    guess = _initial_guess(layout, config)
    check_points: dict[int, list[tuple[float, int]]] = {}
    build_s = solve_s = 0.0
    iterations = 0
    for round_ in range(config.max_refinements + 1):
        t0 = time.perf_counter()
        nlp = _build(layout, config, check_points, guess)
        t1 = time.perf_counter()
        result = nlp.solver(x0=nlp.w0, lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg)
        t2 = time.perf_counter()
        build_s, solve_s = build_s + t1 - t0, solve_s + t2 - t1
        stats = nlp.solver.stats()
        iterations += int(stats["iter_count"])
        status = str(stats["return_status"])
        x, g = np.asarray(result["x"]).ravel(), np.asarray(result["g"]).ravel()
        worst = float(_violations(nlp, g).max(initial=0.0))
        if status not in SUCCESS_STATUSES or worst > config.constraint_tolerance:
            raise ReferenceSolveError(layout.vehicle_id, status, f"largest violation {worst:.3g}; "
                                 + _diagnosis(nlp, g, np.asarray(result["lam_g"]).ravel(), config.constraint_tolerance))
        reference = _reference(layout, config, nlp, x)
        dips = _clearance_dips(layout, reference, config.check_dt, layout.d_min - config.check_tolerance / 2)
        close = _vehicle_dips(layout, reference, config)
        if not dips and not close:
            break
        if round_ == config.max_refinements:
            # near-misses of the earlier references' margin are kept; only an obstacle dip or d_min fails
            gap = vehicle_clearance(reference, layout.others, layout.spec, config.check_dt)
            if not dips and gap.distance >= layout.d_min:
                break
            clearance = obstacle_clearance(reference, scenario, config.check_dt) if dips else gap
            raise ReferenceSolveError(layout.vehicle_id, "between-node clearance",
                                 f"after {round_ + 1} solves the body still comes {clearance.distance:.4f} m from "
                                 f"{clearance.obstacle!r} at t = {clearance.time:.2f} s "
                                 f"(step {int(np.searchsorted(reference.step_times, clearance.time))})")
        _refine(check_points, dips, reference, config.check_dt)
        element_length = config.step_duration / config.elements_per_step
        layout = replace(layout, others=tuple(o.with_checks(close.get(o.vehicle_id, []), element_length, layout.spec)
                                              for o in layout.others))
        duals = {key: (x[lam], x[mu]) for key, (lam, mu) in nlp.dual_index.items()}
        guess = _Guess(x[nlp.state_index], x[nlp.input_index], x[nlp.duration_index], duals)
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
    """References for every vehicle of a strategy, in the scenario's vehicle order, all with one step duration.

    Solved shortest strategy first (ties in scenario order), each keeping away from those before it when
    `config.yield_to_earlier`. The first of `step_duration`, then `slower_step_durations`, at which every
    vehicle's reference solves is used (with free step durations: only `step_duration`'s guess). Vehicles run
    on one clock, so they must agree on the duration: in a distributed deployment that is one round of
    messages ("feasible at Ts?") before anyone moves. `progress(done, total)` is called as vehicles finish.
    `keep_away_from` holds references of vehicles outside the strategy that every vehicle yields to as to an
    earlier one (a replan yields to the others' references).
    Raises the ReferenceSolveError of the last duration tried, noting the durations that failed before it.
    """
    strategy.check_against(scenario)
    ids = scenario.vehicle_ids
    order = sorted(ids, key=lambda v: (strategy.of(v).n_steps, ids.index(v)))
    durations = (config.step_duration,) if config.free_step_durations else (config.step_duration,
                                                                             *config.slower_step_durations)
    error = None
    for duration in durations:
        step_config = replace(config, step_duration=duration, slower_step_durations=())
        solutions: dict[str, ReferenceSolution] = {}
        try:
            for vid in order:
                earlier = {**(keep_away_from or {}), **{v: solution.reference for v, solution in solutions.items()}}
                solutions[vid] = solve_reference(scenario, strategy.of(vid), step_config, earlier)
                if progress is not None:
                    progress(len(solutions), len(ids))
        except ReferenceSolveError as exc:
            if exc.status == "not solved":  # the strategy itself does not fit: no duration helps
                raise
            error = exc
            continue
        return {vid: solutions[vid] for vid in ids}
    if len(durations) == 1:
        raise error
    tried = ", ".join(f"{d:g}" for d in durations[:-1])
    raise ReferenceSolveError(error.vehicle_id, error.status, f"{error.detail} (at step duration {durations[-1]:g} s; "
                              f"it also failed at {tried} s)")
