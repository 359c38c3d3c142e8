"""Property test: about 1e5 agent-steps of random actions on random scenarios never break the world's
invariants.

After every step: no two vehicles share a cell, no vehicle is on a wall or off the grid, no two diagonal
vehicles cross, every vehicle is a valid placement, and each vehicle either kept its cells or made exactly the
move its action asks for (parked vehicles never move). The checks below are written independently of
`world.py`.
"""

from functools import cache

import numpy as np
import pytest

from rlcr.grid.episode import GridEpisode
from rlcr.grid.world import GridTask, apply_action
from rlcr.scenario import Placement, paper_lot, random_scenario

WALLS = paper_lot().walls
FREE = [(int(x), int(y)) for x, y in zip(*np.nonzero(~WALLS))]
DIRECTIONS = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if (dx, dy) != (0, 0)]
TARGET_AGENT_STEPS = 100_000


def crossing(p: Placement, q: Placement) -> bool:
    """p is diagonal and q holds both cells on p's other diagonal."""
    (fx, fy), (bx, by) = p.front, p.back
    return fx != bx and fy != by and {(fx, by), (bx, fy)} == set(q.cells)


def check_invariants(placements, before, actions, driving_before):
    nx, ny = WALLS.shape
    cells = [c for p in placements for c in p.cells]
    assert len(set(cells)) == len(cells), f"two vehicles share a cell: {placements}"
    for c in cells:
        assert 0 <= c[0] < nx and 0 <= c[1] < ny and not WALLS[c], f"vehicle on a wall or off the grid: {c}"
    for i, p in enumerate(placements):
        assert max(abs(p.front[0] - p.back[0]), abs(p.front[1] - p.back[1])) == 1, p
        for j, q in enumerate(placements):
            assert i == j or not crossing(p, q), f"diagonal crossing: {p} {q}"
        allowed = {before[i]} | ({apply_action(before[i], actions[i])} if driving_before[i] else set())
        assert p in allowed, f"vehicle {i} jumped from {before[i]} to {p} with action {actions[i]}"


def random_placements(rng: np.random.Generator, n: int, taken: set) -> list[Placement] | None:
    """n placements, diagonal ones included, on free cells not in `taken`, with no diagonal crossing."""
    chosen = []
    for _ in range(200):
        back = FREE[rng.integers(len(FREE))]
        dx, dy = DIRECTIONS[rng.integers(len(DIRECTIONS))]
        front = (back[0] + dx, back[1] + dy)
        p = Placement(front, back)
        if front not in FREE or {front, back} & taken:
            continue
        if any(crossing(p, q) or crossing(q, p) for q in chosen):
            continue
        chosen.append(p)
        taken |= {front, back}
        if len(chosen) == n:
            return chosen
    return None


@cache
def generated_task(n_vehicles: int, seed: int) -> GridTask:
    return GridTask.from_scenario(random_scenario(n_vehicles, seed))


def random_task(rng: np.random.Generator) -> GridTask:
    if rng.random() < 0.5:  # from the scenario generator (axis-aligned placements, 1 to 4 vehicles)
        return generated_task(int(rng.integers(1, 5)), int(rng.integers(0, 10)))
    while True:
        n = int(rng.integers(1, 7))
        starts = random_placements(rng, n, set())
        goals = random_placements(rng, n, set())
        if starts and goals and all(s != g for s, g in zip(starts, goals)):
            return GridTask(WALLS, tuple(f"v{k}" for k in range(n)), tuple(starts), tuple(goals))


@pytest.mark.slow
def test_invariants_hold_over_random_rollouts():
    rng = np.random.default_rng(20240611)
    agent_steps = episodes = reached = collisions = 0
    while agent_steps < TARGET_AGENT_STEPS:
        task = random_task(rng)
        # Short caps give many different starts; actions biased to driving so that cars meet often.
        episode = GridEpisode(task, max_steps=int(rng.integers(20, 200)))
        check_invariants(episode.placements, episode.placements, [0] * episode.n_vehicles, episode.driving)
        while not episode.done:
            actions = rng.choice(7, size=episode.n_vehicles,
                                 p=[0.04, 0.16, 0.2, 0.16, 0.16, 0.12, 0.16]).tolist()
            before, driving = list(episode.placements), list(episode.driving)
            result = episode.step(actions)
            check_invariants(episode.placements, before, actions, driving)
            agent_steps += int(result.acted.sum())
            reached += int(result.reached.sum())
            collisions += int(result.collided.sum())
        episodes += 1
    # the rollouts did exercise the interesting cases
    assert collisions > 1000 and reached > 10 and episodes > 100
