"""Random scenarios in a lot: start and goal placements drawn from the drivable ones, bodies clear of the
obstacles and of each other, every goal reachable."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from rlcr.core.cells import N_ACTIONS, Cell, Placement, PlacementAnchor, apply_action, placement_pose
from rlcr.core.geometry import body_polytope, polytope_distance
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario.limits import MAX_FREE_CELLS, MAX_RANDOM_SEED, MAX_VEHICLES, ScenarioError, show
from rlcr.scenario.model import Lot, Pose, Scenario, TargetSet, VehicleTask, paper_lot
from rlcr.scenario.validate import (
    is_whole,
    lot_limit_problems,
    scenario_problems,
    too_many_free_cells,
    vehicle_spec_problems,
)

ANCHOR = PlacementAnchor.BACK_CELL
"""Where a generated vehicle stands in its placement: rear axle at the back cell's centre, as far from that
cell's edges as it can be, and in the middle of its target set (the back cell's square) on its goal. Its body
is checked for clearance where it will stand."""


def _placement_clear(lot: Lot, spec: VehicleSpec, placement: Placement, d_min: float) -> bool:
    body = body_polytope(placement_pose(placement, lot.grid, ANCHOR, spec.wheelbase), spec)
    if not all(lot.geofence.contains(p) for p in body.vertices):
        return False
    return all(polytope_distance(body, o.polytope) >= d_min for o in lot.obstacles)


@lru_cache(maxsize=16)
def axis_aligned_placements(lot: Lot, spec: VehicleSpec = VehicleSpec(),
                            d_min: float = 0.05) -> tuple[Placement, ...]:
    """Every axis-aligned placement on free cells whose body (`ANCHOR`: rear axle at the back cell's centre)
    is clear."""
    free = set(lot.free_cells)
    out = []
    for back in lot.free_cells:
        for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            front = (back[0] + dx, back[1] + dy)
            if front in free and _placement_clear(lot, spec, Placement(front, back), d_min):
                out.append(Placement(front, back))
    return tuple(out)


@lru_cache(maxsize=16)
def drivable_placements(lot: Lot, spec: VehicleSpec = VehicleSpec(),
                        d_min: float = 0.05) -> tuple[Placement, ...]:
    """The axis-aligned clear placements from which a lone vehicle can reach every other one and come back.

    A car standing crosswise in a two-cell aisle can neither turn nor leave; random scenarios only use
    placements of the largest strongly connected set of the grid's single-vehicle moves.
    """
    def moves(p: Placement) -> list[Placement]:
        out = []
        for action in range(1, N_ACTIONS):
            q = apply_action(p, action)
            if lot.is_free(q.front) and lot.is_free(q.back):
                out.append(q)
        return out

    def reach(start: Placement, step) -> set[Placement]:
        seen, todo = {start}, [start]
        while todo:
            for q in step(todo.pop()):
                if q not in seen:
                    seen.add(q)
                    todo.append(q)
        return seen

    free = lot.free_cells
    every = [Placement(f, b) for b in free for f in free if Placement(f, b).is_adjacent]
    predecessors: dict[Placement, list[Placement]] = {p: [] for p in every}
    for p in every:
        for q in moves(p):
            predecessors[q].append(p)
    candidates = axis_aligned_placements(lot, spec, d_min)
    best: set[Placement] = set()
    for p in candidates:
        if p not in best:
            component = reach(p, moves) & reach(p, lambda q: predecessors[q])
            if len(component & set(candidates)) > len(best & set(candidates)):
                best = component
    return tuple(p for p in candidates if p in best)


def _connected(cells: set[Cell]) -> bool:
    if not cells:
        return True
    todo, seen = [next(iter(cells))], set()
    while todo:
        c = todo.pop()
        if c in seen:
            continue
        seen.add(c)
        neighbours = ((c[0] + 1, c[1]), (c[0] - 1, c[1]), (c[0], c[1] + 1), (c[0], c[1] - 1))
        todo += [n for n in neighbours if n in cells]
    return len(seen) == len(cells)


def task_from_placements(vid: str, lot: Lot, start: Placement, goal: Placement) -> VehicleTask:
    """A vehicle task whose metric start and target follow its grid cells: it starts with its rear axle at the
    back cell's centre (`ANCHOR`), and its target is the goal's back cell's square, the goal's heading."""
    x, y, psi = map(float, placement_pose(start, lot.grid, ANCHOR))
    (x0, x1), (y0, y1) = lot.grid.cell_bounds(goal.back)
    return VehicleTask(
        id=vid,
        start=Pose(x, y, psi),
        target=TargetSet((x0, x1), (y0, y1), goal.heading),
        grid_start=start,
        grid_goal=goal,
    )


def random_scenario(n_vehicles: int, seed: int, lot: Lot | None = None, vehicle: VehicleSpec = VehicleSpec(),
                    safety_distance: float = 0.05, max_tries: int = 2000) -> Scenario:
    """A seeded random scenario: distinct axis-aligned start and goal placements in spots, aisle and exits.

    Placements come from `drivable_placements`, so every vehicle could reach its goal if it were alone. Goals
    never cut the lot in two: the free cells that remain once every goal is occupied stay connected, so a
    vehicle parked on its goal never walls the others off. Same arguments, same scenario.
    """
    if not is_whole(n_vehicles) or not 1 <= n_vehicles <= MAX_VEHICLES:
        raise ScenarioError(f"n_vehicles must be a positive integer of at most {MAX_VEHICLES}, got "
                            f"{show(n_vehicles)}")
    if not is_whole(seed) or not 0 <= seed <= MAX_RANDOM_SEED:
        raise ScenarioError(f"seed must be a whole number in 0..{MAX_RANDOM_SEED} (18 digits), got "
                            f"{show(seed)}")
    lot = lot or paper_lot()
    problems = lot_limit_problems(lot, vehicle) + vehicle_spec_problems(vehicle)
    if problems:
        raise ScenarioError(problems, "random_scenario")
    if len(lot.free_cells) > MAX_FREE_CELLS:
        raise ScenarioError(too_many_free_cells(len(lot.free_cells)))
    candidates = drivable_placements(lot, vehicle, safety_distance)
    if 2 * n_vehicles > len(lot.free_cells) or n_vehicles > len(candidates):
        raise ScenarioError(f"could not place {n_vehicles} vehicles in this lot: it has "
                            f"{len(lot.free_cells)} free cells and {len(candidates)} drivable placements")
    rng = np.random.default_rng(int(seed))
    free = set(lot.free_cells)
    for _ in range(max_tries):
        starts = _pick_disjoint(rng, candidates, n_vehicles, lot, vehicle, safety_distance)
        goals = _pick_disjoint(rng, candidates, n_vehicles, lot, vehicle, safety_distance)
        if starts is None or goals is None or any(s == g for s, g in zip(starts, goals)):
            continue
        if not _connected(free - {c for g in goals for c in g.cells}):
            continue
        tasks = tuple(task_from_placements(f"v{k}", lot, s, g) for k, (s, g) in enumerate(zip(starts, goals)))
        scenario = Scenario(f"random-{n_vehicles}v-seed{seed}", lot, tasks, vehicle, safety_distance)
        if not scenario_problems(scenario):
            return scenario
    raise ScenarioError(f"could not place {n_vehicles} vehicles in this lot after {max_tries} tries")


def _pick_disjoint(rng: np.random.Generator, candidates: Sequence[Placement], n: int, lot: Lot,
                   spec: VehicleSpec, d_min: float) -> list[Placement] | None:
    chosen: list[Placement] = []
    clearance = _body_clearance(lot, spec, d_min)
    for index in rng.permutation(len(candidates)):
        p = candidates[index]
        used = {c for q in chosen for c in q.cells}
        if used & set(p.cells):
            continue
        if not all(clearance.clear(p, q) for q in chosen):
            continue
        chosen.append(p)
        if len(chosen) == n:
            return chosen
    return None


class _BodyClearance:
    """Whether the bodies of two placements (`ANCHOR`: rear axle at the back cell's centre) are at least d_min
    apart.

    Memoised: random_scenario retries many draws over the same few candidate placements, and this distance was
    nearly all of its time (hundreds of ms per scenario; the grid-world trainer draws one per episode).
    """

    def __init__(self, lot: Lot, spec: VehicleSpec, d_min: float):
        self.lot, self.spec, self.d_min = lot, spec, d_min
        self._known: dict[tuple[Placement, Placement], bool] = {}

    def clear(self, p: Placement, q: Placement) -> bool:
        key = (p, q)
        if key not in self._known:
            bodies = [body_polytope(placement_pose(x, self.lot.grid, ANCHOR, self.spec.wheelbase), self.spec)
                      for x in (p, q)]
            self._known[key] = polytope_distance(*bodies) >= self.d_min
        return self._known[key]


@lru_cache(maxsize=16)
def _body_clearance(lot: Lot, spec: VehicleSpec, d_min: float) -> _BodyClearance:
    return _BodyClearance(lot, spec, d_min)
