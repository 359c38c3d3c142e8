"""The closed loop of Algorithm 1, lines 9-20: vehicle controllers, a bus and a plant, until every vehicle
rests in its target set, the vehicles deadlock, or time runs out.

Each period t every controller reads the predictions broadcast at t - 1 (the bus delivers only when the period
closes), so stepping the vehicles one after another or in parallel processes gives the same result.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from rlcr.control.bus import Bus, PredictionMessage, acknowledged, has_lost_bus
from rlcr.control.controllers import (
    DEFAULT_CONTROLLER,
    ControllerContext,
    assign_controllers,
    find_factory,
    fleet_text,
    is_joint,
)
from rlcr.control.faults import FaultConfig, FaultyBus, NoisyPlant, StateEstimator
from rlcr.control.harness import ControllerUnit, FaultReport
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.output import HELD, ControlOutput, SolveRecord
from rlcr.core.config import ConfigError
from rlcr.core.plant import Plant
from rlcr.core.trajectory import Reference
from rlcr.planning.replan import Replanner
from rlcr.scenario import Scenario


class ClosedLoopConfigError(ConfigError):
    """Closed-loop settings that cannot be used."""


MAX_SIMULATED_TIME = 3600.0
"""Longest closed loop, in simulated seconds (36 000 control periods): the paper's runs take under a
minute."""


@dataclass(frozen=True)
class ClosedLoopConfig:
    """When a closed-loop run ends, and how its vehicles are stepped."""

    max_time: float | None = None
    """Simulated seconds before the run ends as "timeout"; None: the latest reference's end plus
    settle_time."""
    settle_time: float = 30.0
    """Simulated seconds after the latest reference ends before a run without max_time times out: time for
    vehicles held up on the way to catch up."""
    goal_speed: float = 0.1
    """Speed (m/s) a vehicle in its target set must be below to count as arrived."""
    goal_heading: float = 0.15
    """Heading error (rad, modulo 2 pi) from its target heading a vehicle in its target set must be within to
    count as arrived."""
    deadlock_time: float = 8.0
    """Seconds without any vehicle moving more than deadlock_motion after which the run ends as "deadlock";
    longer than RecoveryConfig.resync_after, so a stuck vehicle replans at least once first."""
    deadlock_motion: float = 0.05
    """Distance (m) from where it stood deadlock_time ago that a vehicle has not gone beyond at any period
    since: it has not moved. Not the net motion, which a vehicle backing off and coming forward again also
    has."""
    parallel: bool = False
    """Step each vehicle's controller in a process of its own (the results are the same)."""

    def __post_init__(self) -> None:
        problems = []
        limits = (self.settle_time, self.deadlock_time) + (() if self.max_time is None else (self.max_time,))
        if not all(0 < t <= MAX_SIMULATED_TIME for t in limits):
            problems.append(f"max_time, settle_time and deadlock_time must be positive and at most "
                            f"{MAX_SIMULATED_TIME:g} s, got {self.max_time}, {self.settle_time} and "
                            f"{self.deadlock_time}")
        tolerances = (self.goal_speed, self.goal_heading, self.deadlock_motion)
        if not all(t >= 0 and math.isfinite(t) for t in tolerances):
            problems.append(f"goal_speed, goal_heading and deadlock_motion must be finite and >= 0, got "
                            f"{', '.join(str(t) for t in tolerances)}")
        if problems:
            raise ClosedLoopConfigError("; ".join(problems))

    def time_limit(self, references: Mapping[str, Reference]) -> float:
        """Simulated seconds before the run ends as "timeout": max_time, or the latest reference end plus
        settle_time (references slowed to a longer step duration take longer)."""
        if self.max_time is not None:
            return self.max_time
        return max(float(r.step_times[-1]) for r in references.values()) + self.settle_time


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    status: str  # "success", "deadlock" or "timeout"
    vehicle_ids: tuple[str, ...]
    times: np.ndarray  # (T + 1,) period start times, the last is the end of the run
    states: np.ndarray  # (V, T + 1, 5) at the period starts
    inputs: np.ndarray  # (V, T, 2) applied in each period
    sub_times: np.ndarray  # (1 + T S,) the start and the plant's sub-samples
    sub_states: np.ndarray  # (V, 1 + T S, 5)
    records: tuple[SolveRecord, ...]  # one per vehicle and period
    reached: dict[str, bool]  # whether the vehicle was at rest in its target set at the end
    time_to_goal: dict[str, float | None]  # first time the vehicle was at rest in its target set
    predictions: np.ndarray  # (V, T, N + 1, 2): the rear-axle path each vehicle broadcast in each period
    contacts: dict[tuple[str, str], int]  # contacts the plant reported, per pair of bodies, over the run
    # with communication faults: messages delivered, dropped, silenced
    bus_counts: dict[str, int] = field(default_factory=dict)
    controllers: dict[str, str] = field(default_factory=dict)  # vehicle id -> the controller that drove it
    first_fault: FaultReport | None = None  # the run's first controller fault (rlcr.control.harness)

    @property
    def controller_faults(self) -> dict[str, int]:
        """Per vehicle, the periods its controller faulted in (the braking plan was applied)."""
        return {v: sum(bool(r.fault) for r in self.records if r.vehicle_id == v) for v in self.vehicle_ids}

    @property
    def deadline_misses(self) -> dict[str, int]:
        """Per vehicle, the periods its controller's step took longer than the control period."""
        return {v: sum(r.deadline_miss for r in self.records if r.vehicle_id == v) for v in self.vehicle_ids}

    @property
    def real_time_factor(self) -> float | None:
        """Simulated time over the time the controllers took, each period counted as its slowest step (the
        vehicles compute at once, each on its own computer): above 1 the fleet keeps up with real time. None
        for a run without periods or whose steps took no measurable time."""
        slowest: dict[int, float] = {}
        for r in self.records:
            slowest[r.step] = max(slowest.get(r.step, 0.0), r.step_time)
        busy = sum(slowest.values())
        return (len(slowest) * float(self.times[1] - self.times[0])) / busy if slowest and busy > 0 else None

    @property
    def prediction_errors(self) -> np.ndarray:
        """(V, T): distance from each vehicle's own one-period-ahead predicted rear axle (its MPC's model) to
        where the plant put it: the plant-model mismatch as the controller experiences it."""
        return np.linalg.norm(self.predictions[:, :, 1, :] - self.states[:, 1:, :2], axis=-1)

    @property
    def sub_inputs(self) -> np.ndarray:
        """(V, 1 + T S, 2): the input held at each sub-sample (the period's input; the start takes the
        first)."""
        period = np.searchsorted(self.times, self.sub_times, side="left") - 1
        period = np.clip(period, 0, self.inputs.shape[1] - 1)
        return self.inputs[:, period]

    @property
    def success(self) -> bool:
        return self.status == "success"

    @property
    def fallbacks(self) -> dict[str, int]:
        return {v: sum(r.fallback for r in self.records if r.vehicle_id == v) for v in self.vehicle_ids}

    def solve_times(self, vehicle_id: str | None = None) -> np.ndarray:
        """Wall times of the periods that tried a solve (not those held after failures)."""
        return np.array([r.wall_time for r in self.records
                         if vehicle_id in (None, r.vehicle_id) and r.status != HELD])


