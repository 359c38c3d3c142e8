"""Scenarios: the parking lot, the vehicle, and the vehicles' tasks; TOML load and save; validation.

The lot is defined once, metrically (geofence and obstacle polytopes). The discrete grid of the RL world is
derived from it: a cell is free when it lies inside the geofence and no obstacle reaches into its interior.
The metric map and the grid therefore cannot disagree.
"""

from __future__ import annotations

import math
import numbers
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from rlcr.errors import RlcrError
from rlcr.geometry import Polytope, body_polytope, front_axle, polytope_distance
from rlcr.userfiles import InputFileError, parse_user_toml, read_user_text

Cell = tuple[int, int]

# Placement headings are multiples of pi/4; a start pose may deviate from its cells' heading by less than this.
HEADING_TOLERANCE = math.pi / 8

# ---- limits of a scenario, checked before any grid is built or anything is solved

VEHICLE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}")
"""A vehicle id: 1-32 ASCII letters, digits, '-' and '_', starting with a letter or digit. Ids become file
names, CSV cells, JSON keys, MJCF names (`v0/steer`) and command-line arguments (`--silent v1@3`): this is
safe in all of them."""
SCENARIO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""A scenario name: 1-64 ASCII letters, digits, '-', '_' and '.', starting with a letter or digit. Names
become folder and file names (a suite's results/NAME.json and runs/NAME/): no separators, spaces or leading
dots."""
MAX_MAGNITUDE = 1e6
"""Largest magnitude of a number in a scenario (metres, degrees, seconds; the entries of a polytope's A and
b): larger ones are typing errors, and their squares overflow in the geometry."""
MAX_OBSTACLE_NAME = 64
"""Longest obstacle name; obstacle names are free text (printable, no '/', which MJCF names use for parts)."""
MAX_VEHICLES = 8
"""Most vehicles in a scenario: twice the paper's four, and the eight colours the grid pictures tell vehicles
apart by. The joint search, the shielded roll-out and the closed loop's pairs grow steeply with the count."""
MAX_OBSTACLES = 64
"""Most obstacles in a lot: each is a set of OBCA constraints in the reference and a body in the MJCF."""
MAX_POLYTOPE_ROWS = 32
"""Most half-planes of a geofence or obstacle polytope: vertex enumeration is quadratic in the rows."""
MIN_ROW_NORM = 1e-3
"""Shortest row of a polytope's A: vertex enumeration takes rows whose 2 x 2 determinant is below 1e-12 for
parallel, so rows this long keep that to angles below 1e-6 rad (scale A and b together to meet it)."""
MAX_GRID_SIDE = 64
"""Most cells along either side of the grid."""
MAX_GRID_CELLS = 4096
"""Most cells in the grid (64 x 64): the wall map, the observations and the pictures are arrays of them."""
MAX_FREE_CELLS = 100
"""Most free cells of a grid (the paper's lot has 36): the exact joint search tabulates every pair of
placements on free cells, for 100 cells some 700 placements, half a million pairs, 1 GB and ten seconds."""
MAX_CELL_INDEX = 10**6
"""Largest grid coordinate a scenario file may name; larger ones are typing errors (and not numbers a float
position can be computed from)."""
MAX_RANDOM_SEED = 10**18 - 1
"""Largest seed of a random scenario: its name random-Nv-seedS carries at most 18 digits."""
MAX_REPORTED_PROBLEMS = 20
"""Problems a ScenarioError's one-line message lists; `problems` holds them all."""


class ScenarioError(ValueError, RlcrError):
    """A scenario that cannot be used; `problems` lists every problem found, each naming its vehicle and field."""

    def __init__(self, problems: Sequence[str] | str, source: str | None = None):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        prefix = f"{source}: " if source else ""
        shown = self.problems[:MAX_REPORTED_PROBLEMS]
        more = len(self.problems) - len(shown)
        super().__init__(prefix + "; ".join(shown) + (f"; and {more} more problems" if more else ""))


def show(value: Any, limit: int = 40) -> str:
    """repr(value) cut to `limit` characters, for messages about values of any size (huge ints, long text)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**limit:
        return f"an integer of {len(str(abs(value)))} digits"  # str() first: repr of a huge int is slow
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def real_number(value: Any) -> float | None:
    """`value` as a float when it is a finite real number and not a bool, else None (also for integers too
    large for a float, which float() would raise OverflowError for)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    try:
        x = float(value)
    except (OverflowError, ValueError, TypeError):
        return None
    return x if math.isfinite(x) else None


def vehicle_id_problem(vid: Any, index: int) -> str | None:
    """The problem with vehicle `index`'s id, or None if it follows VEHICLE_ID."""
    if isinstance(vid, str) and VEHICLE_ID.fullmatch(vid):
        return None
    return (f"vehicles[{index}]: id {show(vid)} must be 1-32 ASCII letters, digits, '-' or '_', starting "
            "with a letter or digit")


def scenario_name_problem(name: Any, what: str = "scenario name") -> str | None:
    """The problem with a scenario name (or one made from a file's name), or None if it is a SCENARIO_NAME."""
    if isinstance(name, str) and SCENARIO_NAME.fullmatch(name):
        return None
    return (f"{what} {show(name)} must be 1-64 ASCII letters, digits, '-', '_' or '.', starting with a "
            "letter or digit")


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """The angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def angle_difference(a: float, b: float) -> float:
    """Smallest signed difference a - b of two headings, in [-pi, pi)."""
    return wrap_angle(a - b)


# ---------------------------------------------------------------- vehicle


@dataclass(frozen=True)
class VehicleSpec:
    """Body and limits of the (identical) vehicles; state (x, y, psi, v, delta) at the rear axle."""

    wheelbase: float = 2.5
    front_overhang: float = 0.8
    rear_overhang: float = 0.6
    width: float = 1.8
    v_min: float = -2.5
    v_max: float = 2.5
    delta_max: float = 0.85
    a_max: float = 1.5
    omega_max: float = 1.0

    @property
    def length(self) -> float:
        return self.rear_overhang + self.wheelbase + self.front_overhang

    @property
    def front_length(self) -> float:
        """Distance from the rear axle to the front bumper."""
        return self.wheelbase + self.front_overhang

    @property
    def body_extents(self) -> tuple[float, float, float, float]:
        """Distances from the rear axle to the front, left, rear and right sides."""
        return (self.front_length, self.width / 2, self.rear_overhang, self.width / 2)

    @property
    def state_lower(self) -> np.ndarray:
        return np.array([-np.inf, -np.inf, -np.inf, self.v_min, -self.delta_max])

    @property
    def state_upper(self) -> np.ndarray:
        return np.array([np.inf, np.inf, np.inf, self.v_max, self.delta_max])

    @property
    def input_lower(self) -> np.ndarray:
        return np.array([-self.a_max, -self.omega_max])

    @property
    def input_upper(self) -> np.ndarray:
        return np.array([self.a_max, self.omega_max])


# ---------------------------------------------------------------- lot and grid


@dataclass(frozen=True)
class Placement:
    """A vehicle in the grid: its front and back cells, 4- or 8-adjacent."""

    front: Cell
    back: Cell

    @property
    def heading(self) -> float:
        return math.atan2(self.front[1] - self.back[1], self.front[0] - self.back[0])

    @property
    def cells(self) -> tuple[Cell, Cell]:
        return (self.front, self.back)

    @property
    def is_adjacent(self) -> bool:
        dx, dy = self.front[0] - self.back[0], self.front[1] - self.back[1]
        return max(abs(dx), abs(dy)) == 1

    @property
    def is_axis_aligned(self) -> bool:
        return self.is_adjacent and (self.front[0] == self.back[0] or self.front[1] == self.back[1])


@dataclass(frozen=True)
class GridLayout:
    """The discrete grid laid over the lot: cell (i, j) is [x0 + L i, x0 + L (i+1)] x [y0 + L j, y0 + L (j+1)]."""

    cell_size: float = 2.5
    shape: tuple[int, int] = (14, 14)
    origin: tuple[float, float] = (0.0, 0.0)

    def cell_box(self, cell: Cell) -> Polytope:
        x0 = self.origin[0] + self.cell_size * cell[0]
        y0 = self.origin[1] + self.cell_size * cell[1]
        return Polytope.box((x0, x0 + self.cell_size), (y0, y0 + self.cell_size))

    def cell_bounds(self, cell: Cell) -> tuple[tuple[float, float], tuple[float, float]]:
        x0 = self.origin[0] + self.cell_size * cell[0]
        y0 = self.origin[1] + self.cell_size * cell[1]
        return (x0, x0 + self.cell_size), (y0, y0 + self.cell_size)

    def cell_center(self, cell: Cell) -> np.ndarray:
        return np.array(self.origin) + self.cell_size * (np.asarray(cell, dtype=float) + 0.5)

    def on_grid(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.shape[0] and 0 <= cell[1] < self.shape[1]

    def cell_of(self, point: np.ndarray) -> Cell:
        i, j = np.floor((np.asarray(point, dtype=float) - np.array(self.origin)) / self.cell_size).astype(int)
        return (int(i), int(j))

    def cell_contains(self, cell: Cell, point: np.ndarray, tol: float = 1e-9) -> bool:
        (x0, x1), (y0, y1) = self.cell_bounds(cell)
        return x0 - tol <= point[0] <= x1 + tol and y0 - tol <= point[1] <= y1 + tol


@dataclass(frozen=True)
class Obstacle:
    name: str
    polytope: Polytope


@dataclass(frozen=True)
class Lot:
    """A parking lot: the drivable geofence, the static obstacles, and the grid laid over them."""

    geofence: Polytope
    obstacles: tuple[Obstacle, ...]
    grid: GridLayout = GridLayout()

    @cached_property
    def walls(self) -> np.ndarray:
        """Boolean array of shape grid.shape, indexed [x, y]: True where a cell is not drivable: a corner of
        it lies outside the geofence, or an obstacle's interior overlaps its interior (separating axes, as
        `rlcr.geometry.interiors_overlap`), for all cells at once."""
        nx, ny = self.grid.shape
        size = self.grid.cell_size
        xs = self.grid.origin[0] + size * np.arange(nx + 1)
        ys = self.grid.origin[1] + size * np.arange(ny + 1)
        lattice = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (nx + 1, ny + 1, 2) cell corners
        fence = self.geofence
        corner_in = np.all(lattice @ fence.A.T <= fence.b + 1e-9, axis=-1)
        inside = corner_in[:-1, :-1] & corner_in[1:, :-1] & corner_in[1:, 1:] & corner_in[:-1, 1:]
        blocked = np.zeros((nx, ny), dtype=bool)
        corners = np.stack([lattice[:-1, :-1], lattice[1:, :-1], lattice[1:, 1:], lattice[:-1, 1:]], axis=2)
        for o in self.obstacles:
            q = o.polytope.vertices
            # the cells' own axes (x and y) first: the cells overlapping the obstacle's bounding box remain
            rows = np.flatnonzero(np.maximum(q[:, 0].min() - xs[1:], xs[:-1] - q[:, 0].max()) < -1e-9)
            cols = np.flatnonzero(np.maximum(q[:, 1].min() - ys[1:], ys[:-1] - q[:, 1].max()) < -1e-9)
            if not (rows.size and cols.size):
                continue
            block = np.ix_(rows, cols)
            edges = np.roll(q, -1, axis=0) - q  # then the obstacle's edge normals
            normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            pp, qq = corners[block] @ normals.T, q @ normals.T  # (rows, cols, 4, e), (k, e)
            blocked[block] |= np.maximum(qq.min(0) - pp.max(2), pp.min(2) - qq.max(0)).max(-1) < -1e-9
        return ~inside | blocked

    @cached_property
    def free_cells(self) -> tuple[Cell, ...]:
        return tuple((int(i), int(j)) for i, j in zip(*np.nonzero(~self.walls)))

    def is_free(self, cell: Cell) -> bool:
        return self.grid.on_grid(cell) and not self.walls[cell]

    @cached_property
    def obstacle_polytopes(self) -> tuple[Polytope, ...]:
        return tuple(o.polytope for o in self.obstacles)


@lru_cache(maxsize=1)
def paper_lot() -> Lot:
    """The lot of the paper (facts.md section 1): six rows of parked cars around a 7.5 m aisle."""
    rows = [
        ("bottom row, spots 1-5", (2.85, 14.65), (7.5, 13.75)),
        ("bottom, spot 7", (17.85, 19.65), (7.5, 13.75)),
        ("bottom row, spots 9-12", (22.85, 32.15), (7.5, 13.75)),
        ("top row, spots 1-5", (2.85, 14.65), (21.25, 27.5)),
        ("top row, spots 7-8", (17.85, 22.15), (21.25, 27.5)),
        ("top row, spots 10-12", (25.35, 32.15), (21.25, 27.5)),
    ]
    return Lot(
        geofence=Polytope.box((2.5, 32.5), (7.5, 27.5)),
        obstacles=tuple(Obstacle(name, Polytope.box(x, y)) for name, x, y in rows),
        grid=GridLayout(cell_size=2.5, shape=(14, 14), origin=(0.0, 0.0)),
    )


# ---------------------------------------------------------------- vehicles and scenario


@dataclass(frozen=True)
class Pose:
    """Rear-axle pose; psi in radians."""

    x: float
    y: float
    psi: float

    def as_state(self) -> np.ndarray:
        """The full state (x, y, psi, v, delta) at rest."""
        return np.array([self.x, self.y, self.psi, 0.0, 0.0])


@dataclass(frozen=True)
class TargetSet:
    """Where a vehicle must end: rear axle in the box x_range x y_range, heading psi (radians)."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    psi: float

    def contains(self, state: np.ndarray, heading_tol: float = math.inf) -> bool:
        return (
            self.x_range[0] <= state[0] <= self.x_range[1]
            and self.y_range[0] <= state[1] <= self.y_range[1]
            and abs(angle_difference(float(state[2]), self.psi)) <= heading_tol
        )

    @property
    def center(self) -> np.ndarray:
        return np.array([sum(self.x_range) / 2, sum(self.y_range) / 2])


