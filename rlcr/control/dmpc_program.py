"""Problem (11) built for any number of OBCA pairs, the solvers of each size, and the pairs a solve needs.

A solve's time grows with the OBCA pairs in the program (the obstacle slots and one pair per other vehicle:
each pair brings its duals and rows at every node), yet a pair can bind only where the two bodies come near.
So the distributed MPC keeps the full program's layout (every slot, every other vehicle: `DmpcLayout`) for its
guesses and solutions, and solves a smaller program holding only the pairs that are near along the guess
(`pair_gaps` below `MpcConfig.pair_reach`); its columns and rows are picked out of the full layout
(`PairMap`) and written back. The plan is kept only if every pair left out keeps its margin along it: the
bodies' bounding discs, node by node (and, against an obstacle, between nodes), are at least d_min plus the
pair's margin apart, which implies what the pair's OBCA constraint would demand. Otherwise the pairs that fall
short join and the problem is solved again. With `MpcConfig.fence_reach`, the geofence's rows (four corners
per side, at every node: most of the rows of a program with few pairs) are treated alike: in the program
only where a corner comes within that reach of the fence along the guess, and joining if the plan crosses
them (`fence_gap`).

`DmpcSolvers` builds each size's program and solvers when first asked for and keeps them: they depend on the
vehicle model, the lot's geofence, d_min and the MPC settings only, so the vehicles of a closed loop share
them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rlcr.control.mpc_config import MpcConfig
from rlcr.control.mpc_problem import (
    NodeBlocks,
    NodeProgram,
    ObcaIndex,
    VehicleIndex,
    add_obca,
    add_vehicle,
    build_solver,
    index_array,
    pose_polytope_sym,
    slot_param_vector,
    slot_symbols,
)
from rlcr.core.dynamics import NX
from rlcr.core.geometry import Polytope, body_corners
from rlcr.core.obca import body_G_g
from rlcr.core.vehicle import VehicleSpec


@dataclass(frozen=True, eq=False)
class DmpcLayout:
    """Where problem (11)'s variables (columns) and constraints (rows) sit in every node block, as recorded
    while they were declared."""

    vehicle: VehicleIndex
    """The vehicle's own input, state, dynamics and geofence."""
    obstacles: tuple[ObcaIndex, ...]
    """OBCA against each obstacle slot, with the swept line."""
    vehicles: tuple[ObcaIndex, ...]
    """OBCA against each other vehicle, in `VehicleController.others` order."""

    @property
    def duals(self) -> np.ndarray:
        """Every OBCA column: duals and margin slacks."""
        pairs = (*self.obstacles, *self.vehicles)
        return index_array(*(i for p in pairs for i in (p.lam, p.mu, p.lam_prev, p.sigma)))

    @property
    def columns(self) -> np.ndarray:
        """Every column named here, part by part (each column once: tests/test_mpc_layout.py)."""
        return np.concatenate([self.vehicle.columns, *[p.columns for p in (*self.obstacles, *self.vehicles)]])

    @property
    def constraint_rows(self) -> np.ndarray:
        """Every constraint row named here, part by part."""
        return np.concatenate([self.vehicle.constraint_rows,
                               *[p.constraint_rows for p in (*self.obstacles, *self.vehicles)]])


@dataclass(frozen=True, eq=False)
class DmpcProgram:
    """Problem (11) with `n_obstacles` obstacle slots and `n_vehicles` other vehicles."""

    n_obstacles: int
    n_vehicles: int
    nlp: dict
    """x, g, f and the parameter vector p: z0, z_ref (N x 5, row by row), each slot's A (row-major), each
    slot's b, each vehicle's poses (N x 3, row by row), the extra vehicle margins (vehicles x N)."""
    nodes: NodeBlocks
    layout: DmpcLayout


