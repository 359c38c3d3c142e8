"""Controllers written against rlcr's public interface only, outside the rlcr package (the tests name them
`thirdparty_controllers:NAME`): a rule-based one that works, and others that misbehave in each way the closed
loop must survive."""

from __future__ import annotations

import time

import numpy as np

from rlcr.control.bus import PredictionMessage


class Follower:
    """Follows the reference with a proportional law on speed and steering: a simple controller of its own.
    It returns bare inputs (a, omega); the closed loop broadcasts their prediction."""

    def __init__(self, scenario, vehicle_id, reference, tau=0.1):
        self.reference, self.spec, self.tau = reference, scenario.vehicle, tau
        self.closed = False

    def step(self, state, inbox, step):
        target = self.reference.sample([(step + 1) * self.tau])[0]
        a = np.clip((target[3] - state[3]) / self.tau, -self.spec.a_max, self.spec.a_max)
        omega = np.clip((target[4] - state[4]) / self.tau, -self.spec.omega_max, self.spec.omega_max)
        return (float(a), float(omega))

    def close(self):
        self.closed = True


def follower(scenario, vehicle_id, reference, *, context=None):
    """The factory: `make(scenario, vehicle_id, reference)`, asking for the run's settings too."""
    return Follower(scenario, vehicle_id, reference, context.mpc.tau if context is not None else 0.1)


def plain_follower(scenario, vehicle_id, reference):
    """A factory that does not ask for the run's settings."""
    return Follower(scenario, vehicle_id, reference)


class _Bad:
    def __init__(self, output):
        self.output = output

    def step(self, state, inbox, step):
        return self.output(step) if callable(self.output) else self.output


def _fail(step):
    raise ZeroDivisionError(f"the controller divided by zero at period {step}")


def raising(scenario, vehicle_id, reference):
    return _Bad(_fail)


def nan(scenario, vehicle_id, reference):
    return _Bad(np.array([np.nan, 0.0]))


def wrong_shape(scenario, vehicle_id, reference):
    return _Bad([0.1, 0.0, 0.0])


def too_strong(scenario, vehicle_id, reference):
    return _Bad(np.array([10.0 * scenario.vehicle.a_max, 0.0]))


def broken_factory(scenario, vehicle_id, reference):
    raise RuntimeError("no licence for this controller")


def odd_message(scenario, vehicle_id, reference):
    """Broadcasts a prediction that is not finite."""
    class Odd:
        def step(self, state, inbox, step):
            from rlcr.control.output import ControlOutput

            states = np.repeat(np.asarray(state, dtype=float)[None], 3, axis=0)
            states[-1, 0] = np.inf
            return ControlOutput(vehicle_id, np.zeros(2), np.zeros((1, 2)),
                                 PredictionMessage(vehicle_id, step, 0.0, states))
    return Odd()


def slow(scenario, vehicle_id, reference):
    """Brakes, taking 0.15 s per step: longer than the paper's control period."""
    class Slow:
        def step(self, state, inbox, step):
            time.sleep(0.15)
            return np.array([-np.clip(state[3] / 0.1, -1.0, 1.0), 0.0])
    return Slow()


def joint_brake(scenario, vehicle_ids, references):
    """A joint controller: one object for every vehicle it is given, braking them all."""
    class Joint:
        def step(self, states, inboxes, step):
            return {v: np.array([-np.clip(z[3] / 0.1, -1.0, 1.0), 0.0]) for v, z in states.items()}
    return Joint()


joint_brake.joint = True
