"""Validation of a scenario: every problem found, each naming its vehicle and field."""

from __future__ import annotations

import math
import numbers
from dataclasses import fields
from typing import Any

import numpy as np

from rlcr.core.cells import Cell, GridLayout, Placement, angle_difference
from rlcr.core.geometry import Polytope, body_polytope, front_axle, polytope_distance
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario.limits import (
    HEADING_TOLERANCE,
    MAX_FREE_CELLS,
    MAX_GRID_CELLS,
    MAX_GRID_SIDE,
    MAX_MAGNITUDE,
    MAX_OBSTACLE_NAME,
    MAX_OBSTACLES,
    MAX_POLYTOPE_ROWS,
    MAX_VEHICLES,
    MIN_ROW_NORM,
    SCENARIO_NAME,
    ScenarioError,
    real_number,
    scenario_name_problem,
    show,
    vehicle_id_problem,
)
from rlcr.scenario.model import Lot, Obstacle, Pose, Scenario, TargetSet, VehicleTask


def scenario_problems(scenario: Scenario) -> list[str]:
    """Every problem of a scenario, each a sentence naming the vehicle and the field; empty when valid.

    The vehicle body, the counts and the lot are checked against the limits above first, before the wall map
    is built or any distance computed; a scenario with a problem there gets no further checks."""
    problems: list[str] = []
    name_problem = scenario_name_problem(scenario.name)
    if name_problem:
        problems.append(name_problem)
    spec = scenario.vehicle
    if not isinstance(spec, VehicleSpec):
        return problems + [f"vehicle must be a VehicleSpec, got {type(spec).__name__}"]
    spec_problems = vehicle_spec_problems(spec)
    problems += spec_problems
    d_min = real_number(scenario.safety_distance)
    if d_min is None or not 0 <= d_min <= MAX_MAGNITUDE:
        problems.append(f"safety_distance must be a finite number >= 0, got {show(scenario.safety_distance)}")
    vehicles = scenario.vehicles
    if not isinstance(vehicles, tuple | list):
        return problems + [f"vehicles must be a tuple of VehicleTask, got {type(vehicles).__name__}"]
    if not vehicles:
        problems.append("scenario has no vehicles")
    if len(vehicles) > MAX_VEHICLES:
        return problems + [too_many_vehicles(len(vehicles))]
    kinds = [f"vehicles[{k}] must be a VehicleTask, got {type(v).__name__}" for k, v in enumerate(vehicles)
             if not isinstance(v, VehicleTask)]
    lot_problems = lot_limit_problems(scenario.lot, None if spec_problems else spec)
    if kinds or spec_problems or lot_problems or d_min is None:
        return problems + kinds + lot_problems
    lot = scenario.lot
    n_free = len(lot.free_cells)
    if n_free > MAX_FREE_CELLS:
        return problems + [too_many_free_cells(n_free)]

    labels = []
    seen_ids: set[str] = set()
    obstacle_names = {o.name for o in lot.obstacles}
    for k, v in enumerate(vehicles):
        id_problem = vehicle_id_problem(v.id, k)
        labels.append(f"vehicles[{k}]" if id_problem else f"vehicle {v.id!r}")
        if id_problem:
            problems.append(id_problem)
        elif v.id in seen_ids:
            problems.append(f"vehicle {v.id!r}: id is used twice")
        elif v.id in obstacle_names:
            problems.append(f"vehicle {v.id!r}: id is also an obstacle's name (the simulation names bodies "
                            "by both)")
        if isinstance(v.id, str):
            seen_ids.add(v.id)
    placed = []  # the vehicles whose placements are usable cells, for the cell-sharing checks
    for k, v in enumerate(vehicles):
        where = labels[k]
        cell_problems = []
        for name in ("grid_start", "grid_goal"):
            cell_problems += _placement_problems(lot, getattr(v, name), f"{where}: {name}")
        problems += cell_problems
        if not cell_problems:
            placed.append((where, v))
            if v.grid_start == v.grid_goal:
                problems.append(f"{where}: grid_goal equals grid_start, nothing to resolve")
        problems += _pose_problems(scenario, v, where, cells_ok=not cell_problems)
    for name in ("grid_start", "grid_goal"):
        owner: dict[Cell, str] = {}
        for where, v in placed:
            for cell in getattr(v, name).cells:
                if cell in owner and owner[cell] != where:
                    what = "start on" if name == "grid_start" else "goals collide on"
                    problems.append(f"{where}: {name} cell {cell} is also {owner[cell]}'s ({what} one cell)")
                owner.setdefault(cell, where)
    if not problems:
        bodies = [(where, body_polytope(v.start.as_state(), spec)) for where, v in zip(labels, vehicles)]
        for a in range(len(bodies)):
            for b in range(a + 1, len(bodies)):
                d = polytope_distance(bodies[a][1], bodies[b][1])
                if d < scenario.safety_distance:
                    problems.append(f"{bodies[a][0]}: start body is {d:.3f} m from {bodies[b][0]}'s, "
                                    f"below safety_distance {scenario.safety_distance}")
    return problems