@dataclass(frozen=True)
class VehicleTask:
    """One vehicle of a scenario: where it starts and where it must go, metrically and on the grid."""

    id: str
    start: Pose
    target: TargetSet
    grid_start: Placement
    grid_goal: Placement


@dataclass(frozen=True)
class Scenario:
    name: str
    lot: Lot
    vehicles: tuple[VehicleTask, ...]
    vehicle: VehicleSpec = VehicleSpec()
    safety_distance: float = 0.05

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles)

    def task(self, vehicle_id: str) -> VehicleTask:
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(f"scenario {self.name!r} has no vehicle {vehicle_id!r}; it has {list(self.vehicle_ids)}")

    def subset(self, vehicle_ids: Iterable[str], name: str | None = None) -> Scenario:
        keep = list(vehicle_ids)
        return replace(self, name=name or self.name, vehicles=tuple(self.task(v) for v in keep))

    def summary(self) -> str:
        lines = [f"scenario {self.name}: {len(self.vehicles)} vehicles, {len(self.lot.obstacles)} obstacles, "
                 f"{len(self.lot.free_cells)} free cells, d_min {self.safety_distance} m"]
        for v in self.vehicles:
            lines.append(
                f"  {v.id}: start ({v.start.x:g}, {v.start.y:g}, {math.degrees(v.start.psi):g} deg) "
                f"grid {v.grid_start.front}/{v.grid_start.back} -> target x {list(v.target.x_range)} "
                f"y {list(v.target.y_range)} {math.degrees(v.target.psi):g} deg, grid {v.grid_goal.front}/{v.grid_goal.back}"
            )
        return "\n".join(lines)