def at_goal(scenario: Scenario, states: np.ndarray, config: ClosedLoopConfig) -> np.ndarray:
    """Per vehicle: inside its target set, slow and heading-aligned."""
    return np.array([task.target.contains(z, heading_tol=config.goal_heading)
                     and abs(z[3]) <= config.goal_speed for task, z in zip(scenario.vehicles, states)])


def stood_still(states: np.ndarray, motion: float) -> bool:
    """Whether no vehicle went farther than `motion` (m) from where it stood at the first of `states`
    (periods, vehicles, 5): a vehicle that backed off and came forward again has moved."""
    positions = states[:, :, :2]
    return bool(np.linalg.norm(positions - positions[0], axis=2).max() < motion)


def run_closed_loop(scenario: Scenario, references: Mapping[str, Reference], mpc: MpcConfig = MpcConfig(),
                    config: ClosedLoopConfig = ClosedLoopConfig(), *, plant: Plant,
                    progress: Callable[[int], None] | None = None,
                    faults: FaultConfig = FaultConfig(),
                    replanners: Mapping[str, Replanner] | None = None,
                    controller: str | Mapping[str, str] = DEFAULT_CONTROLLER) -> ClosedLoopResult:
    """Drive every vehicle of `scenario` along its reference with the controller `controller` names (a name
    or a fleet, rlcr.control.controllers; by default each vehicle's own distributed MPC), on `plant` (a
    `rlcr.core.plant.Plant`: rlcr.sim's kinematic or MuJoCo plant, or the caller's own).

    `progress(k)` is called after each control period k (for progress bars). `faults` injects communication,
    actuation and state-estimation faults (rlcr.control.faults); the returned states are the plant's truth.
    `replanners` (per vehicle, optional) re-solve a stuck vehicle's reference
    (RecoveryConfig.resync_after)."""
    ids = scenario.vehicle_ids
    if set(references) != set(ids):
        raise ValueError(f"references for {sorted(references)} but the scenario has vehicles {sorted(ids)}")
    faults.check_against(scenario)
    fleet = assign_controllers(fleet_text(controller), ids)
    if any(faults.actuation_noise):
        plant = NoisyPlant(plant, faults)
    plant.reset(np.stack([v.start.as_state() for v in scenario.vehicles]))
    stepper_class = ProcessStepper if config.parallel else SequentialStepper
    stepper = stepper_class(scenario, references, mpc, replanners or {}, fleet)
    try:
        result = _loop(scenario, mpc, config.time_limit(references), config, plant, stepper,
                       progress or (lambda k: None), faults)
    finally:
        stepper.close()
    return replace(result, controllers=fleet)