def too_many_vehicles(n: int) -> str:
    return f"scenario has {n} vehicles, more than the {MAX_VEHICLES} a scenario may have"


def too_many_obstacles(n: int) -> str:
    return f"lot has {n} obstacles, more than the {MAX_OBSTACLES} a lot may have"


def too_many_free_cells(n: int) -> str:
    return f"lot has {n} free cells, more than the {MAX_FREE_CELLS} a lot may have"


def vehicle_spec_problems(spec: VehicleSpec) -> list[str]:
    problems = []
    for f in fields(spec):
        value = getattr(spec, f.name)
        x = real_number(value)
        if x is None:
            problems.append(f"vehicle.{f.name} must be finite, got {show(value)}")
        elif abs(x) > MAX_MAGNITUDE:
            problems.append(f"vehicle.{f.name} = {x:g} is beyond any vehicle (|value| <= {MAX_MAGNITUDE:g})")
    if problems:
        return problems
    positive = ("wheelbase", "width", "delta_max", "a_max", "omega_max", "v_max")
    problems += [f"vehicle.{n} must be > 0, got {getattr(spec, n)}" for n in positive
                 if not getattr(spec, n) > 0]
    problems += [f"vehicle.{n} must be >= 0, got {getattr(spec, n)}"
                 for n in ("front_overhang", "rear_overhang") if not getattr(spec, n) >= 0]
    if not spec.v_min < 0:
        problems.append(f"vehicle.v_min must be < 0 (vehicles reverse), got {spec.v_min}")
    if spec.delta_max >= math.pi / 2:
        problems.append(f"vehicle.delta_max must be below pi/2, got {spec.delta_max}")
    return problems