# ---------------------------------------------------------------- validation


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
    spec_problems = _vehicle_spec_problems(spec)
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
        return problems + [_too_many_vehicles(len(vehicles))]
    kinds = [f"vehicles[{k}] must be a VehicleTask, got {type(v).__name__}" for k, v in enumerate(vehicles)
             if not isinstance(v, VehicleTask)]
    lot_problems = lot_limit_problems(scenario.lot, None if spec_problems else spec)
    if kinds or spec_problems or lot_problems or d_min is None:
        return problems + kinds + lot_problems
    lot = scenario.lot
    n_free = len(lot.free_cells)
    if n_free > MAX_FREE_CELLS:
        return problems + [_too_many_free_cells(n_free)]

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


def _too_many_vehicles(n: int) -> str:
    return f"scenario has {n} vehicles, more than the {MAX_VEHICLES} a scenario may have"


def _too_many_obstacles(n: int) -> str:
    return f"lot has {n} obstacles, more than the {MAX_OBSTACLES} a lot may have"


def _too_many_free_cells(n: int) -> str:
    return f"lot has {n} free cells, more than the {MAX_FREE_CELLS} a lot may have"


def _vehicle_spec_problems(spec: VehicleSpec) -> list[str]:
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
    problems += [f"vehicle.{n} must be > 0, got {getattr(spec, n)}" for n in positive if not getattr(spec, n) > 0]
    problems += [f"vehicle.{n} must be >= 0, got {getattr(spec, n)}" for n in ("front_overhang", "rear_overhang")
                 if not getattr(spec, n) >= 0]
    if not spec.v_min < 0:
        problems.append(f"vehicle.v_min must be < 0 (vehicles reverse), got {spec.v_min}")
    if spec.delta_max >= math.pi / 2:
        problems.append(f"vehicle.delta_max must be below pi/2, got {spec.delta_max}")
    return problems


