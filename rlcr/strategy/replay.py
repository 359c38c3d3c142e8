"""Replay a strategy through the grid world's `resolve`: its joint actions, and a check that nothing bounces.

A strategy is only placements; the action of a vehicle at a step is the one grid action that links two
consecutive placements. Replaying those actions for all vehicles at once must reproduce every placement with
no wall hit and no bounce-back, whatever source the strategy came from.

`body_conflicts` checks a strategy against the stricter metric rule of `SearchConfig.body_gap`: where the
nominal bodies of two vehicles come too close at a step or across one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlcr.core.cells import PlacementAnchor, placement_pose
from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.grid.world import N_ACTIONS, STOP, GridTask, apply_action, resolve
from rlcr.scenario import Placement, Scenario
from rlcr.strategy.core import Strategy, StrategyError


def action_between(before: Placement, after: Placement) -> int | None:
    """The grid action that takes a vehicle from `before` to `after` in a free grid, or None if there is
    none."""
    for action in range(N_ACTIONS):
        if apply_action(before, action) == after:
            return action
    return None


def joint_actions(scenario: Scenario, strategy: Strategy) -> tuple[tuple[int, ...], ...]:
    """Per joint step, every vehicle's action in scenario order (Stop once its strategy has ended)."""
    strategy.check_against(scenario)
    steps = []
    for t in range(strategy.makespan):
        row = []
        for vid in scenario.vehicle_ids:
            cells = strategy.of(vid).placements
            if t + 1 >= len(cells):
                row.append(STOP)
                continue
            action = action_between(cells[t], cells[t + 1])
            if action is None:
                raise StrategyError(f"vehicle {vid!r} step {t}: {cells[t]} -> {cells[t + 1]} is not one grid "
                                    "action")
            row.append(action)
        steps.append(tuple(row))
    return tuple(steps)


def replay_strategy(scenario: Scenario, strategy: Strategy) -> None:
    """Raise StrategyError unless replaying `strategy` through `resolve` reproduces it without any bounce.

    Also checks the grid world's exit rule: a vehicle leaves at its first arrival on its goal, so a strategy
    that passes over its goal before its end cannot come out of the grid world.
    """
    task = GridTask.from_scenario(scenario)
    actions = joint_actions(scenario, strategy)
    ids = scenario.vehicle_ids
    cells = [strategy.of(vid).placements for vid in ids]
    for i, vid in enumerate(ids):
        early = [t for t, p in enumerate(cells[i][:-1]) if p == task.goals[i]]
        if early:
            raise StrategyError(f"vehicle {vid!r} is on its goal at step {early[0]}, before its strategy "
                                "ends")
    placements = list(task.starts)
    for t, step_actions in enumerate(actions):
        moving = [t < len(c) - 1 for c in cells]
        transition = resolve(task.walls, placements, step_actions, moving)
        for i, vid in enumerate(ids):
            expected = cells[i][min(t + 1, len(cells[i]) - 1)]
            if transition.wall_hit[i]:
                raise StrategyError(f"vehicle {vid!r} step {t}: action {step_actions[i]} runs into a wall")
            if transition.collided[i]:
                raise StrategyError(f"vehicle {vid!r} step {t}: action {step_actions[i]} is bounced back by "
                                    "a conflict")
            if transition.placements[i] != expected:
                raise StrategyError(f"vehicle {vid!r} step {t}: grid world gives {transition.placements[i]}, "
                                    f"strategy says {expected}")
        placements = list(transition.placements)


@dataclass(frozen=True)
class BodyConflict:
    """Two vehicles' nominal bodies closer than the gap: at joint step `step` (`across` False), or one at
    `step` against the other at `step + 1` (`across` True)."""

    step: int
    vehicles: tuple[str, str]
    across: bool
    distance: float


def body_conflicts(scenario: Scenario, strategy: Strategy, gap: float) -> tuple[BodyConflict, ...]:
    """Every pair of vehicles whose nominal bodies come closer than `gap` metres, at a joint step or across
    one (a vehicle that has ended its strategy stays on its goal). A nominal body has its axles centred
    between its cells' centres (`PlacementAnchor.CENTRED`), as the search's body gap and the references'
    guess have them."""
    strategy.check_against(scenario)
    ids, spec, grid = scenario.vehicle_ids, scenario.vehicle, scenario.lot.grid
    horizon = strategy.makespan + 1
    corners = []  # per vehicle, (horizon, 4, 2)
    for vid in ids:
        cells = strategy.of(vid).placements
        padded = [cells[min(t, len(cells) - 1)] for t in range(horizon)]
        poses = [placement_pose(p, grid, PlacementAnchor.CENTRED, spec.wheelbase) for p in padded]
        corners.append(body_corners(np.array(poses), spec))
    found = []
    for t in range(horizon):
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                if i == j:
                    continue
                pairs = [(t, False)] if i < j else []
                if t + 1 < horizon:
                    pairs.append((t + 1, True))
                for u, across in pairs:
                    distance = polygon_distance(corners[i][t], corners[j][u])
                    if distance < gap:
                        found.append(BodyConflict(t, (a, b), across, distance))
    return tuple(found)
