"""Scenario files: the TOML reader (which collects every problem instead of stopping at the first), the
writer, the built-in scenarios and `load_scenario`."""

from __future__ import annotations

import math
import os
import re
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from rlcr.core.cells import GridLayout, Placement
from rlcr.core.config import number_problem
from rlcr.core.geometry import Polytope
from rlcr.core.userfiles import InputFileError, parse_user_toml, read_user_text
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario.generate import random_scenario
from rlcr.scenario.limits import (
    MAX_CELL_INDEX,
    MAX_MAGNITUDE,
    MAX_OBSTACLES,
    MAX_POLYTOPE_ROWS,
    MAX_VEHICLES,
    ScenarioError,
    scenario_name_problem,
    show,
    vehicle_id_problem,
)
from rlcr.scenario.model import Lot, Obstacle, Pose, Scenario, TargetSet, VehicleTask, paper_lot
from rlcr.scenario.validate import (
    is_whole,
    obstacle_name_problem,
    polytope_problems,
    too_many_obstacles,
    too_many_vehicles,
    validate_scenario,
)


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
            ok = isinstance(value, list) and len(value) == 2 and all(is_whole(x) for x in value)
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
    """Why a TOML value is not a number of a lot (the words after its name), or None: the type and finiteness
    are checked as every setting's (`rlcr.core.config.number_problem`), the magnitude against MAX_MAGNITUDE
    (exactly, for integers of any size, which float() would overflow on)."""
    problem = None if is_whole(value) else number_problem(value)
    if problem is None and abs(value) > MAX_MAGNITUDE:
        return f"= {show(value, 24)} is beyond any lot (|value| <= {MAX_MAGNITUDE:g})"
    return problem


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
        problems.append(too_many_obstacles(len(raw)))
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
        problems.append(too_many_vehicles(len(raw)))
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
    (`random-3v-seed42`: `random_scenario(3, 42)`), or a TOML file (read within `rlcr.core.userfiles`'
    limits)."""
    if isinstance(name_or_path, Scenario):
        return validate_scenario(name_or_path)
    text = str(name_or_path)
    if text in BUILTIN_SCENARIOS:
        source = resources.files("rlcr.scenario").joinpath("builtin", f"{text}.toml")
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