def _is_whole(value: Any) -> bool:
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
    if not (isinstance(shape, tuple | list) and len(shape) == 2 and all(_is_whole(n) for n in shape)):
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
        return problems + [_too_many_obstacles(len(obstacles))]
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
    return isinstance(cell, tuple) and len(cell) == 2 and all(_is_whole(c) for c in cell)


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
        problems.append(f"{where}: target ranges must be increasing, got x {v.target.x_range} y {v.target.y_range}")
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
            problems.append(f"{where}: start body is {d:.3f} m from obstacle {o.name!r}, below safety_distance")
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


# ---------------------------------------------------------------- TOML


class _Table:
    """Reads one TOML table, collecting problems instead of stopping at the first."""

    def __init__(self, data: Any, where: str, problems: list[str]):
        self.where, self.problems = where, problems
        if not isinstance(data, dict):
            problems.append(f"{where} must be a table, got {type(data).__name__}")
            data = {}
        self.data, self.used = data, set()

    def _get(self, key: str, required: bool) -> Any:
        self.used.add(key)
        if key not in self.data:
            if required:
                self.problems.append(f"{self.where}: missing {key!r}")
            return None
        return self.data[key]

    def number(self, key: str, default: float | None = None) -> float | None:
        value = self._get(key, required=default is None)
        if value is None:
            return default
        problem = _number_problem(value)
        if problem:
            self.problems.append(f"{self.where}.{key} {problem}")
            return None
        return float(value)

    def string(self, key: str, default: str | None = None) -> str | None:
        value = self._get(key, required=default is None)
        if value is None:
            return default
        if not isinstance(value, str) or not value:
            self.problems.append(f"{self.where}.{key} must be a non-empty string, got {show(value)}")
            return None
        return value

    def pair(self, key: str, kind: type = float) -> tuple | None:
        value = self._get(key, required=True)
        if value is None:
            return None
        if kind is int:
            ok = isinstance(value, list) and len(value) == 2 and all(_is_whole(x) for x in value)
            if not ok:
                self.problems.append(f"{self.where}.{key} must be two integers [x, y], got {show(value)}")
                return None
            if max(abs(x) for x in value) > MAX_CELL_INDEX:
                self.problems.append(f"{self.where}.{key} = {show(value)} is beyond any grid (|value| <= "
                                     f"{MAX_CELL_INDEX})")
                return None
            return tuple(int(x) for x in value)
        finite = isinstance(value, list) and len(value) == 2 and all(
            _number_problem(x) is None or "beyond" in _number_problem(x) for x in value)
        if not finite:
            self.problems.append(f"{self.where}.{key} must be two finite numbers [lo, hi], got {show(value)}")
            return None
        if max(abs(x) for x in value) > MAX_MAGNITUDE:  # exact for integers too large for a float
            self.problems.append(f"{self.where}.{key} = {show(value)} is beyond any lot (|value| <= "
                                 f"{MAX_MAGNITUDE:g})")
            return None
        return tuple(float(x) for x in value)

    def table(self, key: str, required: bool = True) -> _Table | None:
        value = self._get(key, required=required)
        return None if value is None else _Table(value, f"{self.where}.{key}", self.problems)

    def finish(self) -> None:
        for key in self.data:
            if key not in self.used:
                self.problems.append(f"{self.where}: unknown key {show(key)}")


