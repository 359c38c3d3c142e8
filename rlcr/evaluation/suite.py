"""Evaluation suites: which scenarios to run, and with which run settings and faults, read from TOML.

A suite file:

    name = "paper"                      # names the report
    description = "..."                 # optional
    keep_runs = false                   # keep each scenario's run folder (runs/KEY/) or only its metrics

    [scenarios]
    names = ["paper-2v", "paper-3v"]    # built-in names, random names (random-3v-seed42) or TOML files
                                        # (relative to the suite file)
    random_first_seed = 20000000        # random scenarios: seeds first_seed, first_seed + 1, ...
    random_count = 100                  # how many (0: none)
    random_vehicles = [2, 3, 4]         # random scenario k has random_vehicles[k % len] vehicles

    [run]                               # RunConfig settings: plant, strategy, model, shielded,
    plant = "kinematic"                 # search_if_policy_fails, video, figures (video and figures are off in
                                        # suites by default)
    [mpc]                               # MpcConfig fields
    [closed_loop]                       # ClosedLoopConfig fields (parallel is refused: workers run scenarios)
    [reference]  [search]  [audit]  [faults]   # ReferenceConfig, SearchConfig, AuditConfig, FaultConfig fields

Every key is checked: unknown keys, wrong types, NaN and infinite numbers are errors that name the key.
"""

from __future__ import annotations

import math
import types
import typing
from collections import Counter
from dataclasses import dataclass, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from rlcr.core.errors import RlcrError
from rlcr.core.userfiles import InputFileError, parse_user_toml, read_user_text
from rlcr.evaluation import BUILTIN_SUITES
from rlcr.run import RunConfig
from rlcr.scenario import (
    BUILTIN_SCENARIOS,
    MAX_RANDOM_SEED,
    MAX_VEHICLES,
    RANDOM_SCENARIO_NAME,
    ScenarioError,
    load_scenario,
    scenario_name_problem,
    show,
)

# RunConfig's own settings a suite may set in [run]; `scenario` comes from [scenarios].
RUN_KEYS = ("strategy", "model", "shielded", "search_if_policy_fails", "plant", "video", "figures")
# Tables of nested settings, each named after the RunConfig field it fills (MpcConfig, ClosedLoopConfig, ...).
SECTIONS = ("mpc", "closed_loop", "reference", "search", "audit", "faults")
SCENARIO_KEYS = ("names", "random_first_seed", "random_count", "random_vehicles")
TOP_KEYS = ("name", "description", "keep_runs", "scenarios", "run", *SECTIONS)
MAX_RANDOM_VEHICLES = 4  # the grid strategies are built for at most four vehicles in the paper's lot
MAX_SUITE_SCENARIOS = 100_000
"""Most scenarios in a suite (names plus random_count): five hundred times random-100's, hours of work per
thousand; a larger count is a typing error, refused before any job is built."""
MAX_INT = 2**63 - 1
"""Largest whole number a suite setting may have (a 64-bit integer, what every consumer can hold)."""


class SuiteError(ValueError, RlcrError):
    """A suite that cannot be run; the message names the file and the key."""


@dataclass(frozen=True)
class SuiteJob:
    """One scenario of a suite with the run settings it gets."""

    key: str  # unique in the suite: names the result file and the run folder
    config: RunConfig


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    keep_runs: bool
    jobs: tuple[SuiteJob, ...]
    source: str  # the file or built-in name it was read from
    text: str  # the suite file as read (copied into the report folder)


def load_suite(name_or_path: str | Path) -> Suite:
    """A built-in suite (`paper`, `random-100`) or a suite TOML file."""
    text = str(name_or_path)
    if text in BUILTIN_SUITES:
        content = resources.files("rlcr.evaluation").joinpath("suites", f"{text}.toml").read_text(encoding="utf-8")
        return suite_from_toml(content, text, base=None)
    path = Path(text)
    try:
        exists, is_dir = path.exists(), path.is_dir()
    except OSError:  # a name too long for the system: read_user_text words it
        exists, is_dir = True, False
    if not exists or is_dir:  # a FIFO, a device or a huge file is for read_user_text to refuse
        what = "a folder" if is_dir else "no such file"
        raise SuiteError(f"no built-in suite or suite file named {show(text, 200)} ({what}; built-ins: "
                         f"{', '.join(BUILTIN_SUITES)})")
    try:
        content = read_user_text(path, "suite")
    except InputFileError as exc:
        raise SuiteError(str(exc)) from None
    return suite_from_toml(content, text, base=path.parent)


