"""Where training episodes come from: the paper scenario and its sub-scenarios, random scenarios with a
curriculum on the vehicle count, starts a random walk away from the goals, and the scenarios of the
demonstrations and DAgger.

Random training scenarios use seeds below TRAIN_SEED_BOUND only, so no held-out evaluation scenario is seen.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from rlcr.grid.world import N_ACTIONS, apply_action, in_conflict
from rlcr.rl.config import TRAIN_SEED_BOUND, DQNConfig
from rlcr.scenario import Placement, Scenario, load_scenario, random_scenario, task_from_placements


def paper_subsets() -> dict[int, list[Scenario]]:
    """Every non-empty sub-scenario of paper-4v, by vehicle count (paper-3v and paper-2v are among them)."""
    full = load_scenario("paper-4v")
    out: dict[int, list[Scenario]] = {}
    for k in range(1, len(full.vehicles) + 1):
        out[k] = [full.subset(ids, name=f"paper-{'-'.join(ids)}")
                  for ids in itertools.combinations(full.vehicle_ids, k)]
    return out


def with_random_starts(scenario: Scenario, rng: np.random.Generator, max_walk: int) -> Scenario:
    """The scenario's goals with starts a random walk of 1..max_walk grid moves away from them.

    Near-goal starts let the learner find the goal reward early, and the walk lengths spread the starts
    over the lot; the walks stay off walls and never conflict with the starts of earlier vehicles. For grid
    training only: the metric start poses follow the cells but are not checked for clearance.
    """
    walls = scenario.lot.walls
    nx, ny = walls.shape
    placed: list[Placement] = []

    def free(q: Placement) -> bool:
        return (all(0 <= c[0] < nx and 0 <= c[1] < ny and not walls[c] for c in q.cells)
                and not any(in_conflict(q, other) for other in placed))

    tasks = []
    for v in scenario.vehicles:
        p = v.grid_goal
        for _ in range(int(rng.integers(1, max_walk + 1))):
            moves = [q for q in (apply_action(p, a) for a in range(1, N_ACTIONS)) if free(q)]
            if not moves:
                break
            p = moves[int(rng.integers(len(moves)))]
        if p == v.grid_goal or not free(p):
            return scenario  # no free start near this goal: keep the scenario's own starts
        placed.append(p)
        tasks.append(task_from_placements(v.id, scenario.lot, p, v.grid_goal))
    return replace(scenario, name=f"{scenario.name}-walk-starts", vehicles=tuple(tasks))


def scenario_at(scenario: Scenario, placements: Sequence[Placement]) -> Scenario:
    """`scenario` with every vehicle started on `placements` (one per vehicle; a vehicle on its goal is
    parked). For grid training only: the metric start poses follow the cells but are not checked for
    clearance."""
    tasks = tuple(task_from_placements(v.id, scenario.lot, p, v.grid_goal)
                  for v, p in zip(scenario.vehicles, placements))
    return replace(scenario, name=f"{scenario.name}-state", vehicles=tasks)


class ScenarioSampler:
    """Draws the scenario of each new training episode, as `config.scenarios` says, from the vector env's
    seeded generator (so runs are reproducible). `progress` (0..1, the fraction of the training budget used)
    drives the curriculum of random scenarios.
    """

    def __init__(self, config: DQNConfig):
        self.config = config
        self.progress = 0.0
        self._paper = paper_subsets()
        self._full = self._paper[4][0]

    def max_vehicles(self) -> int:
        c = self.config
        if c.curriculum_fraction <= 0:
            return c.random_max_vehicles
        grown = 1 + math.floor(self.progress / c.curriculum_fraction * c.random_max_vehicles)
        return int(min(c.random_max_vehicles, grown))

    def _paper_mix(self, rng: np.random.Generator) -> Scenario:
        w = np.array(self.config.paper_mix_weights)
        k = int(rng.choice(4, p=w / w.sum())) + 1
        options = self._paper[k]
        scenario = options[int(rng.integers(len(options)))]
        if rng.random() < self.config.random_start_fraction:
            return with_random_starts(scenario, rng, self.config.start_walk_max)
        return scenario

    def __call__(self, rng: np.random.Generator) -> Scenario:
        source = self.config.scenarios
        if source == "paper-4v":
            return self._full
        if source == "paper-mix" or rng.random() < self.config.random_paper_fraction:
            return self._paper_mix(rng)
        n = int(rng.integers(1, self.max_vehicles() + 1))
        scenario = random_scenario(n, int(rng.integers(TRAIN_SEED_BOUND)))
        if rng.random() < self.config.random_start_fraction:
            return with_random_starts(scenario, rng, self.config.start_walk_max)
        return scenario


def demonstration_scenario(config: DQNConfig, rng: np.random.Generator) -> Scenario:
    """A random training scenario as the demonstrations draw them: 1 to random_max_vehicles vehicles
    (uniform), a seed below TRAIN_SEED_BOUND, and with probability random_start_fraction starts a random walk
    from the goals."""
    scenario = random_scenario(int(rng.integers(1, config.random_max_vehicles + 1)),
                               int(rng.integers(TRAIN_SEED_BOUND)))
    if rng.random() < config.random_start_fraction:
        scenario = with_random_starts(scenario, rng, config.start_walk_max)
    return scenario