def build_program(spec: VehicleSpec, d_min: float, fence: Polytope | None, config: MpcConfig, rows: int,
                  n_obstacles: int, n_vehicles: int) -> DmpcProgram:
    """Problem (11) for one vehicle against `n_obstacles` obstacle slots (polytopes of `rows` rows, given as
    parameters) and `n_vehicles` other vehicles (their predicted poses as parameters)."""
    N = config.horizon
    z0 = ca.SX.sym("z0", NX)
    z_ref = ca.SX.sym("z_ref", N, NX)
    obs_A, obs_b = slot_symbols(n_obstacles, rows)
    poses = [ca.SX.sym(f"pose_{j}", N, 3) for j in range(n_vehicles)]
    # extra margin (m) against another vehicle, per vehicle and node: an old prediction's inflation, the pass
    # margin
    extra = ca.SX.sym("extra", n_vehicles * N)
    prog = NodeProgram(N)
    me = add_vehicle(prog, spec, config, z0, z_ref, "ego", fence)
    m_obs, m_veh, rho = config.obstacle_margin(spec), config.vehicle_margin(spec), config.margin_penalty
    slots: dict[int, ObcaIndex] = {}  # the same at every node (NodeProgram.assemble checks)
    vehicles: dict[int, ObcaIndex] = {}
    for k in range(1, N + 1):
        G, g = me.body[k]
        previous = body_G_g(z0, spec) if k == 1 else me.body[k - 1]
        for s in range(n_obstacles):
            slots[s] = add_obca(prog, k - 1, f"o{s}", G, g, obs_A[s], obs_b[s], d_min, m_obs, rho, previous)
        for j, pose in enumerate(poses):
            A, b = pose_polytope_sym(pose[k - 1, :].T, spec)
            vehicles[j] = add_obca(prog, k - 1, f"v{j}", G, g, A, b, d_min + extra[j * N + k - 1], m_veh, rho)
    nlp, nodes = prog.assemble()
    layout = DmpcLayout(me.index, tuple(slots[s] for s in range(n_obstacles)),
                        tuple(vehicles[j] for j in range(n_vehicles)))
    nlp["p"] = ca.vertcat(z0, ca.vec(z_ref.T), slot_param_vector(obs_A, obs_b), *[ca.vec(P.T) for P in poses],
                          extra)
    return DmpcProgram(n_obstacles, n_vehicles, nlp, nodes, layout)


