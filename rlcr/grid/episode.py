"""One episode of the grid world: where the vehicles are, which still drive, the step count and the returns.

The mechanics are the pure functions of `rlcr.grid.world`; this module only keeps their state between steps so
that the PettingZoo env, the single-agent Gymnasium env and the vector adapter share one rollout logic.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rlcr.grid.world import GridTask, Rewards, in_conflict, resolve, step_rewards
from rlcr.scenario import Placement

MAX_STEPS = 500  # the authors' episode cap


@dataclass(frozen=True)
class EpisodeStep:
    """The outcome of one joint step, per vehicle in the task's order."""

    rewards: np.ndarray  # float (n,); 0 for vehicles that were parked before the step
    acted: np.ndarray  # bool (n,): the vehicle was still driving in this step
    reached: np.ndarray  # bool (n,): the vehicle reached its goal in this step (it is parked from now on)
    wall_hit: np.ndarray  # bool (n,): its move ran into a wall and was undone
    collided: np.ndarray  # bool (n,): its move conflicted with another vehicle and was bounced back
    truncated: bool  # this step hit the episode cap; every vehicle still driving is truncated


class GridEpisode:
    """A running episode. Vehicles that reach their goal stop driving but stay parked on it, blocking its
    cells."""

    def __init__(self, task: GridTask, rewards: Rewards = Rewards(), max_steps: int = MAX_STEPS):
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        _check_starts(task)
        self.task = task
        self.rewards = rewards
        self.max_steps = max_steps
        self.placements: list[Placement] = list(task.starts)
        self.driving: list[bool] = [True] * len(task.starts)
        self.t = 0
        self.returns = np.zeros(len(task.starts))
        self.goal_cells = [(*g.front, *g.back) for g in task.goals]  # for frames, built every step

    @property
    def n_vehicles(self) -> int:
        return len(self.placements)

    @property
    def parked(self) -> list[bool]:
        return [not d for d in self.driving]

    @property
    def truncated(self) -> bool:
        return self.t >= self.max_steps

    @property
    def done(self) -> bool:
        """No vehicle drives any more: all reached their goals, or the cap was hit."""
        return self.truncated or not any(self.driving)

    @property
    def success(self) -> bool:
        return not any(self.driving)

    def step(self, actions: Sequence[int]) -> EpisodeStep:
        """Advance all driving vehicles by one action each (the actions of parked vehicles are ignored)."""
        if self.done:
            raise RuntimeError("the episode is over; start a new one")
        if len(actions) != self.n_vehicles:
            raise ValueError(f"expected {self.n_vehicles} actions, got {len(actions)}")
        acted = list(self.driving)
        transition = resolve(self.task.walls, self.placements, actions, acted)
        rewards, reached = step_rewards(self.rewards, transition, actions, self.task.goals, acted)
        self.placements = list(transition.placements)
        self.driving = [d and not r for d, r in zip(acted, reached)]
        self.t += 1
        self.returns += rewards
        return EpisodeStep(rewards, np.array(acted), reached, np.array(transition.wall_hit),
                           np.array(transition.collided), self.truncated)


def _check_starts(task: GridTask) -> None:
    """The world's invariants must hold at the start, or resolve() cannot keep them (samplers skip
    validation)."""
    nx, ny = task.walls.shape
    for vid, p in zip(task.vehicle_ids, task.starts):
        if any(not (0 <= x < nx and 0 <= y < ny) or task.walls[x, y] for x, y in p.cells):
            raise ValueError(f"vehicle {vid!r}: start {p.front}/{p.back} is on a wall or off the grid")
    for i in range(len(task.starts)):
        for j in range(i + 1, len(task.starts)):
            if in_conflict(task.starts[i], task.starts[j]):
                raise ValueError(f"vehicles {task.vehicle_ids[i]!r} and {task.vehicle_ids[j]!r} start in "
                                 f"conflict (a shared cell or a diagonal crossing)")


@dataclass(frozen=True)
class GridFrames:
    """A snapshot of B worlds with V vehicle slots each (slots beyond a world's vehicle count are empty)."""

    walls: np.ndarray  # bool (nx, ny), indexed [x, y], shared by all worlds
    cells: np.ndarray  # int (B, V, 4): front x, front y, back x, back y
    goals: np.ndarray  # int (B, V, 4): goal front x, y, goal back x, y
    present: np.ndarray  # bool (B, V): the slot holds a vehicle
    parked: np.ndarray  # bool (B, V): the vehicle reached its goal (it no longer drives but still blocks)

    @classmethod
    def from_episodes(cls, walls: np.ndarray, episodes: Sequence[GridEpisode], n_slots: int) -> GridFrames:
        # One flat Python list per field, converted once: far cheaper than many small numpy writes.
        cells, goals, present, parked = [], [], [], []
        for ep in episodes:
            n = ep.n_vehicles
            if n > n_slots:
                raise ValueError(f"an episode has {n} vehicles, more than the {n_slots} slots of the frames")
            pad = n_slots - n
            cells += [(*p.front, *p.back) for p in ep.placements] + [(0, 0, 0, 0)] * pad
            goals += ep.goal_cells + [(0, 0, 0, 0)] * pad
            present += [True] * n + [False] * pad
            parked += [not d for d in ep.driving] + [False] * pad
        shape = (len(episodes), n_slots)
        return cls(walls, np.array(cells, dtype=np.int64).reshape(*shape, 4),
                   np.array(goals, dtype=np.int64).reshape(*shape, 4), np.array(present).reshape(shape),
                   np.array(parked, dtype=bool).reshape(shape))

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, columns) = (ny, nx) of the pictures."""
        return self.walls.shape[1], self.walls.shape[0]

    def flat_index(self, xy: np.ndarray) -> np.ndarray:
        """Index into a flattened (ny, nx) picture of the cells xy[..., 0:2] (image orientation)."""
        h, w = self.grid_shape
        return (h - 1 - xy[..., 1]) * w + xy[..., 0]

    @property
    def wall_picture(self) -> np.ndarray:
        """The walls as a (ny, nx) picture."""
        return self.walls.T[::-1]
