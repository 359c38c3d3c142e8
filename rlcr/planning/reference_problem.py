"""Problem (9) of one vehicle as an NLP: its layout (sets, corridors, obstacles near each step, the earlier
references it keeps away from), the initial guess, the variables and constraints for IPOPT, and reading a
solution back as a `Reference` (with a diagnosis when the solve fails).

Which obstacles are in the problem: during strategy step l the rear axle is kept in a corridor, the bounding
box of the cells of steps l and l+1 grown by `corridor_margin` (the strategy moves a vehicle by one cell per
step, so this only forbids wandering off the strategy). Every body point then lies within the body's reach
(largest distance from the rear axle to a body corner) of the corridor, plus the distance the vehicle can
travel between two nodes; an obstacle farther than that plus d_min cannot be touched during that step, and is
left out of that step's OBCA constraints.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from rlcr.core.dynamics import NU, NX, bicycle_casadi
from rlcr.core.geometry import Polytope, body_corners, body_halfspaces, polytope_distance
from rlcr.core.obca import body_dual_guesses, body_G_g, geofence_rows, obca_dual_guess, obca_pair
from rlcr.core.trajectory import PiecewisePolynomial, Reference
from rlcr.planning.collocation import Radau
from rlcr.planning.reference_config import ReferenceConfig, ReferenceSolveError
from rlcr.planning.warm_start import StrategyPath, strategy_path
from rlcr.scenario import Scenario, VehicleSpec
from rlcr.strategy.core import VehicleStrategy
from rlcr.strategy.sets import StrategySets, strategy_sets


@dataclass(frozen=True, eq=False)
class Earlier:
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
    holds: tuple[float, ...] = ()  # times after this vehicle's end at which its held end pose keeps away
    hold_A: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))
    hold_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def with_checks(self, checks: list[tuple[int, float]], element_length: float,
                    spec: VehicleSpec) -> Earlier:
        """This constraint set with more check points; the other body is taken at their times."""
        new = [c for c in checks if c not in self.checks]
        if not new:
            return self
        A, b = body_rows(self.reference.sample(np.array([(e + s) * element_length for e, s in new])), spec)
        return replace(self, checks=self.checks + tuple(new), check_A=np.concatenate([self.check_A, A]),
                       check_b=np.concatenate([self.check_b, b]))

    def with_holds(self, times: Iterable[float], spec: VehicleSpec) -> Earlier:
        """This constraint set with more hold times: the end pose is kept from the other body at those times
        (after this vehicle's reference has ended, while the other's still moves)."""
        new = [float(t) for t in times if float(t) not in self.holds]
        if not new:
            return self
        A, b = body_rows(self.reference.sample(np.array(new)), spec)
        return replace(self, holds=self.holds + tuple(new), hold_A=np.concatenate([self.hold_A, A]),
                       hold_b=np.concatenate([self.hold_b, b]))


def body_rows(poses: np.ndarray, spec: VehicleSpec) -> tuple[np.ndarray, np.ndarray]:
    """The unit-normal rows (A (n, 4, 2), b (n, 4)) of the body at each of `poses` (n, >= 3)."""
    if not len(poses):
        return np.zeros((0, 4, 2)), np.zeros((0, 4))
    G, g = body_halfspaces(poses[:, 0], poses[:, 1], poses[:, 2], spec)
    return np.moveaxis(np.array(G), 2, 0), np.array(g).T


@dataclass(frozen=True, eq=False)
class Layout:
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
    others: tuple[Earlier, ...] = ()

    @property
    def n_steps(self) -> int:
        return self.sets.n_steps


def problem_layout(scenario: Scenario, strategy: VehicleStrategy, config: ReferenceConfig) -> Layout:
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
    path = strategy_path(strategy.placements, start, task.target, config.step_duration * np.arange(L + 1),
                         grid, spec)
    target_box = np.array([task.target.x_range, task.target.y_range], dtype=float)
    end_box = np.stack([np.maximum(target_box[:, 0], sets.back[-1][:, 0]),
                        np.minimum(target_box[:, 1], sets.back[-1][:, 1])], axis=1)
    if np.any(end_box[:, 0] > end_box[:, 1]):
        raise ReferenceSolveError(vid, "not solved", f"the target box {target_box.tolist()} does not meet "
                                  f"the last strategy set {sets.back[-1].tolist()} of step {L}")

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
    return Layout(vid, spec, scenario.safety_distance, sets, start, end_box, float(path.poses[-1, 2]),
                  corridors, relevant, obstacles, tuple(o.name for o in scenario.lot.obstacles), radau, path,
                  scenario.lot.geofence.normalized())


DualKey = tuple  # ("node", node, obstacle), ("check", element, s, obstacle) or ("vehicle", node, vehicle id)


@dataclass(frozen=True, eq=False)
class Guess:
    """A primal (and partly dual) starting point: node states, inputs per element, step durations, duals."""

    states: np.ndarray  # (1 + E d, 5)
    inputs: np.ndarray  # (E, d, 2)
    durations: np.ndarray  # (L,)
    duals: dict[DualKey, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Nlp:
    solver: ca.Function
    w0: np.ndarray
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    row_step: np.ndarray  # per constraint row: the strategy step it concerns (1-based: step l ends at l Ts)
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

    def variable(self, name: str, lb: np.ndarray, ub: np.ndarray,
                 guess: np.ndarray) -> tuple[ca.SX, np.ndarray]:
        lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
        n = len(lb)
        self.w.append(ca.SX.sym(name, n))
        self.lbw.append(lb)
        self.ubw.append(ub)
        self.w0.append(np.clip(np.asarray(guess, dtype=float), lb, ub))
        index = np.arange(self.size, self.size + n)
        self.size += n
        return self.w[-1], index

    def constraint(self, expr: ca.SX, lb: np.ndarray | float, ub: np.ndarray | float, step: int,
                   kind: str) -> None:
        n = expr.shape[0]
        self.g.append(expr)
        self.lbg.append(np.broadcast_to(np.asarray(lb, dtype=float), (n,)))
        self.ubg.append(np.broadcast_to(np.asarray(ub, dtype=float), (n,)))
        self.row_step += [step] * n
        self.row_kind += [kind] * n


def _node_bounds(layout: Layout, config: ReferenceConfig) -> tuple[np.ndarray, np.ndarray]:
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
    """Collocation defects (5 d) and cost of one element from its node states (5, d+1), inputs (2, d) and
    length h."""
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


def _obca_function(spec: VehicleSpec, obstacle: Polytope,
                   d_safe: float) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """OBCA rows of the body at state z against one obstacle, with their bounds."""
    z, lam, mu = ca.SX.sym("z", NX), ca.SX.sym("lam", 4), ca.SX.sym("mu", len(obstacle.b))
    G, g = body_G_g(z, spec)
    pair = obca_pair(G, g, obstacle.A, obstacle.b, lam, mu, d_safe)
    return ca.Function("obca", [z, lam, mu], [pair.expr]), pair.lb, pair.ub


def _vehicle_obca_function(spec: VehicleSpec, d_safe: float) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """OBCA rows of the body at state z against another body given by its half-spaces (A flattened
    row-major)."""
    z, lam, mu = ca.SX.sym("z", NX), ca.SX.sym("lam", 4), ca.SX.sym("mu", 4)
    A_flat, b_other = ca.SX.sym("A", 8), ca.SX.sym("b", 4)
    A = ca.reshape(A_flat, 2, 4).T  # row-major (4, 2) from the flattened rows
    G, g = body_G_g(z, spec)
    pair = obca_pair(G, g, A, b_other, lam, mu, d_safe)
    return ca.Function("obca_vehicle", [z, lam, mu, A_flat, b_other], [pair.expr]), pair.lb, pair.ub


def build_nlp(layout: Layout, config: ReferenceConfig, check_points: dict[int, list[tuple[float, int]]],
           guess: Guess) -> Nlp:
    """The NLP with OBCA at every collocation node and at the added check points, given per element as
    (s, obstacle) pairs."""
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
    # the body inside the lot at every node: yielding to an earlier reference, or in a corridor that reaches
    # past the lot's edge, a reference could leave it where the MPC's geofence cannot follow
    fence_bound = np.tile(layout.fence.b - config.obca_margin, 4)  # the MPC's geofence keeps a margin too
    for n in range(1, 1 + E * d):
        b.constraint(geofence_rows(Z[:, n], spec, layout.fence), -np.inf, fence_bound,
                     min((n - 1) // d // K + 1, L), "geofence")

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
        for t in other.holds:  # the end pose, held while the other still moves
            keys.append(("vehicle hold", t, other.vehicle_id))
            columns.append(Z[:, E * d])
            poses.append(guess.states[E * d])
            elements.append(E - 1)
        A = np.concatenate([other.A, other.check_A, other.hold_A])
        b_other = np.concatenate([other.b, other.check_b, other.hold_b])
        n = len(keys)
        G0, g0 = body_rows(np.array(poses), spec)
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
    solver = ca.nlpsol(f"reference_{layout.vehicle_id}", "ipopt", nlp, config.solver.ipopt_options())
    return Nlp(solver, np.concatenate(b.w0), np.concatenate(b.lbw), np.concatenate(b.ubw),
                np.concatenate(b.lbg), np.concatenate(b.ubg), np.array(b.row_step), tuple(b.row_kind),
                state_index.reshape(1 + E * d, NX), input_index.reshape(E, d, NU), duration_index, dual_index)


def _first_element_relief(lb: np.ndarray, elements: list[int], margin: float,
                          start: float | None) -> np.ndarray:
    """Lower bounds of OBCA rows (lb per pair, pairs in the given elements), the separation row asking only
    for `start` instead of `margin` in the first element."""
    lower = np.tile(lb, (len(elements), 1))
    if start is not None:
        lower[np.array(elements) == 0, 0] -= margin - start
    return lower.ravel()


def node_times(n_steps: int, radau: Radau, config: ReferenceConfig) -> np.ndarray:
    """Times of the collocation nodes (1 + E d,) when every step lasts `step_duration`."""
    K, d = config.elements_per_step, len(radau.tau) - 1
    element_starts = np.repeat(config.step_duration / K * np.arange(n_steps * K), d)
    return np.append(0.0, element_starts + np.tile(radau.tau[1:], n_steps * K) * config.step_duration / K)


def nearby_references(layout: Layout, config: ReferenceConfig,
                      earlier: dict[str, Reference]) -> tuple[Earlier, ...]:
    """The earlier references at this problem's nodes where the two bodies may meet: body centres (guessed for
    this vehicle) closer than two body radii, the required distance and how far the solution may stray from
    the guess (`ReferenceConfig.stray_from_guess`). An earlier reference that goes on after this one ends
    (solved first after a reorder, or a neighbour's reference in a replan) is kept from this vehicle's held
    end pose too, at the collocation nodes' mean spacing (`hold_times`), where the bodies may meet then."""
    spec = layout.spec
    times = node_times(layout.n_steps, layout.radau, config)
    mine = layout.path.guess(times, spec)[0]
    radius = math.hypot(spec.length, spec.width) / 2
    reach = 2 * radius + layout.d_min + config.vehicle_margin + config.stray_from_guess
    out = []
    for vid, reference in earlier.items():
        theirs = reference.sample(times)
        gaps = body_corners(mine, spec).mean(axis=1) - body_corners(theirs, spec).mean(axis=1)
        near = np.flatnonzero(np.hypot(*gaps.T) < reach)
        near = near[near > 0]  # the start is fixed
        later = hold_times(times[-1], reference.duration, config)
        if later.size:
            gaps = body_corners(mine[-1:], spec).mean(axis=1) - body_corners(reference.sample(later),
                                                                             spec).mean(axis=1)
            later = later[np.hypot(*gaps.T) < reach]
        if near.size or later.size:
            out.append(Earlier(vid, reference, near, *body_rows(theirs[near], spec)).with_holds(later, spec))
    return tuple(out)


def hold_times(end: float, other_end: float, config: ReferenceConfig) -> np.ndarray:
    """Times in (end, other_end] at the collocation nodes' mean spacing (an element's length over the
    degree), other_end included: where a vehicle whose reference ends at `end` holds its end pose while an
    earlier reference still moves."""
    spacing = config.step_duration / (config.elements_per_step * config.degree)
    count = math.ceil((other_end - end) / spacing - 1e-9)
    return end + np.minimum(spacing * np.arange(1, count + 1), other_end - end) if count > 0 else np.zeros(0)


def initial_guess(layout: Layout, config: ReferenceConfig) -> Guess:
    """The strategy path sampled at the nodes, with the step duration as the duration of every step."""
    L, K, d = layout.n_steps, config.elements_per_step, config.degree
    durations = np.full(L, config.step_duration)
    states, inputs = layout.path.guess(node_times(L, layout.radau, config), layout.spec)
    return Guess(states, inputs[1:].reshape(L * K, d, NU), durations)


# ---------------------------------------------------------------- solution


def solved_reference(layout: Layout, config: ReferenceConfig, nlp: Nlp, x: np.ndarray) -> Reference:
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


def violations(nlp: Nlp, g: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(nlp.lbg - g, g - nlp.ubg), 0.0)


def diagnosis(nlp: Nlp, g: np.ndarray, lam_g: np.ndarray, tolerance: float) -> str:
    """The (up to three) strategy steps with the largest constraint violations, or, when the last iterate is
    feasible, the steps where the constraints bind hardest (largest multipliers)."""
    violation = violations(nlp, g)
    feasible = violation.max(initial=0.0) <= tolerance
    score, what = (np.abs(lam_g), "binding, multiplier") if feasible else (violation, "violated by")
    worst: dict[int, int] = {}
    for row in np.argsort(-score):
        if len(worst) == 3 or (not feasible and score[row] <= tolerance):
            break
        worst.setdefault(int(nlp.row_step[row]), int(row))
    return "; ".join(f"step {step}: {nlp.row_kind[row]} {what} {score[row]:.3g}"
                     for step, row in worst.items())