class IterationBudget(ca.Callback):
    """IPOPT's iteration callback that stops a solve when the iterations left in the control period are
    spent (RecoveryConfig.period_max_iter). A vehicle sets `left` at the start of its period; every solve
    of the period draws on it (`DmpcSolvers.solve`)."""

    def __init__(self) -> None:
        ca.Callback.__init__(self)
        self.left: int | None = None
        """Iterations left in this period; None: no budget."""
        self.calls = 0
        """Calls in the current solve: IPOPT calls once per iteration and once at its start."""
        self.construct("period_iteration_budget", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity(0, 0)  # the iterate is not needed: nothing is copied out of IPOPT

    def eval(self, arg: list) -> list:
        self.calls += 1
        return [int(self.left is not None and self.calls - 1 >= self.left)]


class DmpcSolvers:
    """Programs and solvers of problem (11) by size, built when first asked for and kept.

    A warm-started solver (from a shifted solution, duals included) and a cold one (the solver's own barrier
    start) per size. Shared by controllers in one process; a copy sent to another process starts empty.
    With RecoveryConfig.period_max_iter, the IPOPT solvers stop on the period's iteration budget (FATROP's
    take no iteration callback: once the budget is spent, `solve` skips the period's later solves only).
    """

    def __init__(self) -> None:
        self._programs: dict[tuple, DmpcProgram] = {}
        self._solvers: dict[tuple, object] = {}
        self.build_s = 0.0
        """Seconds spent building programs and solvers so far."""
        self.budget = IterationBudget()
        """The iterations left in the current control period of the vehicle solving (one at a time)."""

    def __getstate__(self) -> dict:
        return {}  # casadi solvers stay in the process that built them

    def __setstate__(self, state: dict) -> None:
        self.__init__()

    @staticmethod
    def _key(spec: VehicleSpec, d_min: float, fence: Polytope | None, config: MpcConfig, rows: int,
             n_obstacles: int, n_vehicles: int) -> tuple:
        shape = None if fence is None else (np.asarray(fence.A).tobytes(), np.asarray(fence.b).tobytes())
        return spec, float(d_min), shape, config, rows, n_obstacles, n_vehicles

    def program(self, spec: VehicleSpec, d_min: float, fence: Polytope | None, config: MpcConfig, rows: int,
                n_obstacles: int, n_vehicles: int) -> tuple[tuple, DmpcProgram]:
        """The program of this size (and its key for `solver`)."""
        key = self._key(spec, d_min, fence, config, rows, n_obstacles, n_vehicles)
        if key not in self._programs:
            started = time.perf_counter()
            self._programs[key] = build_program(spec, d_min, fence, config, rows, n_obstacles, n_vehicles)
            self.build_s += time.perf_counter() - started
        return key, self._programs[key]

    def solver(self, key: tuple, warm: bool):
        """The warm or cold solver of the program `key` names (from `program`)."""
        if (key, warm) not in self._solvers:
            program, config = self._programs[key], key[3]
            name = f"dmpc_{program.n_obstacles}o{program.n_vehicles}v" + ("" if warm else "_cold")
            started = time.perf_counter()
            budgeted = config.recovery.period_max_iter is not None and config.solver.method == "ipopt"
            self._solvers[key, warm] = build_solver(name, program.nlp, config.solver, warm=warm,
                                                    nodes=program.nodes,
                                                    iteration_callback=self.budget if budgeted else None)
            self.build_s += time.perf_counter() - started
        return self._solvers[key, warm]

    def solve(self, key: tuple, warm: bool, **args) -> tuple[dict, dict] | None:
        """One solve of the program `key` names (`solver`'s arguments): its result and statistics, drawn
        from the period's iteration budget; None, without solving, when the budget is spent."""
        solver, budget = self.solver(key, warm), self.budget
        if budget.left is not None and budget.left <= 0:
            return None
        budget.calls = 0
        raw = solver(**args)
        stats = solver.stats()
        if budget.left is not None:
            budget.left -= int(stats["iter_count"])
        return raw, stats

    @property
    def sizes_built(self) -> int:
        """How many solvers have been built."""
        return len(self._solvers)


@dataclass(frozen=True)
class PairSet:
    """The OBCA pairs of a solve: obstacle slots and other vehicles (indices into the full program's), and
    whether the geofence's rows are in it (they bind only near the fence, as a pair only near its body)."""

    obstacles: tuple[int, ...]
    vehicles: tuple[int, ...]
    fence: bool = True

    def __or__(self, other: PairSet) -> PairSet:
        return PairSet(tuple(sorted({*self.obstacles, *other.obstacles})),
                       tuple(sorted({*self.vehicles, *other.vehicles})), self.fence or other.fence)

    def __len__(self) -> int:
        return len(self.obstacles) + len(self.vehicles)

    def keys(self) -> set[tuple[str, int]]:
        """The pairs as ("o", slot) and ("v", vehicle)."""
        return {("o", s) for s in self.obstacles} | {("v", j) for j in self.vehicles}


@dataclass(frozen=True, eq=False)
class PairMap:
    """Where a smaller program's columns and rows sit in the full program's node blocks."""

    full_columns: np.ndarray
    columns: np.ndarray
    """The smaller program's columns, entry by entry the full program's `full_columns`."""
    full_rows: np.ndarray
    rows: np.ndarray

    @staticmethod
    def of(full: DmpcLayout, sub: DmpcLayout, pairs: PairSet, nodes: NodeBlocks) -> PairMap:
        """The map of `sub`, the program of `pairs`, into `full`; every column and row of `sub` is mapped."""
        parts = [(full.vehicle, sub.vehicle)]
        parts += [(full.obstacles[s], sub.obstacles[i]) for i, s in enumerate(pairs.obstacles)]
        parts += [(full.vehicles[j], sub.vehicles[i]) for i, j in enumerate(pairs.vehicles)]
        full_columns = np.concatenate([f.columns for f, _ in parts])
        columns = np.concatenate([s.columns for _, s in parts])
        fence = full.vehicle.geofence if sub.vehicle.geofence is not None else None  # else left out
        full_rows = np.concatenate([index_array(full.vehicle.dynamics, fence),
                                    *[f.constraint_rows for f, _ in parts[1:]]])
        rows = np.concatenate([s.constraint_rows for _, s in parts])
        if sorted(columns) != list(range(nodes.x_block)) or sorted(rows) != list(range(nodes.g_block)):
            raise AssertionError("a smaller program's layout is not covered by its pairs' columns and rows")
        return PairMap(full_columns, columns, full_rows, rows)


def disc_centres(poses: np.ndarray, spec: VehicleSpec) -> np.ndarray:
    """Centres (M, 2) of the bodies at rear-axle poses (M, >=3)."""
    poses = np.asarray(poses, dtype=float)
    ahead = spec.length / 2 - spec.rear_overhang
    return poses[:, :2] + ahead * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])


