"""Exact joint-space search for a strategy: minimum makespan first, then minimum total of steps.

The second strategy source next to the learned policy: it needs no training, measures the policy's optimality
gap, and is the fallback when a policy fails on a new scenario.

Why searching conflict-free joint moves is exact for the grid world of `rlcr.grid.world`: any outcome of
`resolve` (wall hits undone, conflicting movers bounced back) equals the outcome of the joint move in which
the undone and bounced vehicles chose Stop, and that outcome is conflict-free. Conversely, a joint move whose
new placements hit no wall and are pairwise not `in_conflict` is exactly what `resolve` returns for it. So the
reachable joint states and their step counts are the same in both views.

Method: A* with operator decomposition (Standley 2010). A joint step is built one vehicle at a time, in
scenario order; vehicles parked on their goal take no part. The cost is the pair (makespan, sum of per-vehicle
lengths L), compared lexicographically; a step costs (1, 0) once plus (0, 1) for every vehicle still on its
way. The heuristic is the pair (max, sum) of per-vehicle shortest distances to goal over placements with
walls only (reverse BFS), adjusted inside a partly built step; it is consistent componentwise, hence
lexicographically, so the first goal state popped is optimal. Ties break on the smaller remaining sum, then
on insertion order: the same scenario always gives the same strategy.

When the node budget runs out first (some four-vehicle scenarios need more than millions of expansions), the
same search runs again with the heuristic's makespan and sum weighted by `SearchConfig.fallback_weight` = w
(weighted A*): the first goal popped then has a makespan at most w times the optimum, because some node on
an optimal path is always open with an f at most w times the optimal makespan. It is found in a small part
of the nodes, and the result says it is not the optimum (`SearchResult.weight`).

Bodies, not cells (`SearchConfig.body_gap`): the grid's collision rule lets two cars hold neighbouring cells
whose metric bodies overlap (a diagonal car sweeps the corners of the cells beside it: 736 of the 20,304
grid-compatible placement pairs of the paper's lot overlap by up to 0.33 m), and lets a car enter a cell in
the very step another leaves it. A closed loop that drives such a strategy has to resolve the overlap itself,
and two MPCs that each take the other's plan as fixed can block each other for good. With `body_gap` set, a
joint step is allowed only if the nominal bodies (both axles on the line between the cell centres,
`rlcr.core.cells.PlacementAnchor.CENTRED`, as the references' guess has them) of any two vehicles keep that
gap before, after and across the step (new placement of one against old of the other), so each vehicle's
reference can be driven without meeting another's. The result is then optimal under that stricter rule,
no longer under the grid's.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from dataclasses import dataclass

import numpy as np

from rlcr.core.cells import PlacementAnchor, placement_pose
from rlcr.core.config import ConfigError
from rlcr.core.geometry import body_corners, polygon_distances
from rlcr.grid.world import N_ACTIONS, apply_action, in_conflict
from rlcr.scenario import GridLayout, Placement, Scenario, VehicleSpec
from rlcr.strategy.core import Strategy, StrategyError, VehicleStrategy

UNREACHABLE = 1 << 30


@dataclass(frozen=True)
class SearchConfig:
    """The exact joint search's bounds and collision rule (see the module docstring)."""

    max_steps: int = 60
    """Bound on the makespan (joint grid steps); states that cannot finish within it are pruned. The paper's
    scenarios take 5-7 steps; 60 is also the grid world's episode cap in training."""
    max_expansions: int = 3_000_000
    """Node budget: A* nodes (full or partly built joint steps) expanded before giving up, a bound on the
    search's time and memory; the paper's scenarios need a few hundred."""
    fallback_weight: float | None = 2.0
    """When the node budget runs out before the exact search ends: search again, with the same budget, by
    weighted A* (heuristic times this weight, > 1), whose strategy's makespan is at most this many times the
    optimum; the run is labelled as such. None: give up (StrategyError), as the exact search alone does."""
    body_gap: float | None = None
    """None: the grid's own collision rule (what the policy is trained on; the optimality baseline). A
    distance in metres: also keep the vehicles' nominal bodies this far apart before, after and across every
    step (see the module docstring); in the paper's lot any value in (0, 0.59) gives the same rule."""

    def __post_init__(self) -> None:
        if self.max_steps < 1 or self.max_expansions < 1:
            raise ConfigError("SearchConfig: max_steps and max_expansions must be >= 1, got "
                              f"{self.max_steps} and {self.max_expansions}")
        weight = self.fallback_weight
        if weight is not None and (isinstance(weight, bool) or not isinstance(weight, int | float)
                                   or not 1 < weight < float("inf")):
            raise ConfigError(f"SearchConfig: fallback_weight must be None or a finite number > 1, got "
                              f"{weight!r}")
        if self.body_gap is not None and not (0 <= self.body_gap < float("inf")):
            raise ConfigError("SearchConfig: body_gap must be None or a finite distance >= 0, got "
                              f"{self.body_gap}")


