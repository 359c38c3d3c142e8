"""Jams resolved by agreement: who yields when stuck vehicles block each other, and how the yielder backs off.

Each vehicle's MPC takes the others' broadcast plans as fixed, so two vehicles wedged against each other can
both wait for good. When a vehicle's stuck test fires (RecoveryConfig.resync_after), it first asks whether it
is in a jam: whether a vehicle of higher priority is within `JamConfig.partner_distance` of its body and is
blocked too: its latest message says it is stuck (`PredictionMessage.stuck`) or plans to stand still. If so
it *yields*: instead of
replanning from where it stands it drives back along its own reference (its strategy's earlier cells, the way
it came, so free of the lot's obstacles) for `back_off` seconds of the reference, holds there for `hold`
seconds, then goes on along its reference from that point. A vehicle with no such partner keeps the right of
way and recovers as before (replan, clock set back).

The priority order is the scenario's vehicle order (the first vehicle has the highest), which every vehicle
knows before the start: deciding it needs no message, so lost or late messages cannot make two vehicles
disagree on it. What messages do decide is whether a partner is near and stuck, and there an unknown counts
as the worst case: a partner's last known body is grown by how far it could have driven since
(`rlcr.control.faults.held_prediction`), and a message older than `message_age` counts as blocked. A partner
standing still shows it in every message it sends, late or not, so a vehicle of lower priority stuck next to
it yields whatever the bus dropped or delayed: of two vehicles blocking each other at most the one of higher
priority keeps the right of way (tests/test_jam.py checks this over random faults).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.control.faults import held_prediction
from rlcr.core.config import ConfigError
from rlcr.core.geometry import body_corners, polygon_distances
from rlcr.core.trajectory import PiecewisePolynomial, Reference
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario import TargetSet


@dataclass(frozen=True)
class JamConfig:
    """When stuck vehicles count as a jam, and how the vehicle that yields backs off (not paper)."""

    enabled: bool = True
    """Resolve jams by agreement; off: every stuck vehicle replans from where it stands, as before."""
    partner_distance: float = 1.5
    """Distance (m) between the bodies of two stuck vehicles within which they block each other."""
    message_age: float = 1.0
    """Age (s) beyond which a partner's last message is too old to tell whether it is blocked: it counts as
    blocked (the safe side: the vehicle of lower priority yields)."""
    standing_speed: float = 0.1
    """Speed (m/s) below which a partner whose whole broadcast plan stays is standing still: blocked."""
    arrived_heading: float = 0.15
    """Heading error (rad) within which a partner in its target box counts as arrived: it will not move
    again, so yielding to it frees nothing (the stuck vehicle replans round it instead)."""
    back_off: float = 4.0
    """Seconds of its own reference the yielding vehicle drives back along (less where its reference starts
    closer)."""
    hold: float = 6.0
    """Seconds the yielding vehicle waits at the point it backed off to before it goes on along its
    reference: time for the vehicle that kept the right of way to get through. A vehicle making room waits
    as long."""
    room_distance: float = 1.5
    """Metres a vehicle parked on its goal drives straight away from a stuck vehicle beside it (forward or
    back, whichever leaves the more room) before it holds and comes back: a stuck vehicle never yields to a
    parked one, so the parked one makes the room. 0: parked vehicles stay."""
    room_speed: float = 0.5
    """Top speed (m/s) of a vehicle making room, out and back."""
    min_room: float | None = None
    """Seconds of its reference a vehicle of lower priority must be able to drive back for its yield to free
    anything (its reference may start just behind it: a replan starts where the vehicle stood). One with
    less is *cornered*: its messages name the partners it yields to (`PredictionMessage.cornered`), a
    partner that reads its name there yields to it, and once every such partner has acknowledged one of
    those messages the cornered vehicle keeps the right of way. None: the vehicle of lower priority always
    yields."""

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"JamConfig.enabled must be true or false, got {self.enabled!r}")
        values = {"partner_distance": self.partner_distance, "message_age": self.message_age,
                  "standing_speed": self.standing_speed, "arrived_heading": self.arrived_heading,
                  "back_off": self.back_off, "hold": self.hold, "room_distance": self.room_distance}
        bad = [f"{name} must be a finite number >= 0, got {value!r}" for name, value in values.items()
               if isinstance(value, bool) or not isinstance(value, int | float)
               or not (math.isfinite(value) and value >= 0)]
        if self.min_room is not None and not _positive(self.min_room):
            bad.append(f"min_room must be None or a finite time > 0 s, got {self.min_room!r}")
        if not _positive(self.room_speed):
            bad.append(f"room_speed must be a finite speed > 0 m/s, got {self.room_speed!r}")
        if bad:
            raise ConfigError("JamConfig: " + "; ".join(bad))


def _positive(value: object) -> bool:
    """Whether `value` is a finite number > 0 (not a bool)."""
    return (not isinstance(value, bool) and isinstance(value, int | float)
            and math.isfinite(value) and value > 0)


def _gap(corners: np.ndarray, pose: np.ndarray, spec: VehicleSpec) -> float:
    """Distance (m) between the body with `corners` (4, 2) and the body at `pose` (x, y, psi, ...)."""
    return float(polygon_distances(corners[None], body_corners(pose[:3], spec))[0])


def higher_priority_partners(me: str, state: np.ndarray, inbox: Mapping[str, PredictionMessage], step: int,
                             order: Sequence[str], targets: Mapping[str, TargetSet], spec: VehicleSpec,
                             tau: float, config: JamConfig, lost_after: int | None) -> tuple[str, ...]:
    """The vehicles ahead of `me` in `order` that may be blocked within partner_distance of `me` at `state`,
    judged from the messages in `inbox` at period `step`, unknowns counted as the worst case (see the module
    docstring), and not arrived in their `targets`; empty: `me` keeps the right of way. `lost_after`:
    LinkConfig.lost_after, for the margin against an old message (rlcr.control.faults.held_prediction)."""
    rank = {v: k for k, v in enumerate(order)}
    mine = body_corners(state[:3], spec)
    partners = []
    for other in order[:rank[me]]:
        message = inbox.get(other)
        if message is None:  # never heard of: it may be anywhere, stuck
            partners.append(other)
            continue
        age = message.age(step)
        plan, inflation = held_prediction(message, step, spec, tau, lost_after)
        if _gap(mine, plan[0], spec) - inflation > config.partner_distance:
            continue
        if age * tau <= config.message_age and targets[other].contains(plan[0], config.arrived_heading):
            continue  # parked on its goal for good
        standing = float(np.max(np.abs(plan[:, 3]))) < config.standing_speed
        if message.stuck or standing or age * tau > config.message_age:
            partners.append(other)
    return tuple(partners)


def cornered_by(me: str, inbox: Mapping[str, PredictionMessage]) -> tuple[str, ...]:
    """The vehicles whose newest message in `inbox`, however old, names `me` among the partners they are
    cornered against (JamConfig.min_room): `me` yields to them. Of any age: a cornered vehicle keeps the
    right of way once `me` has acknowledged such a message, so `me` must yield as long as it is the newest."""
    return tuple(sorted(sender for sender, m in inbox.items() if me in m.cornered))


def heard_since(me: str, partners: Sequence[str], since: int | None,
                inbox: Mapping[str, PredictionMessage]) -> bool:
    """Whether every one of `partners` has acknowledged, in its newest message in `inbox`, a message of `me`
    from period `since` on (never, with `since` None)."""
    return since is not None and all(p in inbox and inbox[p].heard_step(me) >= since for p in partners)


def cornered_decision(partners: tuple[str, ...], room: float, since: int | None, step: int, me: str,
                      inbox: Mapping[str, PredictionMessage], config: JamConfig
                      ) -> tuple[tuple[str, ...], int | None, bool]:
    """Whether a stuck vehicle `me` with higher-priority `partners` (higher_priority_partners) and `room`
    seconds of its reference to back off is cornered (JamConfig.min_room), from which period its messages
    say so (`since`: kept while the partners stay the same, else this `step`), and whether it keeps the right
    of way: every partner's newest message in `inbox` acknowledges one of its messages from `since` on.
    Returns (the partners it is cornered against, since, keeps the right of way)."""
    if config.min_room is None or not partners or room >= config.min_room:
        return (), None, False
    return partners, (step if since is None else since), heard_since(me, partners, since, inbox)


def stuck_beside(me: str, state: np.ndarray, inbox: Mapping[str, PredictionMessage], step: int,
                 targets: Mapping[str, TargetSet], spec: VehicleSpec, tau: float,
                 config: JamConfig) -> tuple[str, ...]:
    """The vehicles, of any priority, whose message of at most `message_age` says they are stuck, not arrived
    in their `targets`, within partner_distance of `me` at `state`: those a vehicle parked on its goal makes
    room for (`room_reference`). Only parked vehicles make room and a stuck one never yields to one it knows
    is parked, so on a bus that loses nothing only one of the two gives way (a lost message can make both
    give way). Nor do they both wait on the other for want of a message: one older than
    `message_age`, 1 s, is older than LinkConfig.lost_after, 10 periods, so its sender has lost the bus and
    holds at rest, and making room for it would free nothing."""
    mine = body_corners(state[:3], spec)
    found = []
    for other, message in sorted(inbox.items()):
        if other == me or not message.stuck or message.age(step) * tau > config.message_age:
            continue
        pose = message.shifted(step)[0]
        if targets[other].contains(pose, config.arrived_heading):
            continue
        if _gap(mine, pose, spec) <= config.partner_distance:
            found.append(other)
    return tuple(found)


def room_reference(vehicle_id: str, state: np.ndarray, away_from: Sequence[np.ndarray], spec: VehicleSpec,
                   config: JamConfig, tau: float) -> Reference | None:
    """A reference for a vehicle parked at `state` making room: straight along its heading for room_distance
    m, forward or back, whichever moves its body farther from the bodies `away_from` (corners (4, 2) each),
    at up to room_speed, held there `hold` s, and straight back to `state` at rest. None when neither way
    moves it farther off."""
    if config.room_distance <= 0:
        return None
    heading = np.array([np.cos(state[2]), np.sin(state[2])])

    def clearance(shift: float) -> float:
        pose = np.array([*(state[:2] + shift * heading), state[2]])
        body = body_corners(pose, spec)
        return min(float(polygon_distances(body[None], corners)[0]) for corners in away_from)

    now = clearance(0.0)
    direction = max((1.0, -1.0), key=lambda d: clearance(d * config.room_distance))
    if clearance(direction * config.room_distance) <= now:
        return None
    # trapezoidal speed profile out, a hold, the same profile back; accelerating at half the limit
    accel, top, length = spec.a_max / 2, config.room_speed, config.room_distance
    top = min(top, math.sqrt(accel * length))
    ramp, cruise = top / accel, length / top - top / accel
    leg = 2 * ramp + cruise
    times = np.arange(0.0, 2 * leg + config.hold + tau / 2, tau / 2)

    def speed_and_accel(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.clip(t, 0.0, leg)
        v = np.minimum.reduce([accel * t, np.full_like(t, top), accel * (leg - t)]).clip(0.0)
        a = np.where(t < ramp, accel, np.where(t > ramp + cruise, -accel, 0.0))
        return v, np.where((t <= 0) | (t >= leg), 0.0, a)

    def travelled(t: np.ndarray) -> np.ndarray:
        t = np.clip(t, 0.0, leg)
        up = np.minimum(t, ramp)
        mid = np.clip(t - ramp, 0.0, cruise)
        down = np.clip(t - ramp - cruise, 0.0, ramp)
        return accel * up**2 / 2 + top * mid + top * down - accel * down**2 / 2

    back = times - leg - config.hold
    v_out, a_out = speed_and_accel(times)
    v_back, a_back = speed_and_accel(back)
    s = direction * (travelled(times) - travelled(back))
    v = direction * (v_out - v_back)
    a = direction * (a_out - a_back)
    states = np.column_stack([state[0] + s * heading[0], state[1] + s * heading[1],
                              np.full_like(times, state[2]), v, np.zeros_like(times)])
    inputs = np.column_stack([a, np.zeros_like(times)])
    return Reference(vehicle_id, PiecewisePolynomial.linear(times, states),
                     PiecewisePolynomial.linear(times, inputs), np.array([0.0, float(times[-1])]))


@dataclass(frozen=True)
class Yield:
    """A vehicle giving way: from shared-clock time `start` it drives its reference back from time
    `from_time` to `to_time` (at the clock's pace), holds there, and goes on at clock time `until`."""

    partners: tuple[str, ...]
    start: float
    from_time: float
    to_time: float
    until: float

    @classmethod
    def begin(cls, partners: tuple[str, ...], clock: float, reference_time: float,
              config: JamConfig) -> Yield:
        to_time = max(0.0, reference_time - config.back_off)
        return cls(partners, clock, reference_time, to_time, clock + (reference_time - to_time) + config.hold)

    def reference_time(self, clock: float) -> float:
        """The reference time the yielding vehicle tracks at shared-clock time `clock`."""
        return max(self.to_time, self.from_time - (clock - self.start))

    def node_times(self, clock: float, tau: float, horizon: int) -> np.ndarray:
        """Reference times of the MPC's nodes 1..N: backwards at the clock's pace, then held."""
        return np.maximum(self.to_time, self.reference_time(clock) - tau * np.arange(1, horizon + 1))

    def backing(self, clock: float) -> bool:
        return self.reference_time(clock) > self.to_time

    def over(self, clock: float) -> bool:
        return clock >= self.until - 1e-9


def yield_reference(reference: Reference, times: np.ndarray, to_time: float) -> tuple[np.ndarray, np.ndarray]:
    """The reference states (n, 5) and inputs (n, 2) of MPC nodes at reference `times` (Yield.node_times)
    while yielding: the path's earlier states driven the other way, its speed negated and its steering
    rate too (the same path and steering, run backwards in time), and speed and inputs 0 where a node holds
    at the point it backed off to (`to_time`). They serve as the nodes' reference and, as the cold start, a
    guess that follows the vehicle model."""
    times = np.asarray(times, dtype=float)
    states = np.array(reference.sample(times), dtype=float)
    inputs = np.array(reference.sample_inputs(times), dtype=float)
    held = times <= to_time + 1e-9
    states[:, 3] = np.where(held, 0.0, -states[:, 3])
    inputs[:, 1] = -inputs[:, 1]
    inputs[held] = 0.0
    return states, inputs
