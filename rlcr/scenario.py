"""Scenarios: the parking lot, the vehicle, and the vehicles' tasks; TOML load and save; validation.

The lot is defined once, metrically (geofence and obstacle polytopes). The discrete grid of the RL world is
derived from it: a cell is free when it lies inside the geofence and no obstacle reaches into its interior.
The metric map and the grid therefore cannot disagree.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from rlcr.geometry import Polytope, body_polytope, front_axle, interiors_overlap, polytope_distance
from rlcr.errors import RlcrError

Cell = tuple[int, int]

# Placement headings are multiples of pi/4; a start pose may deviate from its cells' heading by less than this.
HEADING_TOLERANCE = math.pi / 8


class ScenarioError(ValueError, RlcrError):
    """A scenario that cannot be used; `problems` lists every problem found, each naming its vehicle and field."""

    def __init__(self, problems: Sequence[str] | str, source: str | None = None):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__(prefix + "; ".join(self.problems))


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
        """Boolean array of shape grid.shape, indexed [x, y]: True where a cell is not drivable."""
        nx, ny = self.grid.shape
        walls = np.ones((nx, ny), dtype=bool)
        for i in range(nx):
            for j in range(ny):
                box = self.grid.cell_box((i, j))
                inside = all(self.geofence.contains(v, tol=1e-9) for v in box.vertices)
                blocked = any(interiors_overlap(box, o.polytope) for o in self.obstacles)
                walls[i, j] = not inside or blocked
        return walls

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
    """Every problem of a scenario, each a sentence naming the vehicle and the field; empty when valid."""
    problems: list[str] = []
    lot, spec = scenario.lot, scenario.vehicle
    if not scenario.vehicles:
        problems.append("scenario has no vehicles")
    if not (math.isfinite(scenario.safety_distance) and scenario.safety_distance >= 0):
        problems.append(f"safety_distance must be a finite number >= 0, got {scenario.safety_distance}")
    problems += _vehicle_spec_problems(spec)
    seen_ids: set[str] = set()
    for v in scenario.vehicles:
        if v.id in seen_ids:
            problems.append(f"vehicle {v.id!r}: id is used twice")
        seen_ids.add(v.id)
        for name, placement in (("grid_start", v.grid_start), ("grid_goal", v.grid_goal)):
            problems += _placement_problems(lot, placement, f"vehicle {v.id!r}: {name}")
        if v.grid_start == v.grid_goal:
            problems.append(f"vehicle {v.id!r}: grid_goal equals grid_start, nothing to resolve")
        problems += _pose_problems(scenario, v)
    for name in ("grid_start", "grid_goal"):
        owner: dict[Cell, str] = {}
        for v in scenario.vehicles:
            for cell in getattr(v, name).cells:
                if cell in owner and owner[cell] != v.id:
                    what = "start on" if name == "grid_start" else "goals collide on"
                    problems.append(f"vehicle {v.id!r}: {name} cell {cell} is also vehicle {owner[cell]!r}'s ({what} one cell)")
                owner.setdefault(cell, v.id)
    if not problems:
        bodies = [(v.id, body_polytope(v.start.as_state(), spec)) for v in scenario.vehicles]
        for a in range(len(bodies)):
            for b in range(a + 1, len(bodies)):
                d = polytope_distance(bodies[a][1], bodies[b][1])
                if d < scenario.safety_distance:
                    problems.append(f"vehicle {bodies[a][0]!r}: start body is {d:.3f} m from vehicle {bodies[b][0]!r}'s, "
                                    f"below safety_distance {scenario.safety_distance}")
    return problems


def _vehicle_spec_problems(spec: VehicleSpec) -> list[str]:
    problems = []
    for f in fields(spec):
        value = getattr(spec, f.name)
        if not math.isfinite(value):
            problems.append(f"vehicle.{f.name} must be finite, got {value}")
    positive = ("wheelbase", "width", "delta_max", "a_max", "omega_max", "v_max")
    problems += [f"vehicle.{n} must be > 0, got {getattr(spec, n)}" for n in positive if not getattr(spec, n) > 0]
    problems += [f"vehicle.{n} must be >= 0, got {getattr(spec, n)}" for n in ("front_overhang", "rear_overhang")
                 if not getattr(spec, n) >= 0]
    if not spec.v_min < 0:
        problems.append(f"vehicle.v_min must be < 0 (vehicles reverse), got {spec.v_min}")
    if spec.delta_max >= math.pi / 2:
        problems.append(f"vehicle.delta_max must be below pi/2, got {spec.delta_max}")
    return problems


def _placement_problems(lot: Lot, placement: Placement, where: str) -> list[str]:
    problems = []
    for part in ("front", "back"):
        cell = getattr(placement, part)
        if not lot.grid.on_grid(cell):
            nx, ny = lot.grid.shape
            problems.append(f"{where}.{part} {cell} is off the {nx} x {ny} grid")
        elif lot.walls[cell]:
            problems.append(f"{where}.{part} {cell} is a wall cell")
    if placement.front == placement.back or not placement.is_adjacent:
        problems.append(f"{where}: front {placement.front} and back {placement.back} are not adjacent cells")
    return problems


def _pose_problems(scenario: Scenario, v: VehicleTask) -> list[str]:
    lot, spec = scenario.lot, scenario.vehicle
    where = f"vehicle {v.id!r}"
    problems = []
    values = [v.start.x, v.start.y, v.start.psi, *v.target.x_range, *v.target.y_range, v.target.psi]
    if not all(math.isfinite(x) for x in values):
        return [f"{where}: start and target must be finite numbers"]
    if not (v.target.x_range[0] < v.target.x_range[1] and v.target.y_range[0] < v.target.y_range[1]):
        problems.append(f"{where}: target ranges must be increasing, got x {v.target.x_range} y {v.target.y_range}")
    if not (v.grid_start.is_adjacent and v.grid_goal.is_adjacent):
        return problems
    rear = np.array([v.start.x, v.start.y])
    front = front_axle(v.start.as_state(), spec.wheelbase)
    if not lot.grid.cell_contains(v.grid_start.back, rear):
        problems.append(f"{where}: start rear axle ({v.start.x:g}, {v.start.y:g}) is not in grid_start.back {v.grid_start.back}")
    if not lot.grid.cell_contains(v.grid_start.front, front):
        problems.append(f"{where}: start front axle ({front[0]:.2f}, {front[1]:.2f}) is not in grid_start.front {v.grid_start.front}")
    if abs(angle_difference(v.start.psi, v.grid_start.heading)) > HEADING_TOLERANCE:
        problems.append(f"{where}: start heading {math.degrees(v.start.psi):g} deg does not match grid_start heading "
                        f"{math.degrees(v.grid_start.heading):g} deg")
    if not lot.grid.cell_contains(v.grid_goal.back, v.target.center):
        problems.append(f"{where}: target box centre {tuple(v.target.center)} is not in grid_goal.back {v.grid_goal.back}")
    if abs(angle_difference(v.target.psi, v.grid_goal.heading)) > HEADING_TOLERANCE:
        problems.append(f"{where}: target heading {math.degrees(v.target.psi):g} deg does not match grid_goal heading "
                        f"{math.degrees(v.grid_goal.heading):g} deg")
    body = body_polytope(v.start.as_state(), spec)
    if not all(lot.geofence.contains(p, tol=1e-9) for p in body.vertices):
        problems.append(f"{where}: start body leaves the geofence")
    for o in lot.obstacles:
        d = polytope_distance(body, o.polytope)
        if d < scenario.safety_distance:
            problems.append(f"{where}: start body is {d:.3f} m from obstacle {o.name!r}, below safety_distance")
    return problems


def validate_scenario(scenario: Scenario, source: str | None = None) -> Scenario:
    problems = scenario_problems(scenario)
    if problems:
        raise ScenarioError(problems, source or scenario.name)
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
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.problems.append(f"{self.where}.{key} must be a number, got {value!r}")
            return None
        if not math.isfinite(value):
            self.problems.append(f"{self.where}.{key} must be finite, got {value}")
            return None
        if abs(value) > MAX_MAGNITUDE:
            self.problems.append(f"{self.where}.{key} = {value:g} is beyond any lot (|value| <= {MAX_MAGNITUDE:g})")
            return None
        return float(value)

    def string(self, key: str, default: str | None = None) -> str | None:
        value = self._get(key, required=default is None)
        if value is None:
            return default
        if not isinstance(value, str) or not value:
            self.problems.append(f"{self.where}.{key} must be a non-empty string, got {value!r}")
            return None
        return value

    def pair(self, key: str, kind: type = float) -> tuple | None:
        value = self._get(key, required=True)
        if value is None:
            return None
        ok = isinstance(value, list) and len(value) == 2 and all(
            isinstance(x, int) if kind is int else isinstance(x, int | float) for x in value
        ) and not any(isinstance(x, bool) for x in value)
        if not ok or (kind is float and not all(math.isfinite(x) for x in value)):
            what = "two integers [x, y]" if kind is int else "two finite numbers [lo, hi]"
            self.problems.append(f"{self.where}.{key} must be {what}, got {value!r}")
            return None
        return tuple(kind(x) for x in value)

    def table(self, key: str, required: bool = True) -> _Table | None:
        value = self._get(key, required=required)
        return None if value is None else _Table(value, f"{self.where}.{key}", self.problems)

    def finish(self) -> None:
        for key in self.data:
            if key not in self.used:
                self.problems.append(f"{self.where}: unknown key {key!r}")


def _read_vehicle_spec(t: _Table | None) -> VehicleSpec:
    if t is None:
        return VehicleSpec()
    default = VehicleSpec()
    values = {f.name: t.number(f.name, getattr(default, f.name)) for f in fields(VehicleSpec)}
    t.finish()
    return VehicleSpec(**{k: (v if v is not None else getattr(default, k)) for k, v in values.items()})


def _read_polytope(t: _Table) -> Polytope | None:
    if "A" in t.data or "b" in t.data:
        A, b = t._get("A", True), t._get("b", True)
        try:
            return Polytope(np.array(A, dtype=float), np.array(b, dtype=float))
        except (ValueError, TypeError) as exc:
            t.problems.append(f"{t.where}: bad polytope A, b ({exc})")
            return None
    x, y = t.pair("x"), t.pair("y")
    if x is None or y is None:
        return None
    try:
        return Polytope.box(x, y)
    except ValueError as exc:
        t.problems.append(f"{t.where}: {exc}")
        return None


def _read_lot(data: Any, problems: list[str]) -> Lot | None:
    if data == "paper" or data is None:
        return paper_lot()
    if isinstance(data, str):
        problems.append(f"lot: unknown built-in lot {data!r} (known: 'paper')")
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
    for k, item in enumerate(raw):
        ot = _Table(item, f"lot.obstacles[{k}]", problems)
        name = ot.string("name", f"obstacle {k}")
        poly = _read_polytope(ot)
        ot.finish()
        if poly is not None:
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
    name = t.string("name", Path(source).stem)
    lot = _read_lot(t._get("lot", required=False), problems)
    spec = _read_vehicle_spec(t.table("vehicle", required=False))
    d_min = t.number("safety_distance", 0.05)
    raw = t._get("vehicles", required=True)
    vehicles = []
    if raw is not None and not (isinstance(raw, list) and raw):
        problems.append("vehicles must be a non-empty array of [[vehicles]] tables")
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
# Largest magnitude of a number in a scenario file (metres, degrees, seconds): larger ones are typing errors,
# and their squares overflow in the geometry.
MAX_MAGNITUDE = 1e6
# `random-3v-seed42` loads random_scenario(3, 42) in the paper's lot, the name that scenario carries.
RANDOM_SCENARIO_NAME = re.compile(r"random-(?P<vehicles>[1-9][0-9]?)v-seed(?P<seed>[0-9]{1,18})")


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """A built-in scenario by name (`paper-4v`, `paper-3v`, `paper-2v`), a random one by its name
    (`random-3v-seed42`: `random_scenario(3, 42)`), or a TOML file."""
    if isinstance(name_or_path, Scenario):
        return validate_scenario(name_or_path)
    text = str(name_or_path)
    if text in BUILTIN_SCENARIOS:
        source = resources.files("rlcr.scenarios").joinpath(f"{text}.toml")
        return _parse_toml(source.read_text(encoding="utf-8"), text)
    random_name = RANDOM_SCENARIO_NAME.fullmatch(text)
    if random_name:  # the name random_scenario gives its scenarios names the scenario
        return random_scenario(int(random_name["vehicles"]), int(random_name["seed"]))
    path = Path(text)
    if not path.exists():
        raise ScenarioError(f"no built-in scenario or file named {text!r} (built-ins: {', '.join(BUILTIN_SCENARIOS)})")
    if path.is_dir():
        raise ScenarioError(f"{text} is a folder, not a scenario TOML file")
    try:
        raw = path.read_bytes()
        content = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("not a UTF-8 text file", text) from None
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", text) from None
    return _parse_toml(content, text)


def _parse_toml(content: str, source: str) -> Scenario:
    try:
        data = tomllib.loads(content)
    except tomllib.TOMLDecodeError as exc:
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
    if isinstance(n_vehicles, bool) or not isinstance(n_vehicles, int) or n_vehicles < 1:
        raise ScenarioError(f"n_vehicles must be a positive integer, got {n_vehicles!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"seed must be a whole number >= 0, got {seed!r}")
    lot = lot or paper_lot()
    rng = np.random.default_rng(seed)
    candidates = drivable_placements(lot, vehicle, safety_distance)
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
