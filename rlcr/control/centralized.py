"""The centralized MPC baseline, problem (3): every vehicle in one NLP, with the distributed MPC's horizon,
costs and constraints, and OBCA between every pair of vehicles with both bodies as decision variables.

It exists to measure the paper's claim that the distributed form is cheaper; `run_centralized` drives the
same plant for a number of periods and records every solve like the distributed loop does.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rlcr.control.fallback import braking_plan
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.mpc_problem import (
    NodeBlocks,
    NodeProgram,
    ObcaIndex,
    ObstacleSlots,
    VehicleIndex,
    add_obca,
    add_vehicle,
    build_solver,
    dual_guesses,
    slot_param_vector,
    slot_symbols,
)
from rlcr.core.dynamics import NX
from rlcr.core.plant import Plant
from rlcr.core.solver import SUCCESS_STATUSES
from rlcr.core.trajectory import Reference
from rlcr.scenario import Scenario


@dataclass(frozen=True)
class CentralSolveRecord:
    step: int
    wall_time: float  # s, parameters, solve and readout
    iterations: int
    status: str
    success: bool  # False: every vehicle applied its braking plan


@dataclass(frozen=True, eq=False)
class CentralizedResult:
    states: np.ndarray  # (V, T + 1, 5)
    inputs: np.ndarray  # (V, T, 2)
    records: tuple[CentralSolveRecord, ...]

    def solve_times(self) -> np.ndarray:
        return np.array([r.wall_time for r in self.records])


@dataclass(frozen=True, eq=False)
class CentralLayout:
    """Where problem (3)'s variables (columns) and constraints (rows) sit in every node block, as recorded
    while they were declared."""

    cars: tuple[VehicleIndex, ...]
    """Each vehicle's input, state, dynamics and geofence."""
    obstacles: tuple[tuple[ObcaIndex, ...], ...]
    """Per vehicle, OBCA against each of its obstacle slots."""
    pairs: tuple[ObcaIndex, ...]
    """OBCA between each pair of vehicles, in `CentralizedController.pairs` order."""

    @property
    def columns(self) -> np.ndarray:
        """Every column named here, part by part (each column once: tests/test_mpc_layout.py)."""
        obca = [p for per_car in self.obstacles for p in per_car] + list(self.pairs)
        return np.concatenate([*[c.columns for c in self.cars], *[p.columns for p in obca]])

    @property
    def constraint_rows(self) -> np.ndarray:
        """Every constraint row named here, part by part."""
        obca = [p for per_car in self.obstacles for p in per_car] + list(self.pairs)
        return np.concatenate([*[c.constraint_rows for c in self.cars], *[p.constraint_rows for p in obca]])


