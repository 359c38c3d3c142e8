"""Experience replay: the ring buffer of vehicle transitions, its batches, and the n-step collector that
feeds it.

A transition is (obs, action, return, next_obs, discount): the scaled n-step return and the discount
gamma^m of the bootstrap from next_obs (0 where the vehicle reached its goal). Demonstrations are stored in
the same form, in buffers of their own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch


@dataclass(frozen=True)
class Batch:
    """A sample of transitions as tensors, one row each."""

    obs: torch.Tensor  # uint8 (B, C, H, W)
    actions: torch.Tensor  # int64 (B,)
    returns: torch.Tensor  # float32 (B,): scaled n-step return r_0 + gamma r_1 + ... + gamma^(m-1) r_(m-1)
    next_obs: torch.Tensor  # uint8 (B, C, H, W): the true observation m steps later, also at episode ends
    discount: torch.Tensor  # float32 (B,): gamma^m, or 0 where the vehicle reached its goal (no bootstrap)


def concat_batches(first: Batch, second: Batch) -> Batch:
    """The rows of `first`, then those of `second`."""
    return Batch(*(torch.cat([getattr(first, f.name), getattr(second, f.name)]) for f in fields(Batch)))


class ReplayBuffer:
    """A ring buffer of vehicle transitions; observations are stored as uint8 to keep it small."""

    def __init__(self, capacity: int, obs_shape: Sequence[int]):
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.returns = np.zeros(capacity, dtype=np.float32)
        self.discount = np.zeros(capacity, dtype=np.float32)
        self.size = 0
        self.cursor = 0

    def add(self, obs: np.ndarray, actions: np.ndarray, returns: np.ndarray, next_obs: np.ndarray,
            discount: np.ndarray) -> None:
        """Append a batch of transitions (first axis), overwriting the oldest once full."""
        n = len(actions)
        idx = (self.cursor + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.returns[idx] = returns
        self.discount[idx] = discount
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def extend(self, transitions: Sequence[tuple]) -> None:
        """Append (obs, action, return, next_obs, discount) tuples, as NStepCollector.add gives them."""
        if transitions:
            o, a, ret, nxt, disc = zip(*transitions)
            self.add(np.stack(o).astype(np.uint8), np.array(a), np.array(ret), np.stack(nxt).astype(np.uint8),
                     np.array(disc))

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(torch.from_numpy(self.obs[idx]), torch.from_numpy(self.actions[idx]),
                     torch.from_numpy(self.returns[idx]), torch.from_numpy(self.next_obs[idx]),
                     torch.from_numpy(self.discount[idx]))


def mixed_batch(buffer: ReplayBuffer, demos: ReplayBuffer | None, n_demos: int, batch_size: int,
                rng: np.random.Generator) -> Batch:
    """`batch_size` rows: `n_demos` from the demonstrations `demos` first, then the rest from `buffer` (which
    is sampled first)."""
    batch = buffer.sample(batch_size - n_demos, rng)
    if n_demos:
        batch = concat_batches(demos.sample(n_demos, rng), batch)
    return batch


def transitions_buffer(parts: Sequence[tuple[np.ndarray, ...]]) -> ReplayBuffer:
    """A buffer holding exactly the transitions of `parts`, each (obs, actions, returns, next_obs,
    discount)."""
    o, a, r, nxt, d = (np.concatenate(column) for column in zip(*parts))
    buffer = ReplayBuffer(len(a), o.shape[1:])
    buffer.add(o, a, r, nxt, d)
    return buffer


def buffer_contents(buffer: ReplayBuffer) -> tuple[np.ndarray, ...]:
    """The stored transitions of `buffer` as (obs, actions, returns, next_obs, discount), in slot order
    (the order they were added in until the ring wraps)."""
    n = buffer.size
    return buffer.obs[:n], buffer.actions[:n], buffer.returns[:n], buffer.next_obs[:n], buffer.discount[:n]


class NStepCollector:
    """Turns every slot's stream of one-step transitions into n-step transitions (n = 1: plain DQN).

    A slot's pending steps are emitted once n of them are in, and all at once when its vehicle's episode ends
    (goal reached: no bootstrap; episode cap: bootstrap from the true last observation).
    """

    def __init__(self, n_slots: int, n: int, gamma: float):
        self.n = n
        self.gamma = gamma
        self.pending: list[list[tuple[np.ndarray, int, float]]] = [[] for _ in range(n_slots)]

    def _emit(self, items, next_obs: np.ndarray, reached: bool, out: list) -> None:
        ret = 0.0
        for k, (_, _, r) in enumerate(items):
            ret += self.gamma ** k * r
        obs, action, _ = items[0]
        out.append((obs, action, ret, next_obs, 0.0 if reached else self.gamma ** len(items)))

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray,
            active: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> list:
        """The transitions that are complete after this step, as (obs, action, return, next_obs, discount)."""
        out: list = []
        for s in np.flatnonzero(active):
            queue = self.pending[s]
            queue.append((obs[s], int(actions[s]), float(rewards[s])))
            if terminated[s] or truncated[s]:
                while queue:
                    self._emit(queue, next_obs[s], bool(terminated[s]), out)
                    queue.pop(0)
            elif len(queue) == self.n:
                self._emit(queue, next_obs[s], False, out)
                queue.pop(0)
        return out