def _loop(scenario: Scenario, mpc: MpcConfig, time_limit: float, config: ClosedLoopConfig, plant: Plant,
          stepper: SequentialStepper | ProcessStepper, progress: Callable[[int], None],
          faults: FaultConfig) -> ClosedLoopResult:
    ids, tau, lost_after = scenario.vehicle_ids, mpc.tau, mpc.link.lost_after
    bus = FaultyBus(ids, faults) if faults.communication else Bus(ids)
    estimator = StateEstimator(scenario.vehicle, faults)
    first_fault: FaultReport | None = None
    for message in stepper.initial_messages():
        bus.publish(message)
    bus.close_period()
    states, inputs, records, predictions = [plant.states], [], [], []
    contacts: Counter[tuple[str, str]] = Counter()
    sub_times, sub_states = [np.array([plant.time])], [plant.states[None]]
    first_arrival: dict[str, float | None] = {v: None for v in ids}
    window = max(1, round(config.deadlock_time / tau))
    status = "timeout"
    for step in range(math.ceil(time_limit / tau - 1e-9)):
        measured = dict(zip(ids, estimator.measure(states[-1])))
        inboxes = {v: bus.inbox(v) for v in ids}
        lost = frozenset(v for v in ids if lost_after is not None
                         and has_lost_bus(v, inboxes[v], step, lost_after, bus.can_send(v, step * tau)))
        by_vehicle, reports = stepper.step(measured, inboxes, step, lost)
        first_fault = first_fault or (reports[0] if reports else None)
        outputs = [by_vehicle[v] for v in ids]
        for v, out in zip(ids, outputs):
            bus.publish(acknowledged(out.message, inboxes[v]))
            records.append(out.record)
        predictions.append(np.stack([out.message.states[:, :2] for out in outputs]))
        bus.close_period()
        u = np.stack([out.input for out in outputs])
        result = plant.step(u, tau)
        contacts.update(result.contacts)
        progress(step)
        inputs.append(u)
        states.append(result.final)
        sub_times.append(result.times)
        sub_states.append(result.states)
        arrived = at_goal(scenario, result.final, config)
        for v, ok in zip(ids, arrived):
            if ok and first_arrival[v] is None:
                first_arrival[v] = (step + 1) * tau
        if arrived.all():
            status = "success"
            break
        if len(states) > window and stood_still(np.stack(states[-1 - window:]), config.deadlock_motion):
            status = "deadlock"
            break
    final = at_goal(scenario, states[-1], config)
    return ClosedLoopResult(
        status=status, vehicle_ids=ids,
        times=np.arange(len(states)) * tau,
        states=np.stack(states, axis=1), inputs=np.stack(inputs, axis=1),
        sub_times=np.concatenate(sub_times), sub_states=np.concatenate(sub_states, axis=0).transpose(1, 0, 2),
        records=tuple(records), reached={v: bool(ok) for v, ok in zip(ids, final)},
        time_to_goal=first_arrival,
        predictions=np.stack(predictions, axis=1), contacts=dict(contacts),
        bus_counts=bus.counts.as_dict() if isinstance(bus, FaultyBus) else {}, first_fault=first_fault,
    )


