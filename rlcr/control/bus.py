"""Timestamped prediction messages and the bus that carries them (Algorithm 1, lines 10, 15 and 17).

A vehicle publishes its predicted states over the horizon once per control period. The bus holds what was
published during period t and delivers it when the period closes, so that at period t + 1 every vehicle reads
the predictions of period t, whatever order the vehicles were stepped in. Each message carries the period it
was made in; a receiver shifts it to its own period and can see how stale it is (faults are injected later).

Each message also acknowledges, per other vehicle, the newest message of it the sender had read when it
published (`PredictionMessage.heard`, stamped by the closed loop with `acknowledged`). From the
acknowledgements in its own inbox a vehicle knows how long ago the others last heard it (`link_age`); an
acknowledgement can only be older than the truth, never newer, so a vehicle that has lost the bus always
finds out (rlcr.control.mpc_config.LinkConfig says what it then does).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True, eq=False)
class PredictionMessage:
    """Vehicle `sender`'s predicted states z_{0|step}, ..., z_{N|step}, made at period `step` (at `time`)."""

    sender: str
    step: int
    time: float
    states: np.ndarray  # (N + 1, 5): entry k is the state predicted for period step + k
    lag: float = 0.0  # m the sender was off its reference point at period step (the shared clock's input)
    stuck: bool = False  # the sender's stuck test fired and it has not got away since (rlcr.control.jam)
    # the vehicles of higher priority the sender, stuck in a jam, has no room to back off for: they are to
    # yield to it (rlcr.control.jam, JamConfig.min_room)
    cornered: tuple[str, ...] = ()
    # (vehicle, period) per other vehicle: the newest message of it the sender had read when it published
    heard: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        states = np.array(self.states, dtype=float)
        if states.ndim != 2 or states.shape[0] < 2 or states.shape[1] < 3:
            raise ValueError(f"a prediction needs states of shape (N + 1, 5), N >= 1; got {states.shape} "
                             f"from {self.sender!r}")
        states.setflags(write=False)
        object.__setattr__(self, "states", states)

    def heard_step(self, vehicle: str) -> int:
        """The period of the newest message of `vehicle` the sender had read; -1 (the initial messages, which
        everyone has) when it acknowledges none."""
        return max((step for v, step in self.heard if v == vehicle), default=-1)

    def age(self, step: int) -> int:
        """How many periods old the message is at period `step`."""
        if step < self.step:
            raise ValueError(f"message of {self.sender!r} from period {self.step} read at earlier period "
                             f"{step}")
        return step - self.step

    def shifted(self, step: int) -> np.ndarray:
        """The prediction as seen at period `step`: entry k is the state for period step + k, (N + 1, 5).

        States beyond the predicted horizon repeat the last predicted state (Algorithm 1, line 15).
        """
        age = self.age(step)
        n = len(self.states)
        return self.states[np.minimum(np.arange(n) + age, n - 1)]


def acknowledged(message: PredictionMessage, inbox: Mapping[str, PredictionMessage]) -> PredictionMessage:
    """`message` acknowledging the messages of `inbox`, the inbox its sender read this period."""
    heard = tuple(sorted((sender, m.step) for sender, m in inbox.items() if sender != message.sender))
    return replace(message, heard=heard)


def link_age(vehicle: str, inbox: Mapping[str, PredictionMessage], step: int) -> int:
    """Periods since the least recent acknowledgement of `vehicle`'s messages among the others' messages in
    its `inbox` at period `step` (0 without others): 2 on a bus that loses nothing and is never late."""
    return max((step - m.heard_step(vehicle) for m in inbox.values()), default=0)


def has_lost_bus(vehicle: str, inbox: Mapping[str, PredictionMessage], step: int, lost_after: int,
                 transmitting: bool = True) -> bool:
    """Whether `vehicle` has lost the bus at period `step` (rlcr.control.mpc_config.LinkConfig): its radio
    cannot send (`transmitting` False, which a radio knows of itself), or some other vehicle whose messages
    still reach it (its newest at most lost_after // 2 periods old) has acknowledged none of its messages of
    the last `lost_after` periods. A vehicle whose messages stopped coming has fallen silent itself and brakes
    on its own account: waiting for its acknowledgements would stop everyone. (Half of `lost_after`: the
    newest message of one that fell silent acknowledges what it heard a period or a delay before, so it
    stops counting before its acknowledgement grows old.)"""
    if not transmitting:
        return True
    talking = {sender: m for sender, m in inbox.items() if step - m.step <= lost_after // 2}
    return link_age(vehicle, talking, step) > lost_after


@dataclass
class Bus:
    """Delivers each vehicle's latest message to every other vehicle at the close of the period."""

    vehicle_ids: tuple[str, ...]
    _pending: dict[str, PredictionMessage] = field(default_factory=dict)
    _delivered: dict[str, PredictionMessage] = field(default_factory=dict)

    def publish(self, message: PredictionMessage) -> None:
        if message.sender not in self.vehicle_ids:
            raise ValueError(f"unknown sender {message.sender!r}; the bus serves {list(self.vehicle_ids)}")
        if message.sender in self._pending:
            raise ValueError(f"{message.sender!r} already published in this period")
        self._pending[message.sender] = message

    def close_period(self) -> None:
        """Make this period's messages readable (they replace older ones from the same sender)."""
        self._delivered.update(self._pending)
        self._pending = {}

    def can_send(self, sender: str, time: float) -> bool:
        """Whether `sender`'s radio can send at `time` (always, on this bus)."""
        return True

    def inbox(self, receiver: str) -> dict[str, PredictionMessage]:
        """The latest delivered message of every other vehicle, by sender."""
        if receiver not in self.vehicle_ids:
            raise ValueError(f"unknown receiver {receiver!r}; the bus serves {list(self.vehicle_ids)}")
        return {s: m for s, m in self._delivered.items() if s != receiver}