def suite_from_toml(content: str, source: str, base: Path | None) -> Suite:
    try:
        data = parse_user_toml(content, source)
    except InputFileError as exc:
        raise SuiteError(str(exc)) from None
    except ValueError as exc:  # tomllib's own limit on the digits of an integer
        raise SuiteError(f"{source}: invalid TOML: {exc}") from None
    _unknown(data, TOP_KEYS, source, "the suite")
    name = _typed(data.get("name", Path(source).stem), str, f"{source}: name")
    name_problem = scenario_name_problem(name, "name")
    if name_problem:
        raise SuiteError(f"{source}: {name_problem}")
    description = _typed(data.get("description", ""), str, f"{source}: description")
    keep_runs = _typed(data.get("keep_runs", False), bool, f"{source}: keep_runs")

    run_table = _table(data, "run", source)
    _unknown(run_table, RUN_KEYS, source, "[run]")
    run_values = {"video": False, "figures": False} | {
        k: _typed(v, _field_type(RunConfig, k), f"{source}: [run] {k}") for k, v in run_table.items()}
    defaults = RunConfig()
    sections = {key: config_from_table(getattr(defaults, key), _table(data, key, source), f"{source}: [{key}]")
                for key in SECTIONS}
    if sections["closed_loop"].parallel:
        raise SuiteError(f"{source}: [closed_loop] parallel = true is not for suites (the workers run scenarios "
                         "in parallel already)")
    if run_values.get("model") and base is not None and not Path(run_values["model"]).is_absolute():
        run_values["model"] = str(base / run_values["model"])
    try:
        template = RunConfig(**run_values, **sections)
    except (ValueError, TypeError) as exc:
        raise SuiteError(f"{source}: [run]: {exc}") from None
    if template.strategy == "policy" and template.model:  # a bad model file is reported now, not per scenario
        from rlcr.rl.policy import ModelError, load_policy

        try:
            load_policy(Path(template.model))
        except ModelError as exc:
            raise SuiteError(f"{source}: [run] model: {exc}") from None

    scenarios = _scenarios(_table(data, "scenarios", source), source, base)
    if not scenarios:
        raise SuiteError(f"{source}: the suite has no scenarios ([scenarios] names or random_count)")
    counts = Counter(key for key, _ in scenarios)
    duplicates = sorted(k for k, n in counts.items() if n > 1)
    if duplicates:
        raise SuiteError(f"{source}: scenarios listed twice: {_listed(duplicates)}")
    jobs = tuple(SuiteJob(key, replace(template, scenario=scenario)) for key, scenario in scenarios)
    return Suite(name, description, keep_runs, jobs, source, content)


def _scenarios(table: dict, source: str, base: Path | None) -> list[tuple[str, str]]:
    """(key, scenario) of every scenario listed; the key names the result file and the run folder."""
    _unknown(table, SCENARIO_KEYS, source, "[scenarios]")
    names = _typed(table.get("names", []), list, f"{source}: [scenarios] names")
    count = _typed(table.get("random_count", 0), int, f"{source}: [scenarios] random_count")
    first = _typed(table.get("random_first_seed", 0), int, f"{source}: [scenarios] random_first_seed")
    vehicles = _typed(table.get("random_vehicles", [2, 3, 4]), list,
                      f"{source}: [scenarios] random_vehicles")
    if count < 0 or first < 0 or max(first, first + count - 1) > MAX_RANDOM_SEED:
        raise SuiteError(f"{source}: [scenarios] random_count and random_first_seed must be >= 0, the seeds "
                         f"at most {MAX_RANDOM_SEED} (18 digits); got {count} and {first}")
    if len(names) + count > MAX_SUITE_SCENARIOS:
        raise SuiteError(f"{source}: [scenarios] lists {len(names) + count} scenarios, more than the "
                         f"{MAX_SUITE_SCENARIOS} a suite may have")
    out = []
    loaded: set[Path] = set()
    for k, name in enumerate(names):
        name = _typed(name, str, f"{source}: [scenarios] names[{k}]")
        random_name = RANDOM_SCENARIO_NAME.fullmatch(name)
        if random_name and int(random_name["vehicles"]) > MAX_VEHICLES:
            raise SuiteError(f"{source}: [scenarios] names[{k}]: {name} has more than the {MAX_VEHICLES} "
                             "vehicles a scenario may have")
        if name in BUILTIN_SCENARIOS or random_name:
            out.append((name, name))
            continue
        path = Path(name) if base is None or Path(name).is_absolute() else base / name
        try:
            is_file = path.is_file()
        except OSError:  # a name too long for the system
            is_file = False
        if not is_file:
            raise SuiteError(f"{source}: [scenarios] names[{k}]: no built-in scenario or file named "
                             f"{show(name, 200)} (built-ins: {', '.join(BUILTIN_SCENARIOS)}, "
                             "random-Nv-seedS)")
        key_problem = scenario_name_problem(path.stem, "the file's name")
        if key_problem:  # the file's name keys the scenario's result file and run folder
            raise SuiteError(f"{source}: [scenarios] names[{k}]: {key_problem}")
        if path not in loaded:  # a broken file is reported now, not after the suite has run
            try:
                load_scenario(path)
            except ScenarioError as exc:
                raise SuiteError(f"{source}: [scenarios] names[{k}]: {exc}") from None
            loaded.add(path)
        out.append((path.stem, str(path)))
    if count:
        if not vehicles or not all(isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_RANDOM_VEHICLES
                                   for n in vehicles):
            raise SuiteError(f"{source}: [scenarios] random_vehicles must be a non-empty list of vehicle counts "
                             f"1-{MAX_RANDOM_VEHICLES}, got {vehicles!r}")
        for k in range(count):
            name = f"random-{vehicles[k % len(vehicles)]}v-seed{first + k}"
            out.append((name, name))
    return out


