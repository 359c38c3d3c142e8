"""Injected faults: a lossy, late bus, a vehicle that falls silent, noisy actuators and noisy state estimates.

`FaultConfig` says which faults a run has (all off by default). The closed loop then uses
- `FaultyBus` instead of `Bus`: each prediction is lost for each receiver independently with probability
  `drop_probability`, arrives `delay_periods` control periods late, and the `silent_vehicle` stops
  broadcasting from `silent_from` seconds on. The initial messages (samples of the shared references, known to
  everyone before the start) always arrive. A receiver therefore holds, per sender, the newest message that
  reached it; the controller treats an old one conservatively (see `stale_inflation`) and records it;
- `NoisyPlant` around the plant: each period's inputs get Gaussian noise (the actuators do not do exactly
  what was asked); the plant's states stay the truth, which the audit checks;
- `StateEstimator`: each controller measures its own state with Gaussian noise.

Every random draw comes from a generator seeded by `FaultConfig.seed` and a fixed stream number per fault, so
a run is reproducible and switching one fault on does not change the draws of another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.core.config import ConfigError
from rlcr.core.plant import Plant, PlantStep
from rlcr.scenario import Scenario, VehicleSpec

# Independent random streams, one per fault.
_DROP_STREAM, _ACTUATION_STREAM, _MEASUREMENT_STREAM = 1, 2, 3


class FaultError(ConfigError):
    """Fault settings that cannot be used; the message names the setting."""


def _whole(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _finite_non_negative(value: object) -> bool:
    return isinstance(value, int | float) and math.isfinite(value) and value >= 0


@dataclass(frozen=True)
class FaultConfig:
    """Faults injected into a run; the defaults are a fault-free run (the paper's setting)."""

    drop_probability: float = 0.0
    """Probability that a prediction message is lost, drawn independently for each receiver."""
    delay_periods: int = 0
    """Control periods by which every prediction arrives late, on top of the bus's one-period latency."""
    silent_vehicle: str = ""
    """A vehicle that stops broadcasting (it still receives and drives); empty for none."""
    silent_from: float = 0.0
    """Time (s) from which `silent_vehicle` broadcasts nothing."""
    actuation_noise: tuple[float, float] = (0.0, 0.0)
    """Standard deviations of the noise added to each period's input: acceleration (m/s^2), steering rate
    (rad/s)."""
    state_noise: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Standard deviations of the state-estimation noise on x, y (m), psi (rad), v (m/s), delta (rad)."""
    seed: int = 0
    """Seed of every fault's random draws (each fault draws from its own stream of it)."""

    def __post_init__(self) -> None:
        problems = []
        if not 0.0 <= self.drop_probability <= 1.0:
            problems.append(f"drop_probability must be in [0, 1], got {self.drop_probability}")
        if not _whole(self.delay_periods):
            problems.append(f"delay_periods must be a whole number >= 0, got {self.delay_periods!r}")
        if not _finite_non_negative(self.silent_from):
            problems.append(f"silent_from must be a finite time >= 0, got {self.silent_from!r}")
        if not _whole(self.seed):
            problems.append(f"seed must be a whole number >= 0, got {self.seed!r}")
        for name, size in (("actuation_noise", 2), ("state_noise", 5)):
            values = getattr(self, name)
            if len(values) != size or not all(_finite_non_negative(s) for s in values):
                problems.append(f"{name} must be {size} finite standard deviations >= 0, got {values!r}")
        if problems:
            raise FaultError("; ".join(problems))
        object.__setattr__(self, "actuation_noise", tuple(float(s) for s in self.actuation_noise))
        object.__setattr__(self, "state_noise", tuple(float(s) for s in self.state_noise))

    @property
    def communication(self) -> bool:
        return self.drop_probability > 0 or self.delay_periods > 0 or bool(self.silent_vehicle)

    @property
    def any(self) -> bool:
        return self.communication or any(self.actuation_noise) or any(self.state_noise)

    def check_against(self, scenario: Scenario) -> None:
        if self.silent_vehicle and self.silent_vehicle not in scenario.vehicle_ids:
            raise FaultError(f"silent_vehicle {self.silent_vehicle!r} is not a vehicle of {scenario.name!r} "
                             f"({', '.join(scenario.vehicle_ids)})")

    def rng(self, stream: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, stream])


def stale_inflation(age: int, spec: VehicleSpec, tau: float) -> float:
    """Extra margin (m) against another vehicle's prediction that is `age` periods old at the reading period.

    A fresh prediction is one period old (made in the previous period). An older one is held (shifted to the
    current period, its last state repeated) and inflated by the distance the other vehicle could have
    travelled since the prediction it should have sent, v_max (age - 1) tau.
    """
    return spec.v_max * tau * max(0, age - 1)


def body_speed_factor(spec: VehicleSpec) -> float:
    """The most any point of the body can move per metre the rear axle moves: the body turns about the rear
    axle at up to tan(delta_max) / wheelbase rad per metre, and its corners are farthest from it."""
    kappa = math.tan(spec.delta_max) / spec.wheelbase
    side = 1.0 + spec.width / 2 * kappa
    return max(math.hypot(side, x * kappa) for x in (spec.rear_overhang, spec.front_length))


def link_loss_reach(speed: float, spec: VehicleSpec, tau: float, lost_after: int) -> float:
    """How far (m) any point of a vehicle's body may get from where it was in a message, made at `speed`,
    when nothing it sent after reached the others: it drives on for at most `lost_after` + 1 periods, speeding
    up as fast as the limits allow, before it knows it lost the bus, then brakes to rest (LinkConfig)."""
    a, top = spec.a_max, max(spec.v_max, -spec.v_min)
    v0, drive = min(abs(speed), top), (lost_after + 1) * tau
    to_top = (top - v0) / a
    if drive <= to_top:
        distance, v_end = v0 * drive + a * drive**2 / 2, v0 + a * drive
    else:
        distance, v_end = (top**2 - v0**2) / (2 * a) + top * (drive - to_top), top
    return (distance + v_end**2 / (2 * a)) * body_speed_factor(spec)