def is_whole(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def lot_limit_problems(lot: Lot, spec: VehicleSpec | None = None) -> list[str]:
    """The problems of a lot with the limits above (types, magnitudes, grid size, polytope rows and shape,
    counts, names, the grid covering the geofence and the obstacles), found without building the wall map;
    `spec`, when given, is checked against the cell size."""
    if not isinstance(lot, Lot):
        return [f"lot must be a Lot, got {type(lot).__name__}"]
    grid = lot.grid
    if not isinstance(grid, GridLayout):
        return [f"lot.grid must be a GridLayout, got {type(grid).__name__}"]
    problems = []
    size = real_number(grid.cell_size)
    if size is None or not 0 < size <= MAX_MAGNITUDE:
        problems.append(f"lot.cell_size must be a finite number in (0, {MAX_MAGNITUDE:g}], got "
                        f"{show(grid.cell_size)}")
        size = None
    elif spec is not None and size < spec.wheelbase / 2:
        problems.append(f"lot.cell_size {size:g} is below half the wheelbase {spec.wheelbase:g}: a vehicle's "
                        "axles cannot lie in two adjacent cells")
    shape = grid.shape
    if not (isinstance(shape, tuple | list) and len(shape) == 2 and all(is_whole(n) for n in shape)):
        problems.append(f"lot.grid_shape must be two whole numbers, got {show(shape)}")
        shape = None
    elif not (1 <= shape[0] <= MAX_GRID_SIDE and 1 <= shape[1] <= MAX_GRID_SIDE
              and shape[0] * shape[1] <= MAX_GRID_CELLS):
        problems.append(f"lot.grid_shape {show(list(shape))} must have 1-{MAX_GRID_SIDE} cells a side and at "
                        f"most {MAX_GRID_CELLS} cells")
        shape = None
    origin = grid.origin
    pair = isinstance(origin, tuple | list) and len(origin) == 2
    corner = [real_number(c) for c in origin] if pair else [None]
    if None in corner or max(abs(c) for c in corner) > MAX_MAGNITUDE:
        problems.append(f"lot.grid_origin must be two finite numbers of magnitude <= {MAX_MAGNITUDE:g}, got "
                        f"{show(origin)}")
        corner = None
    area = None
    if size is not None and shape is not None and corner is not None:
        far = (corner[0] + size * int(shape[0]), corner[1] + size * int(shape[1]))
        if max(abs(far[0]), abs(far[1])) > MAX_MAGNITUDE:
            problems.append(f"lot: the grid reaches to ({far[0]:g}, {far[1]:g}), beyond any lot (|x|, |y| <= "
                            f"{MAX_MAGNITUDE:g})")
        else:
            area = ((corner[0], far[0]), (corner[1], far[1]))
    problems += polytope_problems(lot.geofence, "lot.geofence", area)
    obstacles = lot.obstacles
    if not isinstance(obstacles, tuple | list):
        return problems + [f"lot.obstacles must be a tuple of Obstacle, got {type(obstacles).__name__}"]
    if len(obstacles) > MAX_OBSTACLES:
        return problems + [too_many_obstacles(len(obstacles))]
    names: set[str] = set()
    for k, o in enumerate(obstacles):
        if not isinstance(o, Obstacle):
            problems.append(f"lot.obstacles[{k}] must be an Obstacle, got {type(o).__name__}")
            continue
        name_problem = obstacle_name_problem(o.name, k)
        if name_problem:
            problems.append(name_problem)
        elif o.name in names:
            problems.append(f"lot.obstacles[{k}]: name {o.name!r} is used twice")
        if isinstance(o.name, str):
            names.add(o.name)
        where = f"lot.obstacles[{k}]" if name_problem else f"obstacle {o.name!r}"
        problems += polytope_problems(o.polytope, where, area)
    return problems


def obstacle_name_problem(name: Any, index: int) -> str | None:
    """The problem with obstacle `index`'s name, or None: 1-MAX_OBSTACLE_NAME printable characters, no '/'."""
    text_ok = isinstance(name, str) and name.isprintable() and "/" not in name
    if text_ok and 0 < len(name) <= MAX_OBSTACLE_NAME:
        return None
    return (f"lot.obstacles[{index}]: name {show(name)} must be 1-{MAX_OBSTACLE_NAME} printable characters "
            "without '/'")


Area = tuple[tuple[float, float], tuple[float, float]]  # (x0, x1), (y0, y1)


def polytope_problems(poly: Any, where: str, area: Area | None = None) -> list[str]:
    """The problems of a geofence or obstacle polytope: too many rows, entries beyond MAX_MAGNITUDE, rows
    shorter than MIN_ROW_NORM, unbounded, vertices beyond any lot, or (with `area`, the grid's x and y ranges)
    reaching outside the grid."""
    if not isinstance(poly, Polytope):
        return [f"{where} must be a Polytope, got {type(poly).__name__}"]
    A, b = poly.A, poly.b
    if len(b) > MAX_POLYTOPE_ROWS:
        return [f"{where} has {len(b)} half-planes, more than the {MAX_POLYTOPE_ROWS} a polytope may have"]
    if max(np.abs(A).max(), np.abs(b).max()) > MAX_MAGNITUDE:
        return [f"{where}: entries of A and b must be of magnitude <= {MAX_MAGNITUDE:g}"]
    norms = np.linalg.norm(A, axis=1)
    short = np.flatnonzero(norms < MIN_ROW_NORM)
    if short.size:
        return [(f"{where}: row {int(short[0])} of A is shorter than {MIN_ROW_NORM:g} (a zero or near-zero "
                 "normal; scale A and b together)")]
    angles = np.sort(np.arctan2(A[:, 1], A[:, 0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
    if gaps.max() >= math.pi - 1e-9:  # the normals do not surround the origin: the set is unbounded
        return [f"{where} is unbounded (its half-planes leave a direction open)"]
    vertices = poly.vertices
    if np.abs(vertices).max() > MAX_MAGNITUDE:
        return [f"{where} reaches beyond any lot (|x|, |y| <= {MAX_MAGNITUDE:g})"]
    if area is not None:
        (x0, x1), (y0, y1) = area
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        if lo[0] < x0 - 1e-6 or lo[1] < y0 - 1e-6 or hi[0] > x1 + 1e-6 or hi[1] > y1 + 1e-6:
            return [(f"{where} (x {lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g}) reaches outside the grid "
                     f"(x {x0:g}..{x1:g}, y {y0:g}..{y1:g}): the grid must cover the lot")]
    return []


def _cell_ok(cell: Any) -> bool:
    return isinstance(cell, tuple) and len(cell) == 2 and all(is_whole(c) for c in cell)


def _placement_problems(lot: Lot, placement: Placement, where: str) -> list[str]:
    if not isinstance(placement, Placement):
        return [f"{where} must be a Placement, got {type(placement).__name__}"]
    if not (_cell_ok(placement.front) and _cell_ok(placement.back)):
        return [(f"{where}: front and back must be cells (two whole numbers each), got "
                 f"{show(placement.front)} and {show(placement.back)}")]
    problems = []
    for part in ("front", "back"):
        cell = getattr(placement, part)
        if not lot.grid.on_grid(cell):
            nx, ny = lot.grid.shape
            problems.append(f"{where}.{part} {show(cell)} is off the {nx} x {ny} grid")
        elif lot.walls[cell]:
            problems.append(f"{where}.{part} {cell} is a wall cell")
    if placement.front == placement.back or not placement.is_adjacent:
        problems.append(f"{where}: front {show(placement.front)} and back {show(placement.back)} are not "
                        "adjacent cells")
    return problems


def _pose_problems(scenario: Scenario, v: VehicleTask, where: str, cells_ok: bool) -> list[str]:
    lot, spec = scenario.lot, scenario.vehicle
    if not (isinstance(v.start, Pose) and isinstance(v.target, TargetSet)):
        return [f"{where}: start must be a Pose and target a TargetSet"]
    ranges = (v.target.x_range, v.target.y_range)
    if not all(isinstance(r, tuple | list) and len(r) == 2 for r in ranges):
        return [f"{where}: target x_range and y_range must be pairs (lo, hi)"]
    numbers_ = (v.start.x, v.start.y, v.start.psi, *ranges[0], *ranges[1], v.target.psi)
    values = [real_number(x) for x in numbers_]
    if None in values or max(map(abs, values)) > MAX_MAGNITUDE:
        return [f"{where}: start and target must be finite numbers of magnitude <= {MAX_MAGNITUDE:g}"]
    problems = []
    if not (v.target.x_range[0] < v.target.x_range[1] and v.target.y_range[0] < v.target.y_range[1]):
        problems.append(f"{where}: target ranges must be increasing, got x {v.target.x_range} "
                        f"y {v.target.y_range}")
    if cells_ok:
        rear = np.array([v.start.x, v.start.y])
        front = front_axle(v.start.as_state(), spec.wheelbase)
        if not lot.grid.cell_contains(v.grid_start.back, rear):
            problems.append(f"{where}: start rear axle ({v.start.x:g}, {v.start.y:g}) is not in "
                            f"grid_start.back {v.grid_start.back}")
        if not lot.grid.cell_contains(v.grid_start.front, front):
            problems.append(f"{where}: start front axle ({front[0]:.2f}, {front[1]:.2f}) is not in "
                            f"grid_start.front {v.grid_start.front}")
        if abs(angle_difference(v.start.psi, v.grid_start.heading)) > HEADING_TOLERANCE:
            problems.append(f"{where}: start heading {math.degrees(v.start.psi):g} deg does not match "
                            f"grid_start heading {math.degrees(v.grid_start.heading):g} deg")
        if not lot.grid.cell_contains(v.grid_goal.back, v.target.center):
            problems.append(f"{where}: target box centre {tuple(v.target.center)} is not in grid_goal.back "
                            f"{v.grid_goal.back}")
        if abs(angle_difference(v.target.psi, v.grid_goal.heading)) > HEADING_TOLERANCE:
            problems.append(f"{where}: target heading {math.degrees(v.target.psi):g} deg does not match "
                            f"grid_goal heading {math.degrees(v.grid_goal.heading):g} deg")
    body = body_polytope(v.start.as_state(), spec)
    if not all(lot.geofence.contains(p, tol=1e-9) for p in body.vertices):
        problems.append(f"{where}: start body leaves the geofence")
    for o in lot.obstacles:
        d = polytope_distance(body, o.polytope)
        if d < scenario.safety_distance:
            problems.append(f"{where}: start body is {d:.3f} m from obstacle {o.name!r}, below "
                            f"safety_distance")
    return problems


def validate_scenario(scenario: Scenario, source: str | None = None) -> Scenario:
    """The scenario itself if it has no problems, else ScenarioError listing them."""
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"not a Scenario: {type(scenario).__name__}", source)
    problems = scenario_problems(scenario)
    if problems:
        named = isinstance(scenario.name, str) and SCENARIO_NAME.fullmatch(scenario.name)
        raise ScenarioError(problems, source or (scenario.name if named else None))
    return scenario