# ---------------------------------------------------------------- checked tables -> dataclasses


def config_from_table(base: Any, table: dict, where: str) -> Any:
    """The dataclass instance `base` with the table's values in place of its own, after checking every key is a
    field and every value has the field's type (numbers finite). `base` carries the defaults: a run's, which
    may differ from the section class's own (RunConfig's search keeps bodies apart, say)."""
    if not isinstance(table, dict):
        raise SuiteError(f"{where} must be a table, got {type(table).__name__}")
    cls = type(base)
    names = [f.name for f in fields(cls)]
    _unknown(table, names, where.split(": ")[0], where.split(": ", 1)[-1])
    values = {}
    for key, value in table.items():
        kind = _field_type(cls, key)
        if is_dataclass(kind):
            values[key] = config_from_table(getattr(base, key), value, f"{where}.{key}")
        else:
            values[key] = _typed(value, kind, f"{where} {key}")
    try:
        return replace(base, **values)
    except (ValueError, TypeError) as exc:
        raise SuiteError(f"{where}: {exc}") from None


def _field_type(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _typed(value: Any, kind: Any, where: str) -> Any:
    """`value` checked against a field type: bool, int, float (ints accepted, finite), str, list, tuple[...]."""
    origin = typing.get_origin(kind)
    if origin is tuple:
        items = typing.get_args(kind)
        if not isinstance(value, list):
            raise SuiteError(f"{where} must be an array, got {show(value)}")
        if len(items) == 2 and items[1] is Ellipsis:
            return tuple(_typed(v, items[0], f"{where}[{k}]") for k, v in enumerate(value))
        if len(value) != len(items):
            raise SuiteError(f"{where} must have {len(items)} entries, got {len(value)}")
        return tuple(_typed(v, t, f"{where}[{k}]") for k, (v, t) in enumerate(zip(value, items)))
    if origin in (typing.Union, types.UnionType):
        options = [t for t in typing.get_args(kind) if t is not type(None)]
        if len(options) != 1:
            raise SuiteError(f"{where}: a setting of type {kind} cannot be set in a suite")
        return _typed(value, options[0], where)  # TOML has no null: an optional setting is given a value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SuiteError(f"{where} must be a number, got {show(value)}")
        if not math.isfinite(value) if isinstance(value, float) else abs(value) > MAX_INT:
            raise SuiteError(f"{where} must be a finite number, got {show(value)}")
        return float(value)
    if kind is int and isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
        return int(value)
    if kind in (bool, int, str, list):
        if kind is int and isinstance(value, bool) or not isinstance(value, kind):
            raise SuiteError(f"{where} must be {_KIND_NAMES[kind]}, got {show(value)}")
        if kind is int and abs(value) > MAX_INT:
            raise SuiteError(f"{where} = {show(value)} is beyond a 64-bit whole number")
        return value
    raise SuiteError(f"{where}: a setting of type {kind} cannot be set in a suite")


_KIND_NAMES = {bool: "true or false", int: "a whole number", str: "a string", list: "an array"}


def _table(data: dict, key: str, source: str) -> dict:
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise SuiteError(f"{source}: {key} must be a table ([{key}]), got {show(table)}")
    return table


def _unknown(table: dict, known, source: str, where: str) -> None:
    extra = sorted(set(table) - set(known))
    if extra:
        shown = _listed([show(k) for k in extra])
        raise SuiteError(f"{source}: unknown key{'s' if len(extra) > 1 else ''} {shown} in "
                         f"{where} (known: {', '.join(known)})")


def _listed(items: list[str], limit: int = 10) -> str:
    """The first `limit` items, comma-separated, and how many more there are."""
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more
