"""How the closed loop drives a controller (rlcr.control.controllers): it times every step, checks every
output, and turns a controller that misbehaves into a braking vehicle, never into a crash.

A *controller fault* is a period in which the controller raised, or returned an input that is not finite, not
of shape (2,), or outside the vehicle's limits (|a| <= a_max, |omega| <= omega_max), or a prediction that is
not finite or not its vehicle's. The vehicle then applies the braking plan (rlcr.control.fallback: stop as
fast as the limits allow, steering chosen for clearance, or go on with the plan it broadcast the period
before), the period's record says so (`SolveRecord.fault`, status `FAULT_STATUS`) and the first fault's
description and traceback are kept for the run folder. A factory that raises is a fault in every period.

A vehicle that has lost the bus (the closed loop says which: rlcr.control.bus.has_lost_bus) brakes to rest at
once and holds there, whatever its controller would do, until it has the bus again (status
`LINK_LOST_STATUS`): the others count on it (rlcr.control.mpc_config.LinkConfig).

Every step is timed around the call (`SolveRecord.step_time`); a step longer than the control period is a
*deadline miss* (`SolveRecord.deadline_miss`): the input is still applied (the simulation waits), the miss is
counted.

A prediction is broadcast for every vehicle every period, with the horizon of the run's MPC settings: a
controller's own prediction is cut or extended (its last state repeated) to N + 1 states; a bare input, or a
ControlOutput without a message, is broadcast as its planned inputs (a bare input held over the horizon)
applied to the measured state with the vehicle model.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.control.controllers import ControllerContext, find_factory, is_joint, make_controller
from rlcr.control.fallback import braking_plan
from rlcr.control.output import ControlOutput, SolveRecord
from rlcr.core.dynamics import NU, NX, rk4
from rlcr.core.trajectory import Reference
from rlcr.scenario import Scenario, VehicleSpec

FAULT_STATUS = "Controller_Fault"
"""The status of a period in which the controller faulted and the braking plan was applied."""
LINK_LOST_STATUS = "Link_Lost"
"""The status of a period in which the vehicle had lost the bus and braked, or held at rest
(rlcr.control.mpc_config.LinkConfig); its controller was not asked."""
INPUT_STATUS = "Controller_Input"
"""The status of a period in which the controller returned its input without a record of its own."""
LIMIT_TOLERANCE = 1e-6
"""Relative slack on the input limits before an input counts as outside them: what a solver's bound
tolerance leaves (IPOPT's relaxed bounds), far below anything a plant would feel."""
MAX_FAULT_TEXT = 300
"""Characters of a fault's description kept in the record (solves.csv); the full traceback is kept apart."""


class ControllerFault(Exception):
    """An output the closed loop cannot apply; the message says what is wrong with it."""


@dataclass(frozen=True)
class FaultReport:
    """The first fault of a run: where, which controller, what, and the traceback when it raised."""

    vehicle_id: str
    step: int
    controller: str
    fault: str
    traceback: str = ""

    def text(self) -> str:
        head = f"vehicle {self.vehicle_id}, period {self.step}, controller {self.controller}: {self.fault}"
        return head + ("\n\n" + self.traceback if self.traceback else "") + "\n"


def broadcast_prediction(state: np.ndarray, inputs: np.ndarray, spec: VehicleSpec, tau: float,
                         horizon: int) -> np.ndarray:
    """(N + 1, 5): `inputs` (M, 2) applied from `state`, one per period, with the vehicle model (RK4), the
    last input held to the horizon, speed and steering kept within the limits."""
    inputs = np.asarray(inputs, dtype=float).reshape(-1, NU)
    z, states = np.array(state, dtype=float), [np.array(state, dtype=float)]
    for k in range(horizon):
        z = rk4(z, inputs[min(k, len(inputs) - 1)], tau, spec.wheelbase)
        z[3] = float(np.clip(z[3], spec.v_min, spec.v_max))
        z[4] = float(np.clip(z[4], -spec.delta_max, spec.delta_max))
        states.append(z)
    return np.array(states)


def fit_horizon(states: np.ndarray, horizon: int) -> np.ndarray:
    """A prediction's states with exactly N + 1 rows (cut, or the last repeated) and five columns."""
    states = np.asarray(states, dtype=float)
    rows = states[np.minimum(np.arange(horizon + 1), len(states) - 1)]
    if rows.shape[1] < NX:
        rows = np.hstack([rows, np.zeros((len(rows), NX - rows.shape[1]))])
    return rows[:, :NX]


class ControllerUnit:
    """One controller as the closed loop drives it: the vehicle (or, joint, the vehicles) it serves, built by
    the factory `name` names, guarded and timed (see the module docstring)."""

    def __init__(self, name: str, scenario: Scenario, vehicle_ids: tuple[str, ...],
                 references: Mapping[str, Reference | None], context: ControllerContext,
                 factory: Callable[..., Any] | None = None):
        self.name, self.ids, self.context = name, tuple(vehicle_ids), context
        self.spec, self.tau, self.horizon = scenario.vehicle, context.mpc.tau, context.mpc.horizon
        self.references = {v: references.get(v) for v in self.ids}
        self.starts = {v: scenario.task(v).start.as_state() for v in self.ids}
        self._obstacles = [p.vertices for p in scenario.lot.obstacle_polytopes]
        self._plans: dict[str, np.ndarray] = {}  # the inputs each vehicle broadcast last period
        self.first_fault: FaultReport | None = None
        self._reported = False
        factory = factory or find_factory(name)
        self.joint = is_joint(factory)
        if not self.joint and len(self.ids) != 1:
            raise ValueError(f"controller {name!r} drives one vehicle, not {list(self.ids)}")
        self._broken = ""  # why the factory gave no controller
        try:
            if self.joint:
                self.controller = make_controller(factory, scenario, self.ids, self.references, context)
            else:
                v = self.ids[0]
                self.controller = make_controller(factory, scenario, v, self.references[v], context)
        except Exception as exc:  # noqa: BLE001 - a factory that raises is a fault, reported, not a crash
            self.controller = None
            self._broken = f"the factory {_describe(exc)}"
            self._note(self.ids[0], -1, self._broken, traceback.format_exc())

    # ------------------------------------------------------------ messages

    def initial_messages(self) -> list[PredictionMessage]:
        """The predictions broadcast before the first period, in `vehicle_ids` order."""
        made: Mapping[str, Any] = {}
        initial = getattr(self.controller, "initial_message", None)
        if callable(initial):
            try:
                made = initial() if self.joint else {self.ids[0]: initial()}
                if not isinstance(made, Mapping):
                    raise ControllerFault(f"initial_message() of a joint controller returned "
                                          f"{type(made).__name__}, not a mapping by vehicle id")
            except Exception as exc:  # noqa: BLE001 - any failure: the default message, the fault noted
                self._note(self.ids[0], -1, f"initial_message() {_describe(exc)}", _trace(exc))
                made = {}
        messages = []
        for v in self.ids:
            message = made.get(v)
            try:
                if message is not None:
                    messages.append(self._checked_message(v, message, -1))
                    continue
            except ControllerFault as exc:
                self._note(v, -1, f"initial_message(): {exc}", "")
            messages.append(self._default_initial(v))
        return messages

    def _default_initial(self, v: str) -> PredictionMessage:
        """As the distributed MPC's (Algorithm 1, lines 9-10): the reference sampled at periods -1, 0, ...,
        N - 1, or the start state held without a reference."""
        reference = self.references[v]
        if reference is None:
            states = np.repeat(self.starts[v][None], self.horizon + 1, axis=0)
        else:
            states = reference.sample(np.clip((np.arange(self.horizon + 1) - 1) * self.tau, 0.0, None))
        return PredictionMessage(v, -1, -self.tau, states)

    def _checked_message(self, v: str, message: Any, step: int) -> PredictionMessage:
        if not isinstance(message, PredictionMessage):
            raise ControllerFault(f"the message is a {type(message).__name__}, not a PredictionMessage")
        if message.sender != v:
            raise ControllerFault(f"the message is sent as {message.sender!r}, not as {v!r}")
        if message.step != step:
            raise ControllerFault(f"the message is labelled period {message.step}, not {step}")
        if not np.all(np.isfinite(message.states)):
            raise ControllerFault("the message's predicted states are not finite")
        states = fit_horizon(message.states, self.horizon)
        if states.shape == message.states.shape:
            return message
        return replace(message, states=states)

    # ------------------------------------------------------------ control

    def step(self, states: Mapping[str, np.ndarray], inboxes: Mapping[str, Mapping[str, PredictionMessage]],
             step: int, lost: frozenset[str] = frozenset()) -> tuple[list[ControlOutput], FaultReport | None]:
        """The outputs of period `step` for `vehicle_ids`, in that order, and the run's first fault if it
        happened now (once). The vehicles in `lost` have lost the bus: they brake (LinkConfig)."""
        raw: Mapping[str, Any] = {}
        problems: dict[str, tuple[str, str]] = {}  # vehicle -> (fault, traceback)
        start = time.perf_counter()
        if self.controller is None:
            problems = {v: (self._broken, "") for v in self.ids}
        elif set(self.ids) <= lost:
            pass  # every vehicle it drives brakes for the lost bus: nothing to ask the controller
        else:
            try:
                if self.joint:
                    raw = self.controller.step({v: np.array(states[v], dtype=float) for v in self.ids},
                                               {v: dict(inboxes[v]) for v in self.ids}, step)
                    if not isinstance(raw, Mapping):
                        raise ControllerFault(f"a joint controller's step returned {type(raw).__name__}, not "
                                              "a mapping by vehicle id")
                else:
                    v = self.ids[0]
                    raw = {v: self.controller.step(np.array(states[v], dtype=float), dict(inboxes[v]), step)}
            except Exception as exc:  # noqa: BLE001 - any failure of the controller is a fault, not a crash
                problems = {v: (f"step() {_describe(exc)}", _trace(exc)) for v in self.ids}
        elapsed = time.perf_counter() - start
        late = elapsed > self.tau
        outputs = []
        for v in self.ids:
            state = np.asarray(states[v], dtype=float)
            output = None
            if v in lost:
                output = self._braking(v, state, inboxes[v], step, elapsed, "", LINK_LOST_STATUS)
            elif v not in problems:
                try:
                    if v not in raw:
                        raise ControllerFault(f"no output for vehicle {v!r}")
                    output = self._checked_output(v, raw[v], state, step, elapsed)
                except ControllerFault as exc:
                    problems[v] = (str(exc), "")
                except Exception as exc:  # noqa: BLE001 - an output that breaks the checks is a fault too
                    problems[v] = (f"its output {_describe(exc)}", _trace(exc))
            if output is None:
                fault, trace = problems[v]
                self._note(v, step, fault, trace)
                output = self._braking(v, state, inboxes[v], step, elapsed, fault)
            output = replace(output, record=replace(output.record, controller=self.name, step_time=elapsed,
                                                    deadline_miss=late))
            self._plans[v] = np.asarray(output.plan_inputs, dtype=float)
            outputs.append(output)
        return outputs, self._new_fault()

    def _checked_output(self, v: str, out: Any, state: np.ndarray, step: int,
                        elapsed: float) -> ControlOutput:
        """The output as applied and broadcast; ControllerFault when it cannot be."""
        if isinstance(out, ControlOutput):
            if out.vehicle_id != v:
                raise ControllerFault(f"the output is for vehicle {out.vehicle_id!r}, not {v!r}")
            u = self._checked_input(out.input)
            plan = np.asarray(out.plan_inputs, dtype=float) if out.plan_inputs is not None else u[None]
            if plan.ndim != 2 or plan.shape[1:] != (NU,) or not len(plan) or not np.all(np.isfinite(plan)):
                raise ControllerFault(f"plan_inputs of shape {plan.shape} (finite, (M, 2) expected)")
            if out.message is None:
                message = self._rolled(v, state, plan, step)
            else:
                message = self._checked_message(v, out.message, step)
            record = out.record if out.record is not None else self._record(v, step, elapsed, INPUT_STATUS)
            return ControlOutput(v, u, plan, message, record)
        u = self._checked_input(out)
        return ControlOutput(v, u, u[None], self._rolled(v, state, u[None], step),
                             self._record(v, step, elapsed, INPUT_STATUS))

    def _checked_input(self, value: Any) -> np.ndarray:
        try:
            u = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ControllerFault(f"the input {_short(value)} is not numbers (a, omega)") from None
        if u.shape != (NU,):
            raise ControllerFault(f"the input has shape {u.shape}, not (2,): {_short(value)}")
        if not np.all(np.isfinite(u)):
            raise ControllerFault(f"the input is not finite: {_short(value)}")
        limits = np.array([self.spec.a_max, self.spec.omega_max])
        if np.any(np.abs(u) > limits * (1 + LIMIT_TOLERANCE)):
            raise ControllerFault(f"the input (a, omega) = ({u[0]:.4g}, {u[1]:.4g}) is outside the limits "
                                  f"|a| <= {limits[0]:g}, |omega| <= {limits[1]:g}")
        return u

    def _rolled(self, v: str, state: np.ndarray, plan: np.ndarray, step: int) -> PredictionMessage:
        states = broadcast_prediction(state, plan, self.spec, self.tau, self.horizon)
        return PredictionMessage(v, step, step * self.tau, states)

    def _record(self, v: str, step: int, elapsed: float, status: str, fault: str = "") -> SolveRecord:
        return SolveRecord(v, step, elapsed, 0, status, not fault, bool(fault), 0, fault=fault)

    def _braking(self, v: str, state: np.ndarray, inbox: Mapping[str, PredictionMessage], step: int,
                 elapsed: float, fault: str, status: str = FAULT_STATUS) -> ControlOutput:
        """The braking plan of a vehicle whose controller faulted, against the others' predictions; one that
        lost the bus brakes at once (LinkConfig), not after the rest of the plan it broadcast."""
        others = [m.shifted(step) for m in inbox.values() if m.step <= step]
        previous = self._plans.get(v) if status == FAULT_STATUS else None
        plan = braking_plan(state, self.spec, self.tau, self.horizon, self._obstacles, others,
                            None if previous is None else previous[1:])
        message = PredictionMessage(v, step, step * self.tau, plan.states)
        if status == FAULT_STATUS:
            record = self._record(v, step, elapsed, status, fault[:MAX_FAULT_TEXT])
        else:
            record = SolveRecord(v, step, elapsed, 0, status, False, True, 0)
        return ControlOutput(v, plan.inputs[0].copy(), plan.inputs, message, record)

    # ------------------------------------------------------------ faults, end

    def _note(self, v: str, step: int, fault: str, trace: str) -> None:
        if self.first_fault is None:
            self.first_fault = FaultReport(v, step, self.name, fault, trace)

    def _new_fault(self) -> FaultReport | None:
        if self.first_fault is None or self._reported:
            return None
        self._reported = True
        return self.first_fault

    def close(self) -> None:
        close = getattr(self.controller, "close", None)
        self.controller = None
        if callable(close):
            try:
                close()
            except Exception:  # noqa: BLE001, S110 - a controller that fails to close: the run is over
                pass


def _describe(exc: BaseException) -> str:
    if isinstance(exc, ControllerFault):
        return str(exc)
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return f"raised {text}"[:MAX_FAULT_TEXT]


def _trace(exc: BaseException) -> str:
    return "" if isinstance(exc, ControllerFault) else "".join(traceback.format_exception(exc))


def _short(value: Any) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."