class CentralizedController:
    """Problem (3) for all vehicles of `scenario` (CentralLayout: where each variable sits)."""

    def __init__(self, scenario: Scenario, references: Mapping[str, Reference],
                 config: MpcConfig = MpcConfig()):
        self.ids = scenario.vehicle_ids
        self.references = [references[v] for v in self.ids]
        self.config, self.spec = config, scenario.vehicle
        self.pairs = [(i, j) for i in range(len(self.ids)) for j in range(i + 1, len(self.ids))]
        self._obstacles = [ObstacleSlots(scenario.lot.obstacle_polytopes, config.obstacle_slots, self.spec,
                                         config.slot_reach) for _ in self.ids]
        cfg, spec, N, V = config, self.spec, config.horizon, len(self.ids)
        n_slots, rows = self._obstacles[0].n_slots, self._obstacles[0].rows
        z0 = [ca.SX.sym(f"z0_{i}", NX) for i in range(V)]
        z_ref = [ca.SX.sym(f"z_ref_{i}", N, NX) for i in range(V)]
        slots = [slot_symbols(n_slots, rows) for _ in range(V)]
        prog = NodeProgram(N)
        fence = scenario.lot.geofence if cfg.geofence else None
        cars = [add_vehicle(prog, spec, cfg, z0[i], z_ref[i], f"car{i}", fence) for i in range(V)]
        d_min, rho = scenario.safety_distance, cfg.margin_penalty
        m_obs, m_veh = cfg.obstacle_margin(spec), cfg.vehicle_margin(spec)
        # the same at every node (NodeProgram.assemble checks)
        obstacles: dict[tuple[int, int], ObcaIndex] = {}
        pairs: dict[tuple[int, int], ObcaIndex] = {}
        for k in range(1, N + 1):
            for i, car in enumerate(cars):
                G, g = car.body[k]
                for s in range(n_slots):
                    A, b = slots[i][0][s], slots[i][1][s]
                    obstacles[i, s] = add_obca(prog, k - 1, f"o{i}_{s}", G, g, A, b, d_min, m_obs, rho)
            for i, j in self.pairs:
                (G, g), (A, b) = cars[i].body[k], cars[j].body[k]
                pairs[i, j] = add_obca(prog, k - 1, f"p{i}_{j}", G, g, A, b, d_min, m_veh, rho)
        nlp, self._nodes = prog.assemble()
        self._layout = CentralLayout(tuple(car.index for car in cars),
                                     tuple(tuple(obstacles[i, s] for s in range(n_slots)) for i in range(V)),
                                     tuple(pairs[p] for p in self.pairs))
        nlp["p"] = ca.vertcat(*z0, *[ca.vec(r.T) for r in z_ref], *[slot_param_vector(*s) for s in slots])
        self._solver = build_solver("central", nlp, cfg.solver, warm=True)
        # no multipliers to start from
        self._cold_solver = build_solver("central_cold", nlp, cfg.solver, warm=False)
        self._guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _car(self, x: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Inputs (N, 2) and states (N, 5) of vehicle i in node blocks x."""
        car = self._layout.cars[i]
        return x[:, car.u], x[:, car.z]

    def _initial_guess(self, times: np.ndarray) -> np.ndarray:
        x = np.zeros((self._nodes.n_nodes, self._nodes.x_block))
        for car, ref in zip(self._layout.cars, self.references):
            x[:, car.u] = ref.sample_inputs(times - self.config.tau)
            x[:, car.z] = ref.sample(times)
        for pair, (i, j) in zip(self._layout.pairs, self.pairs):
            x[:, pair.lam], x[:, pair.mu] = dual_guesses(self._car(x, i)[1], self.spec, self._car(x, j)[1])
        return x

    def step(self, states: np.ndarray, step: int) -> tuple[np.ndarray, CentralSolveRecord]:
        """Inputs (V, 2) for period `step` from the measured states (V, 5)."""
        start = time.perf_counter()
        cfg, N = self.config, self.config.horizon
        times = (step + np.arange(1, N + 1)) * cfg.tau
        if self._guess is None:
            x = self._initial_guess(times)
            lam_x, lam_g = np.zeros_like(x), np.zeros((self._nodes.n_nodes, self._nodes.g_block))
        else:
            x, lam_x, lam_g = (a.copy() for a in self._guess)
        for i, slots in enumerate(self._obstacles):
            path = self._car(x, i)[1]
            slots.assign(np.vstack([states[i], path]))
            for s in (range(slots.n_slots) if self._guess is None else slots.fresh):
                slot = self._layout.obstacles[i][s]
                x[:, slot.lam], x[:, slot.mu] = dual_guesses(path, self.spec, slots.polytope(s))
                lam_x[:, slot.columns] = 0.0
        params = np.concatenate([*states, *[r.sample(times).ravel() for r in self.references],
                                 *[np.concatenate(s.params()) for s in self._obstacles]])
        nodes = self._nodes
        solver = self._cold_solver if self._guess is None else self._solver
        sol = solver(x0=x.ravel(), lam_x0=lam_x.ravel(), lam_g0=lam_g.ravel(), p=params,
                     lbx=nodes.lbx, ubx=nodes.ubx, lbg=nodes.lbg, ubg=nodes.ubg)
        stats = solver.stats()
        status = str(stats["return_status"])
        success = bool(stats["success"]) and status in SUCCESS_STATUSES
        if success:
            x = nodes.blocks(sol["x"].full().ravel(), "x")
            blocks = (x, nodes.blocks(sol["lam_x"].full().ravel(), "x"),
                      nodes.blocks(sol["lam_g"].full().ravel(), "g"))
            self._guess = tuple(NodeBlocks.shift(b) for b in blocks)
            u = np.stack([self._car(x, i)[0][0] for i in range(len(self.ids))])
        else:
            others = [np.repeat(s[None], N + 1, axis=0) for s in states]
            u = np.stack([braking_plan(states[i], self.spec, cfg.tau, N, self._obstacles[i].active_vertices(),
                                       others[:i] + others[i + 1:]).inputs[0] for i in range(len(self.ids))])
            self._guess = None
        wall_time = time.perf_counter() - start
        return u, CentralSolveRecord(step, wall_time, int(stats["iter_count"]), status, success)


def run_centralized(scenario: Scenario, references: Mapping[str, Reference], steps: int,
                    config: MpcConfig = MpcConfig(), *, plant: Plant) -> CentralizedResult:
    """`steps` periods of the centralized MPC on the plant (a baseline for solve times, not a full run)."""
    plant.reset(np.stack([v.start.as_state() for v in scenario.vehicles]))
    controller = CentralizedController(scenario, references, config)
    states, inputs, records = [plant.states], [], []
    for step in range(steps):
        u, record = controller.step(states[-1], step)
        records.append(record)
        inputs.append(u)
        states.append(plant.step(u, config.tau).final)
    return CentralizedResult(np.stack(states, axis=1), np.stack(inputs, axis=1), tuple(records))