def _number_problem(value: Any) -> str | None:
    """Why a TOML value is not a number of a lot (the sentence after its name), or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"must be a number, got {show(value)}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"must be finite, got {value}"
    if abs(value) > MAX_MAGNITUDE:  # exact for integers of any size, which float() would overflow on
        return f"= {show(value, 24)} is beyond any lot (|value| <= {MAX_MAGNITUDE:g})"
    return None


def _read_vehicle_spec(t: _Table | None) -> VehicleSpec:
    if t is None:
        return VehicleSpec()
    default = VehicleSpec()
    values = {f.name: t.number(f.name, getattr(default, f.name)) for f in fields(VehicleSpec)}
    t.finish()
    return VehicleSpec(**{k: (v if v is not None else getattr(default, k)) for k, v in values.items()})


def _read_matrix(t: _Table, key: str, columns: int | None) -> list | None:
    """A list of numbers (columns None) or of rows of `columns` numbers, at most MAX_POLYTOPE_ROWS of them."""
    value = t._get(key, required=True)
    if value is None:
        return None
    what = "an array of numbers" if columns is None else "an array of [a_x, a_y] rows"
    if not isinstance(value, list):
        t.problems.append(f"{t.where}.{key} must be {what}, got {show(value)}")
        return None
    if len(value) > MAX_POLYTOPE_ROWS:
        t.problems.append(f"{t.where}.{key} has {len(value)} rows, more than the {MAX_POLYTOPE_ROWS} a "
                          "polytope may have")
        return None
    if columns is not None and not all(isinstance(row, list) and len(row) == columns for row in value):
        t.problems.append(f"{t.where}.{key} must be {what}, got {show(value)}")
        return None
    entries = (((f"[{i}]", x) for i, x in enumerate(value)) if columns is None else
               ((f"[{i}][{j}]", x) for i, row in enumerate(value) for j, x in enumerate(row)))
    for index, x in entries:
        problem = _number_problem(x)
        if problem:
            t.problems.append(f"{t.where}.{key}{index} {problem}")
            return None
    return value


def _read_polytope(t: _Table) -> Polytope | None:
    if "A" in t.data or "b" in t.data:
        A, b = _read_matrix(t, "A", 2), _read_matrix(t, "b", None)
        if A is None or b is None:
            return None
        if len(A) != len(b) or len(A) < 3:
            t.problems.append(f"{t.where}: A and b need as many rows, at least 3; got {len(A)} and {len(b)}")
            return None
        try:
            poly = Polytope(np.array(A, dtype=float), np.array(b, dtype=float))
        except ValueError as exc:
            t.problems.append(f"{t.where}: bad polytope A, b ({exc})")
            return None
    else:
        x, y = t.pair("x"), t.pair("y")
        if x is None or y is None:
            return None
        try:
            poly = Polytope.box(x, y)
        except ValueError as exc:
            t.problems.append(f"{t.where}: {exc}")
            return None
    problems = polytope_problems(poly, t.where)
    t.problems += problems
    return None if problems else poly


def _read_lot(data: Any, problems: list[str]) -> Lot | None:
    if data == "paper" or data is None:
        return paper_lot()
    if isinstance(data, str):
        problems.append(f"lot: unknown built-in lot {show(data)} (known: 'paper')")
        return None
    t = _Table(data, "lot", problems)
    default = GridLayout()
    cell_size = t.number("cell_size", default.cell_size)
    shape = t.pair("grid_shape", int) if "grid_shape" in t.data else default.shape
    origin = t.pair("grid_origin") if "grid_origin" in t.data else default.origin
    fence_t = t.table("geofence")
    fence = _read_polytope(fence_t) if fence_t else None
    if fence_t:
        fence_t.finish()
    raw = t._get("obstacles", required=False) or []
    obstacles = []
    if not isinstance(raw, list):
        problems.append("lot.obstacles must be an array of tables")
        raw = []
    if len(raw) > MAX_OBSTACLES:
        problems.append(_too_many_obstacles(len(raw)))
        raw = []
    for k, item in enumerate(raw):
        ot = _Table(item, f"lot.obstacles[{k}]", problems)
        name = ot.string("name", f"obstacle {k}")
        name_problem = None if name is None else obstacle_name_problem(name, k)
        if name_problem:
            problems.append(name_problem)
        poly = _read_polytope(ot)
        ot.finish()
        if poly is not None and name is not None and not name_problem:
            obstacles.append(Obstacle(name, poly))
    t.finish()
    if cell_size is not None and not cell_size > 0:
        problems.append(f"lot.cell_size must be > 0, got {cell_size}")
        return None
    if shape is not None and not (shape[0] > 0 and shape[1] > 0):
        problems.append(f"lot.grid_shape must be positive, got {list(shape)}")
        return None
    if None in (cell_size, shape, origin, fence):
        return None
    return Lot(fence, tuple(obstacles), GridLayout(cell_size, shape, origin))


def _read_vehicle(data: Any, k: int, problems: list[str]) -> VehicleTask | None:
    t = _Table(data, f"vehicles[{k}]", problems)
    vid = t.string("id")
    if vid is not None:
        id_problem = vehicle_id_problem(vid, k)
        if id_problem:
            problems.append(id_problem)
            vid = None
        else:
            t.where = f"vehicle {vid!r}"
    start_t, target_t = t.table("start"), t.table("target")
    gs_t, gg_t = t.table("grid_start"), t.table("grid_goal")
    start = target = grid_start = grid_goal = None
    if start_t:
        x, y, h = start_t.number("x"), start_t.number("y"), start_t.number("heading_deg")
        start_t.finish()
        if None not in (x, y, h):
            start = Pose(x, y, math.radians(h))
    if target_t:
        xr, yr, h = target_t.pair("x"), target_t.pair("y"), target_t.number("heading_deg")
        target_t.finish()
        if None not in (xr, yr, h):
            target = TargetSet(xr, yr, math.radians(h))
    placements = []
    for pt in (gs_t, gg_t):
        p = None
        if pt:
            f, b = pt.pair("front", int), pt.pair("back", int)
            pt.finish()
            if f is not None and b is not None:
                p = Placement(f, b)
        placements.append(p)
    grid_start, grid_goal = placements
    t.finish()
    if None in (vid, start, target, grid_start, grid_goal):
        return None
    return VehicleTask(vid, start, target, grid_start, grid_goal)


def scenario_from_dict(data: dict, source: str) -> Scenario:
    """Build and validate a scenario from parsed TOML; raises ScenarioError listing every problem."""
    problems: list[str] = []
    t = _Table(data, "scenario", problems)
    name = t.string("name", None if "name" in t.data else Path(source).stem)
    if name is not None:
        name_problem = scenario_name_problem(name, "scenario name" if "name" in t.data else
                                             "scenario name (from the file's name; set name = \"...\")")
        if name_problem:
            problems.append(name_problem)
    lot = _read_lot(t._get("lot", required=False), problems)
    spec = _read_vehicle_spec(t.table("vehicle", required=False))
    d_min = t.number("safety_distance", 0.05)
    raw = t._get("vehicles", required=True)
    vehicles = []
    if raw is not None and not (isinstance(raw, list) and raw):
        problems.append("vehicles must be a non-empty array of [[vehicles]] tables")
        raw = []
    if raw and len(raw) > MAX_VEHICLES:
        problems.append(_too_many_vehicles(len(raw)))
        raw = []
    for k, item in enumerate(raw or []):
        v = _read_vehicle(item, k, problems)
        if v is not None:
            vehicles.append(v)
    t.finish()
    if problems or lot is None:
        raise ScenarioError(problems, source)
    scenario = Scenario(name=name, lot=lot, vehicles=tuple(vehicles), vehicle=spec, safety_distance=d_min)
    return validate_scenario(scenario, source)


BUILTIN_SCENARIOS = ("paper-4v", "paper-3v", "paper-2v")
# `random-3v-seed42` loads random_scenario(3, 42) in the paper's lot, the name that scenario carries.
RANDOM_SCENARIO_NAME = re.compile(r"random-(?P<vehicles>[1-9][0-9]?)v-seed(?P<seed>[0-9]{1,18})")


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """A built-in scenario by name (`paper-4v`, `paper-3v`, `paper-2v`), a random one by its name
    (`random-3v-seed42`: `random_scenario(3, 42)`), or a TOML file (read within `rlcr.userfiles`' limits)."""
    if isinstance(name_or_path, Scenario):
        return validate_scenario(name_or_path)
    text = str(name_or_path)
    if text in BUILTIN_SCENARIOS:
        source = resources.files("rlcr.scenarios").joinpath(f"{text}.toml")
        return _parse_toml(source.read_text(encoding="utf-8"), text)
    random_name = RANDOM_SCENARIO_NAME.fullmatch(text)
    if random_name:  # the name random_scenario gives its scenarios names the scenario
        return random_scenario(int(random_name["vehicles"]), int(random_name["seed"]))
    unknown = (f"no built-in scenario or file named {show(text, 200)} (built-ins: "
               f"{', '.join(BUILTIN_SCENARIOS)})")
    try:
        os.stat(text)
    except FileNotFoundError:
        raise ScenarioError(unknown) from None
    except ValueError:  # a NUL character: no file has that name
        raise ScenarioError(unknown) from None
    except OSError:
        pass  # read_user_text words it
    try:
        content = read_user_text(text, "scenario")
    except InputFileError as exc:
        raise ScenarioError(exc.problem, text) from None
    return _parse_toml(content, text)


def _parse_toml(content: str, source: str) -> Scenario:
    try:
        data = parse_user_toml(content, source)
    except InputFileError as exc:
        raise ScenarioError(exc.problem, source) from None
    except ValueError as exc:  # tomllib's own limit on the digits of an integer
        raise ScenarioError(f"invalid TOML: {exc}", source) from None
    return scenario_from_dict(data, source)


def _polytope_table(poly: Polytope) -> dict:
    box = Polytope.box(*poly.bounds())
    if box == poly:
        (x0, x1), (y0, y1) = poly.bounds()
        return {"x": [x0, x1], "y": [y0, y1]}
    return {"A": poly.A.tolist(), "b": poly.b.tolist()}


def scenario_to_dict(scenario: Scenario) -> dict:
    """The TOML document of a scenario, as nested dicts (`save_scenario` writes it)."""
    lot = scenario.lot
    if lot == paper_lot():
        lot_doc: Any = "paper"
    else:
        lot_doc = {
            "cell_size": lot.grid.cell_size,
            "grid_shape": list(lot.grid.shape),
            "grid_origin": list(lot.grid.origin),
            "geofence": _polytope_table(lot.geofence),
            "obstacles": [{"name": o.name, **_polytope_table(o.polytope)} for o in lot.obstacles],
        }
    vehicles = []
    for v in scenario.vehicles:
        vehicles.append({
            "id": v.id,
            "start": {"x": v.start.x, "y": v.start.y, "heading_deg": math.degrees(v.start.psi)},
            "target": {"x": list(v.target.x_range), "y": list(v.target.y_range),
                       "heading_deg": math.degrees(v.target.psi)},
            "grid_start": {"front": list(v.grid_start.front), "back": list(v.grid_start.back)},
            "grid_goal": {"front": list(v.grid_goal.front), "back": list(v.grid_goal.back)},
        })
    spec = {f.name: getattr(scenario.vehicle, f.name) for f in fields(VehicleSpec)}
    return {"name": scenario.name, "lot": lot_doc, "safety_distance": scenario.safety_distance,
            "vehicle": spec, "vehicles": vehicles}


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write a scenario as TOML that `load_scenario` reads back to an equal scenario."""
    path = Path(path)
    path.write_text(tomli_w.dumps(scenario_to_dict(scenario)), encoding="utf-8")
    return path


def check_scenario_file(name_or_path: str | Path) -> tuple[Scenario | None, list[str]]:
    """(scenario, []) for a valid scenario, else (None, problems)."""
    try:
        return load_scenario(name_or_path), []
    except ScenarioError as exc:
        return None, exc.problems


# ---------------------------------------------------------------- random scenarios


def _placement_clear(lot: Lot, spec: VehicleSpec, placement: Placement, d_min: float) -> bool:
    pose = np.array([*lot.grid.cell_center(placement.back), placement.heading])
    body = body_polytope(pose, spec)
    if not all(lot.geofence.contains(p) for p in body.vertices):
        return False
    return all(polytope_distance(body, o.polytope) >= d_min for o in lot.obstacles)


@lru_cache(maxsize=16)
def axis_aligned_placements(lot: Lot, spec: VehicleSpec = VehicleSpec(), d_min: float = 0.05) -> tuple[Placement, ...]:
    """Every axis-aligned placement on free cells whose body, rear axle at the back-cell centre, is clear."""
    free = set(lot.free_cells)
    out = []
    for back in lot.free_cells:
        for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            front = (back[0] + dx, back[1] + dy)
            if front in free and _placement_clear(lot, spec, Placement(front, back), d_min):
                out.append(Placement(front, back))
    return tuple(out)


@lru_cache(maxsize=16)
def drivable_placements(lot: Lot, spec: VehicleSpec = VehicleSpec(), d_min: float = 0.05) -> tuple[Placement, ...]:
    """The axis-aligned clear placements from which a lone vehicle can reach every other one and come back.

    A car standing crosswise in a two-cell aisle can neither turn nor leave; random scenarios only use
    placements of the largest strongly connected set of the grid's single-vehicle moves.
    """
    from rlcr.grid.world import N_ACTIONS, apply_action  # the grid's move rules; imported late: grid imports us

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
        todo += [n for n in ((c[0] + 1, c[1]), (c[0] - 1, c[1]), (c[0], c[1] + 1), (c[0], c[1] - 1)) if n in cells]
    return len(seen) == len(cells)


def task_from_placements(vid: str, lot: Lot, start: Placement, goal: Placement) -> VehicleTask:
    """A vehicle task whose metric start and target follow its grid cells (rear axle at the back-cell centre)."""
    rear = lot.grid.cell_center(start.back)
    (x0, x1), (y0, y1) = lot.grid.cell_bounds(goal.back)
    return VehicleTask(
        id=vid,
        start=Pose(float(rear[0]), float(rear[1]), start.heading),
        target=TargetSet((x0, x1), (y0, y1), goal.heading),
        grid_start=start,
        grid_goal=goal,
    )


def random_scenario(n_vehicles: int, seed: int, lot: Lot | None = None, vehicle: VehicleSpec = VehicleSpec(),
                    safety_distance: float = 0.05, max_tries: int = 2000) -> Scenario:
    """A seeded random scenario: distinct axis-aligned start and goal placements in spots, aisle and exits.

    Placements come from `drivable_placements`, so every vehicle could reach its goal if it were alone. Goals never cut the lot in two: the free cells that remain once every goal is occupied stay connected, so
    a vehicle parked on its goal never walls the others off. Same arguments, same scenario.
    """
    if not _is_whole(n_vehicles) or not 1 <= n_vehicles <= MAX_VEHICLES:
        raise ScenarioError(f"n_vehicles must be a positive integer of at most {MAX_VEHICLES}, got "
                            f"{show(n_vehicles)}")
    if not _is_whole(seed) or not 0 <= seed <= MAX_RANDOM_SEED:
        raise ScenarioError(f"seed must be a whole number in 0..{MAX_RANDOM_SEED} (18 digits), got "
                            f"{show(seed)}")
    lot = lot or paper_lot()
    problems = lot_limit_problems(lot, vehicle) + _vehicle_spec_problems(vehicle)
    if problems:
        raise ScenarioError(problems, "random_scenario")
    if len(lot.free_cells) > MAX_FREE_CELLS:
        raise ScenarioError(_too_many_free_cells(len(lot.free_cells)))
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


def _pick_disjoint(rng: np.random.Generator, candidates: Sequence[Placement], n: int, lot: Lot, spec: VehicleSpec,
                   d_min: float) -> list[Placement] | None:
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
    """Whether the bodies of two placements (rear axle at the back-cell centre) are at least d_min apart.

    Memoised: random_scenario retries many draws over the same few candidate placements, and this distance was
    nearly all of its time (hundreds of ms per scenario; the grid-world trainer draws one per episode).
    """

    def __init__(self, lot: Lot, spec: VehicleSpec, d_min: float):
        self.lot, self.spec, self.d_min = lot, spec, d_min
        self._known: dict[tuple[Placement, Placement], bool] = {}

    def clear(self, p: Placement, q: Placement) -> bool:
        key = (p, q)
        if key not in self._known:
            bodies = [body_polytope(np.array([*self.lot.grid.cell_center(x.back), x.heading]), self.spec)
                      for x in (p, q)]
            self._known[key] = polytope_distance(*bodies) >= self.d_min
        return self._known[key]


@lru_cache(maxsize=16)
def _body_clearance(lot: Lot, spec: VehicleSpec, d_min: float) -> _BodyClearance:
    return _BodyClearance(lot, spec, d_min)