def controller_units(scenario: Scenario, fleet: Mapping[str, str]) -> list[tuple[str, tuple[str, ...]]]:
    """(controller name, the vehicles it drives) of every controller the fleet (vehicle id -> name) needs: one
    per vehicle, or one for all the vehicles of a joint controller's name. The factories are found now, so a
    name that cannot be is an error before anything runs."""
    units: list[tuple[str, tuple[str, ...]]] = []
    joint: dict[str, list[str]] = {}
    for v in scenario.vehicle_ids:
        name = fleet[v]
        if is_joint(find_factory(name)):
            if name not in joint:
                joint[name] = []
                units.append((name, ()))
            joint[name].append(v)
        else:
            units.append((name, (v,)))
    return [(name, tuple(joint[name]) if name in joint else ids) for name, ids in units]


class SequentialStepper:
    """All controllers in this process, stepped one after another."""

    def __init__(self, scenario: Scenario, references: Mapping[str, Reference], mpc: MpcConfig,
                 replanners: Mapping[str, Replanner], fleet: Mapping[str, str]):
        context = ControllerContext(mpc, dict(replanners))
        self.units = [ControllerUnit(name, scenario, ids, references, replace(context, name=name))
                      for name, ids in controller_units(scenario, fleet)]

    def initial_messages(self) -> list[PredictionMessage]:
        return [m for unit in self.units for m in unit.initial_messages()]

    def step(self, states: Mapping[str, np.ndarray], inboxes: dict[str, dict[str, PredictionMessage]],
             step: int, lost: frozenset[str] = frozenset(),
             ) -> tuple[dict[str, ControlOutput], list[FaultReport]]:
        outputs, faults = {}, []
        for unit in self.units:
            outs, fault = unit.step(states, inboxes, step, lost)
            outputs.update((o.vehicle_id, o) for o in outs)
            faults += [fault] if fault is not None else []
        return outputs, faults

    def close(self) -> None:
        for unit in self.units:
            unit.close()
        self.units = []


def _serve(conn, name: str, scenario: Scenario, ids: tuple[str, ...], references: Mapping[str, Reference],
           context: ControllerContext) -> None:
    """A worker process owning one controller: answers ("initial",) and ("step", states, inboxes, step,
    lost)."""
    try:
        unit = ControllerUnit(name, scenario, ids, references, context)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
        unit, failure = None, exc
    while True:
        request = conn.recv()
        if request[0] == "close":
            break
        try:
            if unit is None:
                raise failure
            reply = unit.initial_messages() if request[0] == "initial" else unit.step(*request[1:])
        except Exception as exc:  # noqa: BLE001 - any failure is reported to the parent, which raises it
            reply = exc
        conn.send(reply)
    if unit is not None:
        unit.close()
    conn.close()


class ProcessStepper:
    """One process per controller; a period's requests go out together and the replies are gathered."""

    def __init__(self, scenario: Scenario, references: Mapping[str, Reference], mpc: MpcConfig,
                 replanners: Mapping[str, Replanner], fleet: Mapping[str, str]):
        ctx = mp.get_context("spawn")
        self.units = controller_units(scenario, fleet)
        self.conns, self.procs = [], []
        for name, ids in self.units:
            parent, child = ctx.Pipe()
            context = ControllerContext(mpc, {v: replanners[v] for v in ids if v in replanners}, name)
            args = (child, name, scenario, ids, {v: references[v] for v in ids}, context)
            proc = ctx.Process(target=_serve, args=args, daemon=True)
            proc.start()
            self.conns.append(parent)
            self.procs.append(proc)

    def _gather(self) -> list:
        replies = [c.recv() for c in self.conns]
        failed = [(ids, r) for (_, ids), r in zip(self.units, replies) if isinstance(r, Exception)]
        if failed:
            ids, exc = failed[0]
            raise RuntimeError(f"controller of {', '.join(ids)} failed in its process: {exc!r}") from exc
        return replies

    def initial_messages(self) -> list[PredictionMessage]:
        for c in self.conns:
            c.send(("initial",))
        return [m for reply in self._gather() for m in reply]

    def step(self, states: Mapping[str, np.ndarray], inboxes: dict[str, dict[str, PredictionMessage]],
             step: int, lost: frozenset[str] = frozenset(),
             ) -> tuple[dict[str, ControlOutput], list[FaultReport]]:
        for (_, ids), c in zip(self.units, self.conns):
            c.send(("step", {v: states[v] for v in ids}, {v: inboxes[v] for v in ids}, step, lost))
        outputs, faults = {}, []
        for outs, fault in self._gather():
            outputs.update((o.vehicle_id, o) for o in outs)
            faults += [fault] if fault is not None else []
        return outputs, faults

    def close(self) -> None:
        for c, p in zip(self.conns, self.procs):
            try:
                c.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self.conns, self.procs = [], []