def disc_radius(spec: VehicleSpec) -> float:
    """Radius of the disc about the body's centre that holds the body."""
    return 0.5 * float(np.hypot(spec.length, spec.width))


def pair_gaps(nodes: np.ndarray, obstacles: list[tuple[np.ndarray, np.ndarray] | None],
              others: list[np.ndarray], extra: np.ndarray, spec: VehicleSpec, d_min: float,
              obstacle_margin: float, vehicle_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """How far (m) each pair stays beyond its OBCA constraint's distance along a plan, a lower bound from the
    bodies' bounding discs: per obstacle slot (inf for an empty one) and per other vehicle.

    `nodes` (N + 1, >=3) are the plan's rear-axle poses from the measured state on; `obstacles` the slots'
    polytopes (A, b) with unit rows (None: empty); `others` the other vehicles' predictions (N + 1, >=3) for
    the same periods; `extra` (vehicles, N) their extra margins. Against an obstacle the bound holds between
    nodes too, as the swept line demands: a polytope's row gap changes by at most the distance moved, so
    along an interval it is at least the smaller end's less half the interval's length. Against another
    vehicle it holds at the nodes, as the OBCA pair does (the pass margin in `extra` covers the dip between
    nodes)."""
    centres, radius = disc_centres(nodes, spec), disc_radius(spec)
    half_steps = 0.5 * np.linalg.norm(np.diff(centres, axis=0), axis=1)
    obstacle_gaps = np.full(len(obstacles), np.inf)
    for s, polytope in enumerate(obstacles):
        if polytope is None:
            continue
        A, b = polytope
        rows = (centres @ A.T - b).max(axis=1)  # a lower bound on each centre's distance
        between = np.minimum(rows[:-1], rows[1:]) - half_steps
        obstacle_gaps[s] = between.min() - radius - d_min - obstacle_margin
    vehicle_gaps = np.full(len(others), np.inf)
    for j, other in enumerate(others):
        apart = np.linalg.norm(centres[1:] - disc_centres(other[1:], spec), axis=1)
        vehicle_gaps[j] = (apart - 2 * radius - extra[j]).min() - d_min - vehicle_margin
    return obstacle_gaps, vehicle_gaps


def fence_gap(nodes: np.ndarray, fence: Polytope | None, spec: VehicleSpec, margin: float) -> float:
    """How far (m) the body's corners stay inside the geofence's rows (each side less `margin`, as the
    program's fence rows demand) at the plan's nodes (N + 1, >=3) after the first (the measured state is not
    constrained); inf without a fence."""
    if fence is None:
        return np.inf
    return float(-fence_lack(np.asarray(nodes, dtype=float)[1:], fence, spec, margin).max())


def fence_lack(path: np.ndarray, fence: Polytope, spec: VehicleSpec, margin: float) -> np.ndarray:
    """How far (m) each body corner at the poses `path` (N, >=3) reaches beyond each of the geofence's rows
    less `margin` (negative: inside), (N, 4 x rows), corner by corner in body_corners' order, as the
    program's fence rows (geofence_rows)."""
    unit = fence.normalized()
    corners = body_corners(np.asarray(path, dtype=float), spec)  # (N, 4, 2)
    return (corners @ unit.A.T - (unit.b - margin)).reshape(len(corners), -1)


def pairs_within(obstacle_gaps: np.ndarray, vehicle_gaps: np.ndarray, reach: float,
                 fence_gap: float = -np.inf, fence_reach: float | None = None) -> PairSet:
    """The pairs whose gap (pair_gaps) is below `reach`, with the fence if its gap (fence_gap) is below
    `fence_reach` (default `reach`)."""
    return PairSet(tuple(int(s) for s in np.flatnonzero(obstacle_gaps < reach)),
                   tuple(int(j) for j in np.flatnonzero(vehicle_gaps < reach)),
                   bool(fence_gap < (reach if fence_reach is None else fence_reach)))
