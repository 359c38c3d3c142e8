"""The MPC's nonlinear program, built once with parameters: problem (11) per vehicle and problem (3) for all.

Decision variables, constraints and their bounds are grouped by horizon node k = 1..N (node 0 is the measured
state, a parameter). Every node block has the same layout, so shifting a solution one period ahead, primal
and dual, is a roll of the blocks; that is the warm start of Algorithm 1, line 16.

Node block of one vehicle: u_{k-1} (a, omega), z_k (x, y, psi, v, delta), then per collision slot the OBCA
duals lam (4, the body) and mu (rows of the other polytope) and the margin slack. `NodeProgram` records where
each named variable and constraint lands in the block as it is declared; `add_vehicle` and `add_obca` return
those places (`VehicleIndex`, `ObcaIndex`), from which the controllers' layouts are made.

Stage cost (paper, Sec. V-B) on z_k - z_ref,k with Q = diag(100, 100, 100, 0, 0), the heading error measured
as 2 - 2 cos(psi - psi_ref) (periodic, ~ dpsi^2), plus (v_{k-1} omega_{k-1})^2 + a_{k-1}^2 and a comfort term
on delta_k^2. The paper writes psi^2 there: that penalises the absolute heading, which depends on the world
frame and pulls a car facing west (psi = pi) towards east; the authors' reference code uses delta^2, and so do
we (weight `steer_weight`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from rlcr.control.mpc_config import MpcConfig
from rlcr.control.stages import StagedSolver, stage_program
from rlcr.core.config import ConfigError
from rlcr.core.dynamics import rk4_casadi
from rlcr.core.geometry import Polytope, body_halfspaces
from rlcr.core.obca import body_dual_guesses, body_G_g, body_pair_dual_guesses, geofence_rows, obca_pair
from rlcr.core.solver import SolverOptions
from rlcr.scenario import VehicleSpec

SWEPT_ROWS = 3
"""Rows of an OBCA pair kept for the previous node's body against the same obstacle dual: separation and
balance (2)."""


def _span(used: dict[str, slice], name: str, size: int) -> slice:
    """The next `size` entries of a node block whose named parts so far are `used`; records it as `name`."""
    if name in used:
        raise AssertionError(f"{name!r} declared twice in one node block")
    start = max((part.stop for part in used.values()), default=0)
    used[name] = slice(start, start + size)
    return used[name]


def index_array(*parts: slice | int | None) -> np.ndarray:
    """The indices of slices and single indices (None skipped), in order."""
    return np.concatenate([np.arange(p.start, p.stop) if isinstance(p, slice) else np.array([p])
                           for p in parts if p is not None] or [np.zeros(0, dtype=int)]).astype(int)


@dataclass
class NodeProgram:
    """Variables and constraints grouped per node; assembles to one NLP with node blocks of one layout.

    Every variable and constraint is declared with a name, and its place in the node block is recorded as it
    is declared (`columns`, `rows`): the builders read their layouts from there instead of counting offsets.
    A variable is declared a "state", an "input" or (the default) a "local" of its node, a constraint as
    "dynamics" or (the default) a "path" constraint: the stage structure FATROP needs (rlcr.control.stages).
    """

    n_nodes: int
    x: list[list] = field(default_factory=list)
    lbx: list[list] = field(default_factory=list)
    ubx: list[list] = field(default_factory=list)
    g: list[list] = field(default_factory=list)
    lbg: list[list] = field(default_factory=list)
    ubg: list[list] = field(default_factory=list)
    columns: list[dict[str, slice]] = field(default_factory=list)
    rows: list[dict[str, slice]] = field(default_factory=list)
    kinds: dict[str, str] = field(default_factory=dict)
    cost: ca.SX = field(default_factory=lambda: ca.SX(0))

    def __post_init__(self) -> None:
        for name in ("x", "lbx", "ubx", "g", "lbg", "ubg"):
            setattr(self, name, [[] for _ in range(self.n_nodes)])
        self.columns = [{} for _ in range(self.n_nodes)]
        self.rows = [{} for _ in range(self.n_nodes)]

    def var(self, k: int, name: str, lb: np.ndarray, ub: np.ndarray, kind: str = "local") -> ca.SX:
        """A variable of node block k, its columns recorded as `columns[k][name]`; `kind` "state", "input" or
        "local"."""
        lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
        sym = ca.SX.sym(f"{name}_{k}", len(lb))
        _span(self.columns[k], name, len(lb))
        self._kind(name, kind, ("state", "input", "local"))
        self.x[k].append(sym)
        self.lbx[k].append(lb)
        self.ubx[k].append(ub)
        return sym

    def con(self, k: int, name: str, expr: ca.SX, lb: np.ndarray, ub: np.ndarray, kind: str = "path") -> None:
        """Constraints lb <= expr <= ub of node block k, their rows recorded as `rows[k][name]`; `kind`
        "dynamics" (z_k - f(z_{k-1}, u_{k-1}), one row per state) or "path"."""
        _span(self.rows[k], name, expr.shape[0])
        self._kind(name, kind, ("dynamics", "path"))
        self.g[k].append(expr)
        self.lbg[k].append(np.broadcast_to(np.asarray(lb, dtype=float), (expr.shape[0],)))
        self.ubg[k].append(np.broadcast_to(np.asarray(ub, dtype=float), (expr.shape[0],)))

    def _kind(self, name: str, kind: str, kinds: tuple[str, ...]) -> None:
        if kind not in kinds or self.kinds.setdefault(name, kind) != kind:
            raise AssertionError(f"{name!r} declared as {kind!r}: must be one of {kinds}, the same at every "
                                 f"node")

    def _of_kind(self, parts: dict[str, slice], kind: str) -> np.ndarray:
        return index_array(*(part for name, part in parts.items() if self.kinds[name] == kind))

    def assemble(self) -> tuple[dict, NodeBlocks]:
        for k in range(1, self.n_nodes):
            if self.columns[k] != self.columns[0] or self.rows[k] != self.rows[0]:
                raise AssertionError(f"node block {k} is laid out unlike node block 0")
        x = ca.vertcat(*[ca.vertcat(*blk) for blk in self.x])
        g = ca.vertcat(*[ca.vertcat(*blk) for blk in self.g])
        columns, rows = self.columns[0], self.rows[0]
        blocks = NodeBlocks(
            n_nodes=self.n_nodes,
            x_block=max((part.stop for part in self.columns[0].values()), default=0),
            g_block=max((part.stop for part in self.rows[0].values()), default=0),
            lbx=np.concatenate([np.concatenate(b) for b in self.lbx]),
            ubx=np.concatenate([np.concatenate(b) for b in self.ubx]),
            lbg=np.concatenate([np.concatenate(b) for b in self.lbg]),
            ubg=np.concatenate([np.concatenate(b) for b in self.ubg]),
            states=self._of_kind(columns, "state"), inputs=self._of_kind(columns, "input"),
            dynamics=self._of_kind(rows, "dynamics"),
        )
        return {"x": x, "g": g, "f": self.cost}, blocks


@dataclass(frozen=True, eq=False)
class NodeBlocks:
    """Sizes and bounds of an assembled NodeProgram."""

    n_nodes: int
    x_block: int
    g_block: int
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    states: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    """Columns of a block declared as states (NodeProgram.var's kind)."""
    inputs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    """Columns of a block declared as inputs."""
    dynamics: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    """Rows of a block declared as dynamics (NodeProgram.con's kind)."""

    def blocks(self, flat: np.ndarray, kind: str) -> np.ndarray:
        """A flat x- or g-vector as (n_nodes, block) rows."""
        block = self.x_block if kind == "x" else self.g_block
        return np.asarray(flat, dtype=float).reshape(self.n_nodes, block)

    @staticmethod
    def shift(blocks: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """Blocks one node ahead; the last block repeats (or is `last`)."""
        out = np.vstack([blocks[1:], blocks[-1:] if last is None else last[None, :]])
        return out


@dataclass(frozen=True)
class VehicleIndex:
    """Where add_vehicle put one vehicle's variables (columns) and constraints (rows) in every node block."""

    u: slice
    """u_{k-1}: a, omega."""
    z: slice
    """z_k: x, y, psi, v, delta."""
    dynamics: slice
    """Rows of z_k = f(z_{k-1}, u_{k-1})."""
    geofence: slice | None
    """Rows keeping the body corners inside the geofence; None without one."""

    @property
    def columns(self) -> np.ndarray:
        return index_array(self.u, self.z)

    @property
    def constraint_rows(self) -> np.ndarray:
        return index_array(self.dynamics, self.geofence)


@dataclass(frozen=True)
class ObcaIndex:
    """Where add_obca put one OBCA pair's variables (columns) and constraints (rows) in every node block."""

    lam: slice
    """The body's duals."""
    mu: slice
    """The other polytope's duals."""
    lam_prev: slice | None
    """The previous node's body's duals (the swept line); None without."""
    sigma: int
    """The margin slack's column."""
    pair: slice
    """Rows of the OBCA pair: separation, balance, dual norm."""
    swept: slice | None
    """Rows of the previous body against the same dual mu: separation, balance; None without."""

    @property
    def columns(self) -> np.ndarray:
        return index_array(self.lam, self.mu, self.lam_prev, self.sigma)

    @property
    def constraint_rows(self) -> np.ndarray:
        return index_array(self.pair, self.swept)


@dataclass(frozen=True)
class VehicleSymbols:
    """One vehicle's symbols per node k = 0..N (index 0 is the measured state), and their place in a node
    block."""

    z: list  # z_k, 5-vectors; z[0] is a parameter
    u: list  # u_k for k = 0..N-1
    body: list  # (G, g) of the body at z_k; body[0] is unused
    index: VehicleIndex


def add_vehicle(prog: NodeProgram, spec: VehicleSpec, cfg: MpcConfig, z0: ca.SX, z_ref: ca.SX, name: str,
                geofence: Polytope | None) -> VehicleSymbols:
    """Dynamics, limits, cost and geofence of one vehicle; z_ref is (N, 5) symbolic (nodes 1..N)."""
    f_dt = rk4_casadi(spec.wheelbase, cfg.tau)
    z, u, body = [z0], [], [None]
    fence = geofence.normalized() if geofence is not None else None
    fence_margin = cfg.obstacle_margin(spec)
    for k in range(1, cfg.horizon + 1):
        node = k - 1
        u_prev = prog.var(node, f"{name}_u", spec.input_lower, spec.input_upper, kind="input")
        z_k = prog.var(node, f"{name}_z", spec.state_lower, spec.state_upper, kind="state")
        prog.con(node, f"{name}_dynamics", z_k - f_dt(z[-1], u_prev), 0.0, 0.0, kind="dynamics")
        ref = z_ref[node, :].T
        dpsi = z_k[2] - ref[2]
        prog.cost += (cfg.position_weight * ((z_k[0] - ref[0]) ** 2 + (z_k[1] - ref[1]) ** 2)
                      + cfg.heading_weight * (2 - 2 * ca.cos(dpsi))
                      + cfg.steer_weight * z_k[4] ** 2
                      + cfg.steer_rate_weight * (z[-1][3] * u_prev[1]) ** 2
                      + cfg.accel_weight * u_prev[0] ** 2)
        if fence is not None:
            prog.con(node, f"{name}_geofence", geofence_rows(z_k, spec, fence), -np.inf,
                     np.tile(fence.b - fence_margin, 4))
        z.append(z_k)
        u.append(u_prev)
        body.append(body_G_g(z_k, spec))
    columns, rows = prog.columns[0], prog.rows[0]
    index = VehicleIndex(columns[f"{name}_u"], columns[f"{name}_z"], rows[f"{name}_dynamics"],
                         rows.get(f"{name}_geofence"))
    return VehicleSymbols(z, u, body, index)


def add_obca(prog: NodeProgram, node: int, name: str, G: ca.SX, g: ca.SX, A: ca.SX, b: ca.SX, d_min: float,
             margin: float, penalty: float, previous: tuple[ca.SX, ca.SX] | None = None) -> ObcaIndex:
    """OBCA dist >= d_min + margin between a body (G, g) and a polytope (A, b) at one node.

    d_min is hard; the margin is soft (slack sigma in [0, margin], cost penalty * sigma): a state already
    inside the margin (after a braking plan, or a plant that strays) leaves the problem feasible instead of
    trapping the vehicle in failures. (The distributed MPC tightens the slack bounds per solve from its guess:
    see VehicleController._margin_slack.) d_min stays hard at every node: softened, two vehicles can plan
    through each other, each trusting the other to give way. Variables: lam, mu, sigma.

    `previous` (the body (G, g) at the node before) asks one separating line for both bodies: the obstacle's
    dual mu is shared, the previous body gets its own lam_prev (between mu and sigma), and its separation and
    balance rows follow the pair's (SWEPT_ROWS). Both bodies then lie beyond the same line, hence their convex
    hull and every body in between on the chord: with the inter-sample deviation in the margin, the distance
    holds between the nodes too, also where a corner passes a corner (rlcr.control.clearance).

    Returns where the pair's variables and rows sit in the node block (the same at every node).
    """
    lam = prog.var(node, f"{name}_lam", np.zeros(G.shape[0]), np.full(G.shape[0], np.inf))
    mu = prog.var(node, f"{name}_mu", np.zeros(A.shape[0]), np.full(A.shape[0], np.inf))
    if previous is not None:
        lam_prev = prog.var(node, f"{name}_lam_prev", np.zeros(G.shape[0]), np.full(G.shape[0], np.inf))
    sigma = prog.var(node, f"{name}_sigma", np.zeros(1), np.full(1, margin))
    pair = obca_pair(G, g, A, b, lam, mu, d_min + margin - sigma)
    prog.con(node, f"{name}_pair", pair.expr, pair.lb, pair.ub)
    if previous is not None:
        G_prev, g_prev = previous
        swept = obca_pair(G_prev, g_prev, A, b, lam_prev, mu, d_min + margin - sigma)
        # the dual norm row is the pair's: mu is shared
        prog.con(node, f"{name}_swept", swept.expr[:SWEPT_ROWS], swept.lb[:SWEPT_ROWS], swept.ub[:SWEPT_ROWS])
    prog.cost += penalty * sigma
    columns, rows = prog.columns[node], prog.rows[node]
    return ObcaIndex(columns[f"{name}_lam"], columns[f"{name}_mu"], columns.get(f"{name}_lam_prev"),
                     columns[f"{name}_sigma"].start, rows[f"{name}_pair"], rows.get(f"{name}_swept"))


def pose_polytope_sym(pose: ca.SX, spec: VehicleSpec) -> tuple[ca.SX, ca.SX]:
    """Body polytope of a parametric pose (x, y, psi)."""
    G, g = body_halfspaces(pose[0], pose[1], pose[2], spec, lib=ca)
    return ca.vertcat(*[ca.horzcat(*row) for row in G]), ca.vertcat(*g)


def build_solver(name: str, nlp: dict, options: SolverOptions, warm: bool,
                 nodes: NodeBlocks | None = None,
                 iteration_callback: ca.Callback | None = None) -> ca.Function | StagedSolver:
    """The solver of an assembled program by `options.method`: IPOPT's nlpsol, `warm` starting from the given
    primal and dual values, or FATROP on the program laid out stage by stage (`nodes`, its layout, needed;
    rlcr.control.stages), `warm` from primal values. Both are called alike. Their functions are not compiled:
    their evaluations are a small part of a solve's CPU time, so a compile (most of a minute with gcc) would
    save little. IPOPT calls `iteration_callback` at every iteration; a non-zero return stops the solve."""
    if iteration_callback is not None and options.method != "ipopt":
        raise ConfigError(f"solver {name!r}: an iteration callback needs IPOPT, not {options.method!r}")
    if options.method == "fatrop":
        if nodes is None:
            raise ConfigError(f"solver {name!r}: method 'fatrop' needs the program's node blocks")
        return StagedSolver(name, stage_program(nlp, nodes), options.fatrop_options(warm))
    opts = options.ipopt_options(warm)
    if iteration_callback is not None:
        opts["iteration_callback"] = iteration_callback
    return ca.nlpsol(name, "ipopt", nlp, opts)


def padded_obstacle(poly: Polytope, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-normal (A, b) of an obstacle with `rows` rows; extra rows repeat the last one (harmless for
    OBCA)."""
    unit = poly.normalized()
    m = len(unit.b)
    if m > rows:
        raise ValueError(f"obstacle has {m} faces, more than the {rows} rows of an obstacle slot")
    idx = np.minimum(np.arange(rows), m - 1)
    return unit.A[idx], unit.b[idx]


PARKED_OFFSET = 1.0e4
"""Where an unused slot's polytope is put (m): far from everything, so its OBCA is slack."""


def parked_obstacle(rows: int) -> tuple[np.ndarray, np.ndarray]:
    far = (PARKED_OFFSET, PARKED_OFFSET + 1)
    return padded_obstacle(Polytope.box(far, far), rows)


class ObstacleSlots:
    """Which obstacle sits in each of K slots: the K nearest to a predicted path, slots kept while they stay.

    An unused slot holds a parked box far away (its OBCA constraint is slack). `fresh` lists the slots whose
    obstacle changed at the last assignment: their duals need a new guess.
    """

    def __init__(self, obstacles: tuple[Polytope, ...], n_slots: int, spec: VehicleSpec, reach_margin: float):
        self.rows = max([4] + [len(p.b) for p in obstacles])
        self.polytopes = [padded_obstacle(p, self.rows) for p in obstacles]
        self.vertices = [p.vertices for p in obstacles]
        self.parked = parked_obstacle(self.rows)
        self.n_slots = min(n_slots, len(obstacles))
        self.slots: list[int | None] = [None] * self.n_slots
        self.fresh: set[int] = set(range(self.n_slots))
        # the body reaches this far from the rear axle; reach_margin more (MpcConfig.slot_reach) covers the
        # plan moving within a period
        self.reach = math.hypot(max(spec.front_length, spec.rear_overhang), spec.width / 2) + reach_margin

    def reset(self) -> None:
        self.slots = [None] * self.n_slots

    def assign(self, path: np.ndarray) -> int:
        """Fill the slots for rear-axle positions path (M, >=2); returns how many obstacles within reach of
        the path found no slot."""
        if not self.polytopes:
            self.fresh = set()
            return 0
        gaps = np.array([_path_gap(path[:, :2], A, b) for A, b in self.polytopes])
        order = [int(i) for i in np.argsort(gaps)]
        wanted = order[:self.n_slots]
        overflow = sum(1 for i in order[self.n_slots:] if gaps[i] < self.reach)
        keep = [i if i in wanted else None for i in self.slots]
        free = [i for i in wanted if i not in keep]
        self.fresh = set()
        for s, i in enumerate(keep):
            if i is None and free:
                keep[s] = free.pop(0)
                self.fresh.add(s)
        self.slots = keep
        return overflow

    def covers(self, path: np.ndarray) -> bool:
        """Whether every obstacle within reach of the rear-axle positions path (M, >=2) is in a slot."""
        return all(i in self.slots or _path_gap(path[:, :2], A, b) >= self.reach
                   for i, (A, b) in enumerate(self.polytopes))

    def polytope(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        i = self.slots[s]
        return self.parked if i is None else self.polytopes[i]

    def params(self) -> list[np.ndarray]:
        """Slot parameters in NLP order: every A (row-major), then every b."""
        return [self.polytope(s)[0].ravel() for s in range(self.n_slots)] + \
               [self.polytope(s)[1] for s in range(self.n_slots)]

    def active_vertices(self) -> list[np.ndarray]:
        return [self.vertices[i] for i in self.slots if i is not None]


def _path_gap(points: np.ndarray, A: np.ndarray, b: np.ndarray) -> float:
    """A lower bound on the distance from the path's points (M, 2) to the polytope (unit rows): the largest
    row gap."""
    return float((points @ A.T - b).max(axis=1).min())


def slot_symbols(n_slots: int, rows: int) -> tuple[list, list]:
    return ([ca.SX.sym(f"A{s}", rows, 2) for s in range(n_slots)],
            [ca.SX.sym(f"b{s}", rows) for s in range(n_slots)])


def slot_param_vector(A: list, b: list) -> ca.SX:
    return ca.vertcat(*[ca.vec(a.T) for a in A], *b)


def dual_guesses(poses: np.ndarray, spec: VehicleSpec,
                 others: np.ndarray | tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """OBCA duals per node for bodies at poses (M, >=3) against a fixed polytope (A, b) or against another
    body at poses (M, >=3): lam (M, 4) and mu (M, rows)."""
    if isinstance(others, tuple):
        return body_dual_guesses(np.asarray(poses, dtype=float), spec, *others)
    return body_pair_dual_guesses(poses, others, spec)