def held_prediction(message: PredictionMessage, step: int, spec: VehicleSpec, tau: float,
                    lost_after: int | None) -> tuple[np.ndarray, float]:
    """Another vehicle's prediction as a receiver may take it at period `step`, (N + 1, 5), and the margin (m)
    to add against it.

    A message up to `lost_after` periods old is shifted to `step` and inflated by `stale_inflation`. An
    older one means its sender has lost the bus and is braking or at rest (LinkConfig): when that bound is
    the tighter, the sender is taken as standing where the message started, inflated by `link_loss_reach`.
    """
    age = message.age(step)
    inflation = stale_inflation(age, spec, tau)
    if lost_after is not None and age > lost_after:
        reach = link_loss_reach(float(message.states[0, 3]), spec, tau, lost_after)
        if reach < inflation:
            rest = message.states[0].copy()
            rest[3] = 0.0
            return np.repeat(rest[None], len(message.states), axis=0), reach
    return message.shifted(step), inflation


@dataclass
class BusCounts:
    """What the faulty bus did to the messages, over the run (one count per message and receiver)."""

    delivered: int = 0
    dropped: int = 0
    silenced: int = 0

    def as_dict(self) -> dict[str, int]:
        return {"delivered": self.delivered, "dropped": self.dropped, "silenced": self.silenced}


@dataclass
class FaultyBus:
    """The `Bus` interface with lost, late and missing messages; each receiver keeps its own view."""

    vehicle_ids: tuple[str, ...]
    faults: FaultConfig
    counts: BusCounts = field(default_factory=BusCounts)

    def __post_init__(self) -> None:
        self._rng = self.faults.rng(_DROP_STREAM)
        self._period = -1  # the period whose messages are being published
        self._published: set[str] = set()
        # (deliver at the close of this period, receiver, message)
        self._in_flight: list[tuple[int, str, PredictionMessage]] = []
        self._delivered: dict[str, dict[str, PredictionMessage]] = {v: {} for v in self.vehicle_ids}

    def publish(self, message: PredictionMessage) -> None:
        if message.sender not in self.vehicle_ids:
            raise ValueError(f"unknown sender {message.sender!r}; the bus serves {list(self.vehicle_ids)}")
        if message.sender in self._published:
            raise ValueError(f"{message.sender!r} already published in this period")
        self._published.add(message.sender)
        initial = message.step < 0
        for receiver in self.vehicle_ids:
            if receiver == message.sender:
                continue
            faults = self.faults
            if not initial and not self.can_send(message.sender, message.time):
                self.counts.silenced += 1
            elif not initial and faults.drop_probability > 0 and self._rng.random() < faults.drop_probability:
                self.counts.dropped += 1
            else:
                delay = 0 if initial else self.faults.delay_periods
                self._in_flight.append((self._period + delay, receiver, message))

    def close_period(self) -> None:
        """Deliver what is due at the end of this period (newer messages replace older ones of the sender)."""
        due = [m for m in self._in_flight if m[0] <= self._period]
        self._in_flight = [m for m in self._in_flight if m[0] > self._period]
        for _, receiver, message in due:
            held = self._delivered[receiver].get(message.sender)
            if held is None or held.step < message.step:
                self._delivered[receiver][message.sender] = message
                self.counts.delivered += 1
        self._published = set()
        self._period += 1

    def can_send(self, sender: str, time: float) -> bool:
        """Whether `sender`'s radio can send at `time`: not the silent vehicle's from `silent_from` on."""
        return not (sender == self.faults.silent_vehicle and time >= self.faults.silent_from)

    def inbox(self, receiver: str) -> dict[str, PredictionMessage]:
        """The newest message of every other vehicle that reached `receiver`, by sender."""
        if receiver not in self.vehicle_ids:
            raise ValueError(f"unknown receiver {receiver!r}; the bus serves {list(self.vehicle_ids)}")
        return dict(self._delivered[receiver])


class NoisyPlant:
    """A plant whose actuators add Gaussian noise to each period's inputs (held over the period)."""

    def __init__(self, plant: Plant, faults: FaultConfig):
        self.plant = plant
        self.vehicle_ids = plant.vehicle_ids
        self._std = np.array(faults.actuation_noise)
        self._rng = faults.rng(_ACTUATION_STREAM)

    @property
    def time(self) -> float:
        return self.plant.time

    @property
    def states(self) -> np.ndarray:
        return self.plant.states

    def reset(self, states: np.ndarray) -> None:
        self.plant.reset(states)

    def step(self, inputs: np.ndarray, duration: float) -> PlantStep:
        inputs = np.asarray(inputs, dtype=float)
        noise = self._rng.normal(0.0, 1.0, size=inputs.shape) * self._std
        return self.plant.step(inputs + noise, duration)


class StateEstimator:
    """What the controllers measure: the true states plus Gaussian noise, kept inside the physical speed and
    steering limits (an estimator knows those)."""

    def __init__(self, spec: VehicleSpec, faults: FaultConfig):
        self._std = np.array(faults.state_noise)
        self._rng = faults.rng(_MEASUREMENT_STREAM)
        self._lower, self._upper = spec.state_lower, spec.state_upper

    def measure(self, states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=float)
        if not self._std.any():
            return states
        noisy = states + self._rng.normal(0.0, 1.0, size=states.shape) * self._std
        return np.clip(noisy, self._lower, self._upper)