EXACT_SEARCH = "exact joint search"
"""The label of a strategy from the exact search (SearchResult.label)."""
WEIGHTED_SEARCH = "weighted joint search"
"""How the label of a strategy from the weighted fallback begins (SearchResult.label)."""


@dataclass(frozen=True)
class SearchResult:
    strategy: Strategy
    expanded: int
    """A* nodes expanded (including partly built joint steps)."""
    generated: int
    """A* nodes pushed on the open list."""
    weight: float = 1.0
    """1: the exact search's optimal strategy; above 1: the weighted fallback's, its makespan at most this
    many times the optimum (SearchConfig.fallback_weight); `expanded` and `generated` then count both
    searches' nodes."""

    @property
    def label(self) -> str:
        """How the strategy was found, for a run's report."""
        if self.weight == 1.0:
            return EXACT_SEARCH
        return (f"{WEIGHTED_SEARCH} (w {self.weight:g}, makespan at most {self.weight:g} x optimal: the "
                f"exact search used up its budget)")


@dataclass(frozen=True, eq=False)
class PlacementGraph:
    """Every placement on free cells, numbered, with its single-vehicle moves and pairwise conflicts."""

    placements: tuple[Placement, ...]
    index: dict[Placement, int]
    successors: tuple[tuple[int, ...], ...]
    """successors[p][a]: placement index after action a from placement p, or -1 if it hits a wall."""
    conflicts: tuple[tuple[bool, ...], ...]
    """conflicts[p][q]: two vehicles on placements p and q are in conflict."""

    @classmethod
    def from_walls(cls, walls: np.ndarray) -> PlacementGraph:
        free = {(int(i), int(j)) for i, j in zip(*np.nonzero(~walls))}
        placements = tuple(
            Placement(front, back)
            for back in sorted(free)
            for front in sorted(free)
            if front != back and max(abs(front[0] - back[0]), abs(front[1] - back[1])) == 1
        )
        index = {p: k for k, p in enumerate(placements)}
        successors = tuple(
            tuple(index.get(apply_action(p, a), -1) for a in range(N_ACTIONS)) for p in placements
        )
        conflicts = tuple(tuple(in_conflict(p, q) for q in placements) for p in placements)
        return cls(placements, index, successors, conflicts)

    def body_conflicts(self, grid: GridLayout, spec: VehicleSpec, gap: float) -> tuple[tuple[bool, ...], ...]:
        """body_conflicts[p][q]: the nominal bodies of placements p and q are closer than `gap` metres."""
        poses = np.array([placement_pose(p, grid, PlacementAnchor.CENTRED, spec.wheelbase)
                          for p in self.placements])
        corners = body_corners(poses, spec)
        n = len(corners)
        rows = np.repeat(np.arange(n), n)
        distances = polygon_distances(corners[rows], corners[np.tile(np.arange(n), n)]).reshape(n, n)
        too_close = distances < gap
        np.fill_diagonal(too_close, False)  # a vehicle against itself: not a pair
        return tuple(tuple(bool(c) for c in row) for row in too_close)

    def distances_to(self, goal: int) -> tuple[int, ...]:
        """Fewest moves from every placement to `goal` alone in the lot (walls only); UNREACHABLE if none."""
        predecessors: list[list[int]] = [[] for _ in self.placements]
        for p, row in enumerate(self.successors):
            for q in row:
                if q >= 0 and q != p:
                    predecessors[q].append(p)
        dist = [UNREACHABLE] * len(self.placements)
        dist[goal] = 0
        queue = deque([goal])
        while queue:
            q = queue.popleft()
            for p in predecessors[q]:
                if dist[p] == UNREACHABLE:
                    dist[p] = dist[q] + 1
                    queue.append(p)
        return tuple(dist)


