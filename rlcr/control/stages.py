"""The MPC's program laid out stage by stage for FATROP, and a FATROP solver that is called with, and returns,
the node-block layout of `rlcr.control.mpc_problem.NodeProgram`.

FATROP solves optimal control problems: variables in stage order x_0 u_0 x_1 u_1 ... x_K u_K, constraints in
the order dyn_0 path_0 dyn_1 path_1 ... path_K, where dyn_j is x_{j+1} - F(x_j, u_j) (the identity on x_{j+1})
and path_j, like the Hessian of the Lagrangian, involves x_j and u_j only. Its KKT systems are solved by a
Riccati recursion over the stages, dense within each stage.

NodeProgram's node blocks are not in that order: block k - 1 holds u_{k-1}, z_k and node k's OBCA duals, and
the swept line at node k reads z_{k-1}. `stage_program` lays the same program out anew:

- stage 0 holds u_0, and no state;
- node k becomes a chain of stages: one per group of locals (the variables that are neither states nor
  inputs and the path rows that read them: one OBCA pair's duals and slack, with its rows), then a last one
  for the node itself, holding z_k and u_k and the rows without locals (the geofence). Each stage before the
  last holds a copy of z_k as its states, the copies chained by rows z^(j+1) - z^(j) = 0; the dynamics rows
  z_k - f(z_{k-1}, u_{k-1}) lead into the first copy;
- rows that read the previous node's states (the swept lines) read copies of those states, carried as extra
  states from the node's first stage (rows p^(0) - z_{k-1} = 0) as far as the last stage that needs them.

Small stages keep the recursion's dense blocks small: one stage per node (some 90 variables with K = 4 slots
and 3 other vehicles) took ten times as long per iteration. The copies add variables and rows, linear ones.
Multipliers are not carried over: FATROP starts from primal values only.

Twins: CasADi 3.8.2's FATROP interface counts per stage the variables with equal bounds (equalities to
FATROP) and those with finite ones (inequalities), and when a count changes between two calls it builds its
FATROP solver anew without the options it was given, which then solves with FATROP's defaults (tolerance
1e-8, barrier start 0.1) and fails on problems it solves otherwise. A margin slack fixed at 0 (the margin
kept hard) is an equality, a relaxed one an inequality, and which are relaxed changes from period to period.
So every local with finite bounds gets a twin, a variable of its stage in no cost and no row, fixed at 0
while the local is free and free in [0, 1] while it is fixed: each stage keeps its counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np

from rlcr.core.solver import FATROP_SUCCESS_STATUSES, fatrop_status


class NodeLayout(Protocol):
    """What stage_program reads of a node-block layout (rlcr.control.mpc_problem.NodeBlocks)."""

    n_nodes: int
    x_block: int
    g_block: int
    states: np.ndarray
    inputs: np.ndarray
    dynamics: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray


@dataclass(frozen=True, eq=False)
class StagedProgram:
    """A node-block program laid out stage by stage, and the maps between the two layouts."""

    nlp: dict
    """The program's x, g, f and p, x and g in stage order."""
    nx: tuple[int, ...]
    """States per stage, stages 0..K."""
    nu: tuple[int, ...]
    """Controls per stage."""
    ng: tuple[int, ...]
    """Path rows per stage."""
    source: np.ndarray
    """Per staged variable, the node-block column whose value it starts from (a copy: the column copied)."""
    columns: np.ndarray
    """Per node-block column, its staged variable."""
    rows: np.ndarray
    """Per node-block row, its staged row."""
    twins: np.ndarray
    """The staged twin variables (see `stage_program`)."""
    twinned: np.ndarray
    """Per twin, the node-block column it balances."""

    @property
    def structure(self) -> dict:
        """CasADi's FATROP options that give it the stages."""
        return {"structure_detection": "manual", "N": len(self.nx) - 1, "nx": list(self.nx),
                "nu": list(self.nu), "ng": list(self.ng)}

    def primal(self, x: np.ndarray) -> np.ndarray:
        """Staged values of node-block values x: every copy starts at the value it copies."""
        return np.asarray(x, dtype=float).ravel()[self.source]

    def x_bounds(self, lbx: np.ndarray, ubx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Staged variable bounds; copies are free (their rows tie them), a twin is fixed at 0 while the
        column it balances is free and lies in [0, 1] while that one is fixed."""
        lbx, ubx = np.ravel(lbx), np.ravel(ubx)
        lb, ub = np.full(len(self.source), -np.inf), np.full(len(self.source), np.inf)
        lb[self.columns], ub[self.columns] = lbx, ubx
        lb[self.twins] = 0.0
        ub[self.twins] = np.where(lbx[self.twinned] == ubx[self.twinned], 1.0, 0.0)
        return lb, ub

    def g_bounds(self, lbg: np.ndarray, ubg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Staged row bounds; the copy rows are equalities."""
        n_rows = int(self.nlp["g"].shape[0])
        lb, ub = np.zeros(n_rows), np.zeros(n_rows)
        lb[self.rows], ub[self.rows] = np.ravel(lbg), np.ravel(ubg)
        return lb, ub


@dataclass
class _Stage:
    states: list = field(default_factory=list)
    """(symbol, the node-block column it starts from, "own" (that column's symbol), "copy" or "twin")"""
    controls: list = field(default_factory=list)
    path: list = field(default_factory=list)
    """(expression, its node-block row)"""
    gap: list = field(default_factory=list)
    """The rows into the next stage (node-block row, or -1 for a copy row)."""


def _groups(locals_of: dict[int, set[int]], local_columns: set[int]) -> list[tuple[list[int], list[int]]]:
    """The locals that share rows, each group with its rows: (columns, rows), ordered by first column."""
    parent = {c: c for c in local_columns}

    def root(c: int) -> int:
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    for cols in locals_of.values():
        first, *rest = sorted(cols)
        for c in rest:
            parent[root(c)] = root(first)
    groups: dict[int, tuple[list[int], list[int]]] = {}
    for c in sorted(local_columns):
        groups.setdefault(root(c), ([], []))[0].append(c)
    for row, cols in locals_of.items():
        groups[root(next(iter(cols)))][1].append(row)
    return sorted(groups.values(), key=lambda group: group[0][0])


def stage_program(nlp: dict, nodes: NodeLayout) -> StagedProgram:
    """`nlp` (assembled by NodeProgram, its layout `nodes`) laid out stage by stage; ValueError if its
    structure does not allow it (a path row reading an input, or another node's locals)."""
    x, g = nlp["x"], nlp["g"]
    N, xb, gb = nodes.n_nodes, nodes.x_block, nodes.g_block
    states, inputs, dynamics = (set(map(int, a)) for a in (nodes.states, nodes.inputs, nodes.dynamics))
    if not states or len(dynamics) != len(states) or not x.is_valid_input():
        raise ValueError("a staged program needs one dynamics row per state and a symbolic x")
    jac_rows, jac_cols = (np.asarray(a) for a in ca.jacobian_sparsity(g, x).get_triplet())
    reads: dict[int, list[int]] = {}
    for r, c in zip(jac_rows.tolist(), jac_cols.tolist()):
        reads.setdefault(r, []).append(c)
    sym = [x[i] for i in range(x.shape[0])]
    stage0 = _Stage()
    stage0.controls = [(sym[c], c, "own") for c in sorted(inputs)]
    toggles = set(np.flatnonzero(np.isfinite(nodes.lbx) & np.isfinite(nodes.ubx)).tolist())
    stages = [stage0]
    order: list[int] | None = None  # the states in the order of the dynamics rows
    for b in range(N):
        base, prev = b * xb, (b - 1) * xb
        locals_of: dict[int, set[int]] = {}  # path row -> the locals it reads
        plain: list[int] = []  # path rows without locals
        previous: dict[int, set[int]] = {}  # path row -> the previous node's states it reads
        state_of: dict[int, int] = {}  # dynamics row -> its state
        for r in range(gb):
            row = b * gb + r
            here = {c - base for c in reads.get(row, []) if base <= c < base + xb}
            before = {c - prev for c in reads.get(row, []) if prev <= c < base}
            if len(here) + len(before) != len(reads.get(row, [])) or not before <= states:
                raise ValueError(f"row {r} of node block {b} reads variables outside its own node block and "
                                 f"the previous node's states")
            if r in dynamics:
                next_state = here & states
                if len(next_state) != 1 or not here <= states | inputs:
                    raise ValueError(f"dynamics row {r} must read one state of its node and no locals")
                state_of[r] = next_state.pop()
            elif here & inputs:
                raise ValueError(f"path row {r} of node block {b} reads an input")
            else:
                if here - states:
                    locals_of[row] = here - states
                else:
                    plain.append(row)
                if before:
                    previous[row] = before
        row_order = [state_of[r] for r in sorted(dynamics)]
        if sorted(row_order) != sorted(states) or (order is not None and row_order != order):
            raise ValueError("the dynamics rows must give each state one row, in the same order at every "
                             "node")
        order = row_order
        all_locals = set(range(xb)) - states - inputs
        groups = _groups(locals_of, all_locals)
        carried = sorted(set().union(*previous.values())) if previous else []
        needs = [any(row in previous for row in rows) for _, rows in groups]
        ego_needs = any(row in previous for row in plain)
        # groups that read the previous node first, so its states are carried as briefly as possible
        chain = [grp for grp, need in zip(groups, needs) if need] + [grp for grp, need in zip(groups, needs)
                                                                     if not need]
        carry_to = len(chain) if ego_needs else sum(needs) - 1  # the last stage of the chain that needs them
        z_orig = ca.vertcat(*[sym[base + c] for c in order])
        p_orig = ca.vertcat(*[sym[prev + c] for c in carried]) if carried else ca.SX(0, 1)
        last_z, last_p = None, None
        for j, (columns, rows) in enumerate([*chain, ([], plain)]):
            ego = j == len(chain)
            z = z_orig if ego else ca.SX.sym(f"z{b + 1}_{j}", len(order))
            p = ca.SX.sym(f"p{b + 1}_{j}", len(carried)) if j <= carry_to else None
            into = stages[-1].gap  # the rows into this stage
            if j == 0:
                dyn_rows = [b * gb + r for r in sorted(dynamics)]
                dyn = ca.substitute(ca.vertcat(*[g[row] for row in dyn_rows]), z_orig, z)
                into += zip(ca.vertsplit(dyn), dyn_rows)
                if p is not None:
                    into += [(e, -1) for e in ca.vertsplit(p - p_orig)]
            else:
                into += [(e, -1) for e in ca.vertsplit(z - last_z)]
                if p is not None:
                    into += [(e, -1) for e in ca.vertsplit(p - last_p)]
            stage = _Stage()
            stage.states = [(z[i], base + c, "own" if ego else "copy") for i, c in enumerate(order)]
            if p is not None:
                stage.states += [(p[i], prev + c, "copy") for i, c in enumerate(carried)]
            if ego:  # u_k, and any locals no row reads
                own = sorted(base + xb + c for c in inputs) if b + 1 < N else []
                own += sorted(base + c for c in all_locals - {c for cols, _ in chain for c in cols})
            else:
                own = [base + c for c in columns]
            stage.controls = [(sym[c], c, "own") for c in own]
            stage.controls += [(ca.SX.sym(f"twin_{c}"), c, "twin") for c in own
                               if c in toggles and c % xb not in inputs]
            if rows:
                expr = ca.vertcat(*[g[row] for row in rows])
                sub_from, sub_to = [z_orig], [z]
                if p is not None:
                    sub_from, sub_to = [z_orig, p_orig], [z, p]
                expr = ca.substitute([expr], sub_from, sub_to)[0]
                stage.path = list(zip(ca.vertsplit(expr), rows))
            stages.append(stage)
            last_z, last_p = z, p
    return _assemble(nlp, stages, x.shape[0], g.shape[0])


def _assemble(nlp: dict, stages: list[_Stage], n_x: int, n_g: int) -> StagedProgram:
    variables = [v for s in stages for v in (*s.states, *s.controls)]
    source = np.array([c for _, c, _ in variables], dtype=int)
    role = np.array([r for _, _, r in variables])
    is_original, twins = role == "own", np.flatnonzero(role == "twin")
    exprs = [(e, r) for s in stages for e, r in (*s.gap, *s.path)]
    originals = np.flatnonzero(is_original)
    staged_rows = np.array([r for _, r in exprs], dtype=int)
    if sorted(source[originals].tolist()) != list(range(n_x)) or sorted(
            staged_rows[staged_rows >= 0].tolist()) != list(range(n_g)):
        raise AssertionError("a staged program must hold every variable and row of the node blocks once")
    columns = np.empty(n_x, dtype=int)
    columns[source[originals]] = originals
    rows = np.empty(n_g, dtype=int)
    rows[staged_rows[staged_rows >= 0]] = np.flatnonzero(staged_rows >= 0)
    staged = {"x": ca.vertcat(*[v for v, _, _ in variables]), "g": ca.vertcat(*[e for e, _ in exprs]),
              "f": nlp["f"], "p": nlp.get("p", ca.SX(0, 1))}
    return StagedProgram(staged, tuple(len(s.states) for s in stages), tuple(len(s.controls) for s in stages),
                         tuple(len(s.path) for s in stages), source, columns, rows, twins, source[twins])


class StagedSolver:
    """FATROP on a StagedProgram, called like the nlpsol of the node-block program: x0, p and the bounds in
    node-block layout (multipliers given are not used: FATROP takes none), and x, lam_x, lam_g and f back in
    it. `stats()` names FATROP's return status and counts a usable one as a success."""

    def __init__(self, name: str, program: StagedProgram, options: dict):
        self.program = program
        self._solver = ca.nlpsol(name, "fatrop", program.nlp, {**options, **program.structure})
        self._check_hessian()

    def _check_hessian(self) -> None:
        """CasADi's FATROP interface keeps the Hessian's entries within the stages only; any other would be
        dropped without a word."""
        sizes = np.array(self.program.nx) + np.array(self.program.nu)
        stage = np.repeat(np.arange(len(sizes)), sizes)
        r, c = self._solver.get_function("nlp_hess_l").sparsity_out(1).get_triplet()
        if np.any(stage[np.asarray(r, dtype=int)] != stage[np.asarray(c, dtype=int)]):
            raise ValueError("the Hessian of the Lagrangian couples variables of different stages")

    def name(self) -> str:
        return self._solver.name()

    def __call__(self, *, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray,
                 ubg: np.ndarray, lam_x0: np.ndarray | None = None, lam_g0: np.ndarray | None = None) -> dict:
        prog = self.program
        (lbx, ubx), (lbg, ubg) = prog.x_bounds(lbx, ubx), prog.g_bounds(lbg, ubg)
        x0 = prog.primal(x0)
        x0[prog.twins] = 0.5 * ubx[prog.twins]
        sol = self._solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        x, lam_x, lam_g = (sol[k].full().ravel() for k in ("x", "lam_x", "lam_g"))
        return {"x": ca.DM(x[prog.columns]), "lam_x": ca.DM(lam_x[prog.columns]),
                "lam_g": ca.DM(lam_g[prog.rows]), "f": sol["f"]}

    def stats(self) -> dict:
        """The nlpsol's statistics, the return status named: FATROP's return flag (CasADi's return_status is
        FATROP's 0 for success, 1 for any other flag, an acceptable stop too, and -1 for an exception)."""
        stats = dict(self._solver.stats())
        flag = -1 if int(stats["return_status"]) == -1 else int(stats["fatrop"]["return_flag"])
        status = fatrop_status(flag)
        return {**stats, "return_status": status, "success": status in FATROP_SUCCESS_STATUSES}
