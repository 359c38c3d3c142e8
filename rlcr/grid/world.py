"""The discrete parking-lot world of the paper (section III), as pure functions.

Vehicles occupy two cells (front, back). Seven actions move them; a move into a wall is undone, and moves that
make two vehicles share a cell or cross diagonally are bounced back until no conflict is left. The resolution
is simultaneous and order-free: every vehicle sees the same outcome whatever the order of the vehicles, so
every vehicle's own copy of the world rolls out identically. After a step no two vehicles ever share a cell
(the authors' code can break this: a car undone for a wall hit may be reversed a second time, reversed cars
are not checked again, and a stopped car is never checked).

Vehicles that reached their goal leave the episode but stay parked on their goal cells, as they do in the
continuous world, and keep blocking those cells.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rlcr.core.cells import ACTION_NAMES, N_ACTIONS, STOP, Cell, Placement, apply_action, heading_index
from rlcr.scenario import Scenario

# The move rules live with the cells in rlcr.core.cells (random scenarios need them too); the grid world is
# where users look for them.
__all__ = ["ACTION_NAMES", "N_ACTIONS", "STOP", "GridTask", "Rewards", "Transition", "apply_action", "centre",
           "goal_distance", "heading_index", "in_conflict", "resolve", "step_rewards"]


@dataclass(frozen=True)
class Rewards:
    """The reward terms of the paper's design, with the values of the authors' code: per vehicle and step,
    `step`, plus `stop` for the Stop action, `collision` for a wall hit or a collision, `goal` on reaching the
    goal (front and back on the goal cells), minus the distance term."""

    step: float = -1.0
    stop: float = -10.0
    collision: float = -1000.0
    goal: float = 10000.0
    distance_weight: float = 1.0
    """Times the Euclidean grid distance from the car's centre to its goal's centre."""




def _off_diagonal(p: Placement) -> tuple[Cell, Cell] | None:
    (fx, fy), (bx, by) = p.front, p.back
    if fx == bx or fy == by:
        return None
    return (fx, by), (bx, fy)


def in_conflict(p: Placement, q: Placement) -> bool:
    """Two vehicles collide: they share a cell, or one diagonal car's off-diagonal cells are both the
    other's."""
    if p.front in q.cells or p.back in q.cells:
        return True
    for a, b in ((p, q), (q, p)):
        off = _off_diagonal(a)
        if off is not None and off[0] in b.cells and off[1] in b.cells:
            return True
    return False


@dataclass(frozen=True)
class Transition:
    """The outcome of one joint step, per vehicle in the order given."""

    placements: tuple[Placement, ...]
    wall_hit: tuple[bool, ...]
    collided: tuple[bool, ...]


def resolve(walls: np.ndarray, placements: Sequence[Placement], actions: Sequence[int],
            moving: Sequence[bool]) -> Transition:
    """One simultaneous step of all vehicles; vehicles with moving[i] False (parked at goal) hold still.

    Wall hits are undone first; then, as long as any two vehicles conflict, every moving vehicle of every
    conflicting pair is bounced back to its previous cells. The previous placements are conflict-free, so
    this ends, and no two vehicles share a cell afterwards.
    """
    n = len(placements)
    nx, ny = walls.shape
    proposed = list(placements)
    wall_hit = [False] * n
    for i in range(n):
        if not moving[i] or actions[i] == STOP:
            continue
        p = apply_action(placements[i], int(actions[i]))
        if any(not (0 <= c[0] < nx and 0 <= c[1] < ny) or walls[c] for c in p.cells):
            wall_hit[i] = True
        else:
            proposed[i] = p
    collided = [False] * n
    while True:
        bounce = set()
        for i in range(n):
            for j in range(i + 1, n):
                if in_conflict(proposed[i], proposed[j]):
                    bounce.update(k for k in (i, j) if proposed[k] != placements[k])
        if not bounce:
            break
        for k in bounce:
            proposed[k] = placements[k]
            collided[k] = True
    return Transition(tuple(proposed), tuple(wall_hit), tuple(collided))


@dataclass(frozen=True)
class GridTask:
    """What the grid world needs of a scenario: walls, vehicle ids, starts and goals."""

    walls: np.ndarray
    vehicle_ids: tuple[str, ...]
    starts: tuple[Placement, ...]
    goals: tuple[Placement, ...]

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> GridTask:
        return cls(scenario.lot.walls, scenario.vehicle_ids, tuple(v.grid_start for v in scenario.vehicles),
                   tuple(v.grid_goal for v in scenario.vehicles))


def centre(p: Placement) -> tuple[float, float]:
    return ((p.front[0] + p.back[0]) / 2, (p.front[1] + p.back[1]) / 2)


def goal_distance(p: Placement, goal: Placement) -> float:
    (x, y), (gx, gy) = centre(p), centre(goal)
    return math.hypot(x - gx, y - gy)


def step_rewards(rewards: Rewards, transition: Transition, actions: Sequence[int], goals: Sequence[Placement],
                 moving: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """(reward, reached) per vehicle for one step; vehicles not moving get 0 and reached False."""
    n = len(goals)
    r = np.zeros(n)
    reached = np.zeros(n, dtype=bool)
    for i in range(n):
        if not moving[i]:
            continue
        p = transition.placements[i]
        reached[i] = p == goals[i]
        r[i] = (rewards.step
                + (rewards.stop if actions[i] == STOP else 0.0)
                + (rewards.collision if transition.wall_hit[i] or transition.collided[i] else 0.0)
                + (rewards.goal if reached[i] else 0.0)
                - rewards.distance_weight * goal_distance(p, goals[i]))
    return r, reached
