"""The centralized MPC baseline, problem (3): every vehicle in one NLP, with the distributed MPC's horizon,
costs and constraints, and OBCA between every pair of vehicles with both bodies as decision variables.

It measures the paper's claim that the distributed form is cheaper. As the controller `centralized` (a joint
controller, rlcr.control.controllers) it drives every vehicle the fleet gives it in the closed loop, solved
once per period whatever that takes; vehicles it does not drive are avoided through their broadcast
predictions, as the distributed MPC avoids them. `run_centralized` drives a plant for a number of periods
without the closed loop (a benchmark of solve times).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.control.controllers import ControllerContext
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
    pose_polytope_sym,
    slot_param_vector,
    slot_symbols,
)
from rlcr.control.output import ControlOutput, SolveRecord
from rlcr.core.dynamics import NX
from rlcr.core.plant import Plant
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
    outside: tuple[tuple[ObcaIndex, ...], ...] = ()
    """Per vehicle, OBCA against each vehicle it does not drive (`CentralizedController.outside` order)."""

    def _obca(self) -> list[ObcaIndex]:
        return ([p for per_car in self.obstacles for p in per_car] + list(self.pairs)
                + [p for per_car in self.outside for p in per_car])

    @property
    def columns(self) -> np.ndarray:
        """Every column named here, part by part (each column once: tests/test_mpc_layout.py)."""
        return np.concatenate([*[c.columns for c in self.cars], *[p.columns for p in self._obca()]])

    @property
    def constraint_rows(self) -> np.ndarray:
        """Every constraint row named here, part by part."""
        return np.concatenate([*[c.constraint_rows for c in self.cars],
                               *[p.constraint_rows for p in self._obca()]])


class CentralizedController:
    """Problem (3) for the vehicles `vehicle_ids` of `scenario`, all by default (CentralLayout: where each
    variable sits); the others (`outside`) are avoided through their predicted poses, parameters of each
    solve."""

    def __init__(self, scenario: Scenario, references: Mapping[str, Reference],
                 config: MpcConfig = MpcConfig(), vehicle_ids: tuple[str, ...] | None = None):
        self.ids = scenario.vehicle_ids if vehicle_ids is None else tuple(vehicle_ids)
        unknown = [v for v in self.ids if v not in scenario.vehicle_ids]
        if unknown or not self.ids:
            raise ValueError(f"vehicles {unknown or 'none'} to drive, scenario {scenario.name!r} has "
                             f"{list(scenario.vehicle_ids)}")
        self.outside = tuple(v for v in scenario.vehicle_ids if v not in self.ids)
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
        poses = [ca.SX.sym(f"pose_{j}", N, 3) for j in self.outside]
        prog = NodeProgram(N)
        fence = scenario.lot.geofence if cfg.geofence else None
        cars = [add_vehicle(prog, spec, cfg, z0[i], z_ref[i], f"car{i}", fence) for i in range(V)]
        d_min, rho = scenario.safety_distance, cfg.margin_penalty
        m_obs, m_veh = cfg.obstacle_margin(spec), cfg.vehicle_margin(spec)
        # the same at every node (NodeProgram.assemble checks)
        obstacles: dict[tuple[int, int], ObcaIndex] = {}
        pairs: dict[tuple[int, int], ObcaIndex] = {}
        outside: dict[tuple[int, int], ObcaIndex] = {}
        for k in range(1, N + 1):
            for i, car in enumerate(cars):
                G, g = car.body[k]
                for s in range(n_slots):
                    A, b = slots[i][0][s], slots[i][1][s]
                    obstacles[i, s] = add_obca(prog, k - 1, f"o{i}_{s}", G, g, A, b, d_min, m_obs, rho)
                for j, pose in enumerate(poses):
                    A, b = pose_polytope_sym(pose[k - 1, :].T, spec)
                    outside[i, j] = add_obca(prog, k - 1, f"x{i}_{j}", G, g, A, b, d_min, m_veh, rho)
            for i, j in self.pairs:
                (G, g), (A, b) = cars[i].body[k], cars[j].body[k]
                pairs[i, j] = add_obca(prog, k - 1, f"p{i}_{j}", G, g, A, b, d_min, m_veh, rho)
        nlp, self._nodes = prog.assemble()
        self._layout = CentralLayout(tuple(car.index for car in cars),
                                     tuple(tuple(obstacles[i, s] for s in range(n_slots)) for i in range(V)),
                                     tuple(pairs[p] for p in self.pairs),
                                     tuple(tuple(outside[i, j] for j in range(len(poses))) for i in range(V)))
        nlp["p"] = ca.vertcat(*z0, *[ca.vec(r.T) for r in z_ref], *[slot_param_vector(*s) for s in slots],
                              *[ca.vec(P.T) for P in poses])
        self._solver = build_solver("central", nlp, cfg.solver, warm=True, nodes=self._nodes)
        # no multipliers to start from
        self._cold_solver = build_solver("central_cold", nlp, cfg.solver, warm=False, nodes=self._nodes)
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
        """Inputs (V, 2) for period `step` from the measured states (V, 5), when every vehicle is driven."""
        inputs, _, record = self.plan(states, step)
        return inputs[:, 0], record

    def plan(self, states: np.ndarray, step: int, others: list[np.ndarray] | None = None
             ) -> tuple[np.ndarray, np.ndarray, CentralSolveRecord]:
        """Planned inputs (V, N, 2) and states (V, N + 1, 5, the measured first) for period `step` from the
        measured states (V, 5), against the predictions (N + 1, >=3) of the vehicles `outside`, shifted to
        this period."""
        start = time.perf_counter()
        cfg, N = self.config, self.config.horizon
        others = [] if others is None else [np.asarray(o, dtype=float) for o in others]
        if len(others) != len(self.outside):
            raise ValueError(f"predictions of {len(others)} vehicles for the {len(self.outside)} outside "
                             f"{list(self.outside)}")
        times = (step + np.arange(1, N + 1)) * cfg.tau
        if self._guess is None:
            x = self._initial_guess(times)
            lam_x, lam_g = np.zeros_like(x), np.zeros((self._nodes.n_nodes, self._nodes.g_block))
            for i, per_car in enumerate(self._layout.outside):
                for pair, other in zip(per_car, others):
                    x[:, pair.lam], x[:, pair.mu] = dual_guesses(self._car(x, i)[1], self.spec, other[1:])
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
                                 *[np.concatenate(s.params()) for s in self._obstacles],
                                 *[o[1:, :3].ravel() for o in others]])
        nodes = self._nodes
        solver = self._cold_solver if self._guess is None else self._solver
        sol = solver(x0=x.ravel(), lam_x0=lam_x.ravel(), lam_g0=lam_g.ravel(), p=params,
                     lbx=nodes.lbx, ubx=nodes.ubx, lbg=nodes.lbg, ubg=nodes.ubg)
        stats = solver.stats()
        status = str(stats["return_status"])
        success = bool(stats["success"]) and status in cfg.solver.success_statuses
        if success:
            x = nodes.blocks(sol["x"].full().ravel(), "x")
            blocks = (x, nodes.blocks(sol["lam_x"].full().ravel(), "x"),
                      nodes.blocks(sol["lam_g"].full().ravel(), "g"))
            self._guess = tuple(NodeBlocks.shift(b) for b in blocks)
            inputs = np.stack([self._car(x, i)[0] for i in range(len(self.ids))])
            plans = np.stack([np.vstack([states[i], self._car(x, i)[1]]) for i in range(len(self.ids))])
        else:
            held = [np.repeat(s[None], N + 1, axis=0) for s in states]
            braking = [braking_plan(states[i], self.spec, cfg.tau, N, self._obstacles[i].active_vertices(),
                                    held[:i] + held[i + 1:] + others) for i in range(len(self.ids))]
            inputs, plans = np.stack([b.inputs for b in braking]), np.stack([b.states for b in braking])
            self._guess = None
        wall_time = time.perf_counter() - start
        return inputs, plans, CentralSolveRecord(step, wall_time, int(stats["iter_count"]), status, success)


class JointCentralized:
    """The centralized MPC as a joint controller (rlcr.control.controllers): one solve per period for every
    vehicle it drives, each vehicle's share of the plan broadcast as its prediction."""

    def __init__(self, scenario: Scenario, vehicle_ids: tuple[str, ...], references: Mapping[str, Reference],
                 config: MpcConfig):
        self.mpc = CentralizedController(scenario, references, config, vehicle_ids)

    def step(self, states: Mapping[str, np.ndarray], inboxes: Mapping[str, Mapping[str, PredictionMessage]],
             step: int) -> dict[str, ControlOutput]:
        ids, tau = self.mpc.ids, self.mpc.config.tau
        inbox = inboxes[ids[0]]
        missing = [j for j in self.mpc.outside if j not in inbox]
        if missing:
            raise ValueError(f"no prediction from {missing} at period {step}")
        inputs, plans, r = self.mpc.plan(np.stack([states[v] for v in ids]), step,
                                         [inbox[j].shifted(step) for j in self.mpc.outside])
        # every vehicle's record carries the one solve (its wall time is the whole problem's)
        return {v: ControlOutput(v, inputs[i, 0].copy(), inputs[i],
                                 PredictionMessage(v, step, step * tau, plans[i]),
                                 SolveRecord(v, step, r.wall_time, r.iterations, r.status, r.success,
                                             not r.success, 0))
                for i, v in enumerate(ids)}


def centralized(scenario: Scenario, vehicle_ids: tuple[str, ...], references: Mapping[str, Reference | None],
                *, context: ControllerContext | None = None) -> JointCentralized:
    """The factory of the controller `centralized`: problem (3) for `vehicle_ids` (a joint factory)."""
    lacking = [v for v in vehicle_ids if references.get(v) is None]
    if lacking:
        raise ValueError(f"the centralized MPC tracks references, and {lacking} have none")
    return JointCentralized(scenario, tuple(vehicle_ids), references, (context or ControllerContext()).mpc)


centralized.joint = True  # one controller for all the vehicles the fleet gives it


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