def _placement_index(graph: PlacementGraph, placement: Placement, what: str) -> int:
    try:
        return graph.index[placement]
    except KeyError:
        raise StrategyError(f"{what} {placement} is not two adjacent free cells of the grid") from None


def search_strategy(scenario: Scenario, config: SearchConfig = SearchConfig()) -> SearchResult:
    """A minimum-makespan, then minimum-total conflict-free strategy for all vehicles of `scenario`; when
    the node budget runs out first, the weighted fallback's (`SearchConfig.fallback_weight`; the result's
    `weight` says which).

    Raises StrategyError when no strategy exists within `config.max_steps` steps, or when the budget runs
    out (of both searches, with the fallback); the message names the vehicles and the budget.
    """
    ids = scenario.vehicle_ids
    n = len(ids)
    graph = PlacementGraph.from_walls(scenario.lot.walls)
    starts = tuple(_placement_index(graph, v.grid_start, f"vehicle {v.id!r} grid_start")
                   for v in scenario.vehicles)
    goals = tuple(_placement_index(graph, v.grid_goal, f"vehicle {v.id!r} grid_goal")
                  for v in scenario.vehicles)
    conflicts = graph.conflicts
    if config.body_gap is not None:
        bodies = graph.body_conflicts(scenario.lot.grid, scenario.vehicle, config.body_gap)
        conflicts = tuple(tuple(c or b for c, b in zip(cr, br)) for cr, br in zip(conflicts, bodies))
    rule = "" if config.body_gap is None else f" (cells shared or bodies closer than {config.body_gap} m)"
    for (a, b) in itertools.combinations(range(n), 2):
        if conflicts[starts[a]][starts[b]]:
            raise StrategyError(f"vehicles {ids[a]!r} and {ids[b]!r} start in conflict{rule}")
        if conflicts[goals[a]][goals[b]]:
            raise StrategyError(f"vehicles {ids[a]!r} and {ids[b]!r} have conflicting goals{rule}: no "
                                "strategy exists")
    dist = tuple(graph.distances_to(g) for g in goals)
    cut_off = [ids[i] for i in range(n) if dist[i][starts[i]] == UNREACHABLE]
    if cut_off:
        raise StrategyError(f"vehicles {cut_off} cannot reach their goals even alone in the lot")

    succ = graph.successors
    across_steps = config.body_gap is not None

    def next_vehicle(pos: tuple[int, ...], after: int) -> int:
        """The next vehicle after index `after` still on its way (not parked); n if none."""
        for j in range(after + 1, n):
            if pos[j] != goals[j]:
                return j
        return n

    def heuristic(pos: tuple[int, ...], k: int) -> tuple[int, int]:
        # Vehicles before k already moved in this step (or are parked); those from k on still move once in
        # this step, whose makespan unit is already paid, so one step less counts for them.
        d = [dist[i][pos[i]] for i in range(n)]
        h_sum = sum(d)
        if k == n:
            return max(d), h_sum
        return max(max(d[:k], default=0), max(d[k:]) - 1, 0), h_sum

    def astar(weight: float, budget: int) -> tuple[tuple | None, dict, int, int]:
        """The goal node (None when `budget` runs out first), the parents, nodes expanded and generated."""
        # A node is (placements, k, before): vehicles < k hold their placement after the step being built,
        # vehicles >= k their placement before it; k == n marks a full joint state. `before` is the joint
        # state the step started from when conflicts across the step are checked (None otherwise, and at
        # full states).
        root = (starts, n, None)
        best_g: dict[tuple, tuple[int, int]] = {root: (0, 0)}
        parent: dict[tuple, tuple | None] = {root: None}
        counter = itertools.count()
        h0 = heuristic(starts, n)
        open_list = [(weight * h0[0], weight * h0[1], h0[1], next(counter), (0, 0), root)]
        expanded = 0
        while open_list:
            *_, g, node = heapq.heappop(open_list)
            if g != best_g[node]:
                continue  # a stale entry: this node was reached more cheaply later
            pos, k, before = node
            if k == n and pos == goals:
                return node, parent, expanded, next(counter)
            if expanded >= budget:
                return None, parent, expanded, next(counter)
            expanded += 1
            mover = next_vehicle(pos, -1) if k == n else k
            step_cost = 1 if k == n else 0
            for action in range(N_ACTIONS):
                q = succ[pos[mover]][action]
                if q < 0 or dist[mover][q] == UNREACHABLE:
                    continue
                row = conflicts[q]
                # Compare with the vehicles that already hold their new placement: those before the mover
                # and the parked ones after it. The others are checked when their own move is chosen. Across
                # the step, also with every other vehicle's old placement (pos[i] for those not yet moved,
                # before[i] for the rest).
                if any(row[pos[i]] for i in range(n) if i != mover and (i < mover or pos[i] == goals[i])):
                    continue
                start_pos = pos if k == n else before
                if across_steps and any(row[start_pos[i]] for i in range(n) if i != mover):
                    continue
                child_pos = pos[:mover] + (q,) + pos[mover + 1:]
                child_k = next_vehicle(child_pos, mover)
                child = (child_pos, child_k, start_pos if across_steps and child_k < n else None)
                child_g = (g[0] + step_cost, g[1] + 1)
                known = best_g.get(child)
                if known is not None and known <= child_g:
                    continue
                h_child = heuristic(child_pos, child_k)
                if child_g[0] + h_child[0] > config.max_steps:
                    continue
                best_g[child] = child_g
                parent[child] = node
                heapq.heappush(open_list, (child_g[0] + weight * h_child[0], child_g[1] + weight * h_child[1],
                                           h_child[1], next(counter), child_g, child))
        raise StrategyError(
            f"no conflict-free strategy exists for vehicles {list(ids)} of scenario {scenario.name!r} within "
            f"{config.max_steps} steps (searched exhaustively, {expanded} expansions)")

    goal, parent, expanded, generated = astar(1.0, config.max_expansions)
    weight = 1.0
    if goal is None and config.fallback_weight is not None:
        weight = float(config.fallback_weight)
        goal, parent, more_expanded, more_generated = astar(weight, config.max_expansions)
        expanded, generated = expanded + more_expanded, generated + more_generated
    if goal is None:
        fallback = "" if config.fallback_weight is None else \
            f", and so did the weighted search (fallback_weight {config.fallback_weight})"
        raise StrategyError(
            f"search gave up on vehicles {list(ids)} of scenario {scenario.name!r}: node budget of "
            f"{config.max_expansions} expansions used up (max_steps {config.max_steps}){fallback}")
    return _result(scenario, graph, goal, parent, expanded, generated, weight)


def _result(scenario: Scenario, graph: PlacementGraph, goal_node: tuple, parent: dict, expanded: int,
            generated: int, weight: float) -> SearchResult:
    """Walk back from the goal node through the full joint states and cut each vehicle's part at its
    arrival."""
    n = len(scenario.vehicles)
    states = []
    node = goal_node
    while node is not None:
        if node[1] == n:
            states.append(node[0])
        node = parent[node]
    states.reverse()
    vehicles = []
    for i, task in enumerate(scenario.vehicles):
        goal = graph.index[task.grid_goal]
        arrival = next(t for t, s in enumerate(states) if s[i] == goal)
        vehicles.append(VehicleStrategy(task.id, tuple(graph.placements[s[i]] for s in states[:arrival + 1])))
    return SearchResult(Strategy(scenario.name, "search", tuple(vehicles)), expanded, generated, weight)
