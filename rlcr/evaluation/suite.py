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

    [run]                               # RunConfig settings: plant, strategy, model, shielded, controller,
    plant = "kinematic"                 # search_if_policy_fails, video, figures (video and figures are off in
                                        # suites by default)
    controllers = ["dmpc", "tracking"]  # or: every scenario with each of these controllers (fleets: a name,
                                        # "v0=mine,*=dmpc" or a table {v0 = "mine"}), side by side
    [mpc]                               # MpcConfig fields; its nested settings as [mpc.solver], ...
    [closed_loop]                       # ClosedLoopConfig fields (parallel is refused: workers run scenarios)
    [physics]                           # PlantConfig fields: MuJoCo's vehicle physics, samples per period
    [reference]  [replan]  [search]     # ReferenceConfig, ReplanConfig, SearchConfig fields
    [audit]  [faults]                   # AuditConfig, FaultConfig fields

Every key is checked by `rlcr.core.config.config_from_table`: unknown keys, wrong types, NaN and infinite
numbers are errors that name the file and the key; a setting that is None is written "none". Every
controller named must be found and imported when the suite is read (rlcr.control.controllers).

A suite that compares controllers (`controllers`, or `rlcr eval --controllers`) has one job per scenario and
controller, keyed `SCENARIO@CONTROLLER` (the controller's name, characters other than letters, digits, `.`,
`_` and `-` as `_`); the report compares them side by side.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

from rlcr.control.controllers import check_fleet, fleet_text, split_controllers
from rlcr.core.config import ConfigError, check_keys, config_from_table, listed, typed_value
from rlcr.core.userfiles import InputFileError, parse_user_toml, read_user_text
from rlcr.evaluation import BUILTIN_SUITES
from rlcr.run import RunConfig
from rlcr.run.pipeline import fleet_setting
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
RUN_KEYS = ("strategy", "model", "shielded", "search_if_policy_fails", "plant", "controller", "video",
            "figures")
COMPARED_KEY = "controllers"
"""The key of [run] that lists the controllers a suite compares."""
# Tables of nested settings, each named after the RunConfig field it fills (MpcConfig, ClosedLoopConfig, ...).
SECTIONS = ("search", "reference", "replan", "mpc", "closed_loop", "physics", "audit", "faults")
SCENARIO_KEYS = ("names", "random_first_seed", "random_count", "random_vehicles")
TOP_KEYS = ("name", "description", "keep_runs", "scenarios", "run", *SECTIONS)
MAX_RANDOM_VEHICLES = 4  # the grid strategies are built for at most four vehicles in the paper's lot
MAX_SUITE_SCENARIOS = 100_000
"""Most scenarios in a suite (names plus random_count): five hundred times random-100's, hours of work per
thousand; a larger count is a typing error, refused before any job is built."""


class SuiteError(ConfigError):
    """A suite that cannot be run; the message names the file and the key."""


@dataclass(frozen=True)
class SuiteJob:
    """One scenario of a suite with the run settings it gets."""

    key: str
    """Unique in the suite: names the result file and the run folder."""
    config: RunConfig


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    keep_runs: bool
    jobs: tuple[SuiteJob, ...]
    source: str
    """The file or built-in name it was read from."""
    text: str
    """The suite file as read (copied into the report folder)."""
    controllers: tuple[str, ...] = ()
    """The controllers (fleets) compared, each scenario run with each; () when the suite compares none (every
    job runs its [run] controller)."""
    scenario_jobs: tuple[SuiteJob, ...] = ()
    """One job per scenario before the controllers are compared (`with_controllers` starts from these); the
    same as `jobs` when none are."""


def compared_jobs(scenario_jobs: tuple[SuiteJob, ...], controllers: tuple[str, ...]) -> tuple[SuiteJob, ...]:
    """Every scenario job with every controller, keyed SCENARIO@CONTROLLER (the jobs as they are for no
    controllers)."""
    if not controllers:
        return scenario_jobs
    slugs: list[str] = []
    for fleet in controllers:
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", fleet).strip("_.") or "controller"
        slugs.append(slug if slug not in slugs else f"{slug}_{len(slugs)}")
    return tuple(SuiteJob(f"{job.key}@{slug}", replace(job.config, controller=fleet))
                 for job in scenario_jobs for fleet, slug in zip(controllers, slugs))


def with_controllers(suite: Suite, controllers: tuple[str, ...] | str,
                     source: str = "--controllers") -> Suite:
    """The suite comparing `controllers` (fleets, or the text of `rlcr eval --controllers`) instead of its
    own; SuiteError for a fleet that is not one or names a controller that cannot be found."""
    try:
        if isinstance(controllers, str):
            controllers = split_controllers(controllers)
        fleets = tuple(dict.fromkeys(fleet_text(f) for f in controllers))
        for fleet in fleets:
            check_fleet(fleet)
    except ConfigError as exc:
        raise SuiteError(f"{source}: {exc}") from None
    return replace(suite, controllers=fleets, jobs=compared_jobs(suite.scenario_jobs, fleets))


def with_settings(suite: Suite, **settings) -> Suite:
    """The suite with RunConfig `settings` (plant, strategy, ...; None: keep the suite's) in every job."""
    settings = {k: v for k, v in settings.items() if v is not None}

    def changed(jobs: tuple[SuiteJob, ...]) -> tuple[SuiteJob, ...]:
        return tuple(replace(j, config=replace(j.config, **settings)) for j in jobs)

    return replace(suite, jobs=changed(suite.jobs), scenario_jobs=changed(suite.scenario_jobs))


def load_suite(name_or_path: str | Path) -> Suite:
    """A built-in suite (`paper`, `random-100`) or a suite TOML file."""
    text = str(name_or_path)
    if text in BUILTIN_SUITES:
        content = (resources.files("rlcr.evaluation").joinpath("suites", f"{text}.toml")
                   .read_text(encoding="utf-8"))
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
    """The suite of a suite file's text; scenario files and models are found relative to `base`."""
    try:
        return _suite_from_toml(content, source, base)
    except SuiteError:
        raise
    except ConfigError as exc:  # a setting, named with its file and key
        raise SuiteError(str(exc)) from None


def _suite_from_toml(content: str, source: str, base: Path | None) -> Suite:
    try:
        data = parse_user_toml(content, source)
    except InputFileError as exc:
        raise SuiteError(str(exc)) from None
    except ValueError as exc:  # tomllib's own limit on the digits of an integer
        raise SuiteError(f"{source}: invalid TOML: {exc}") from None
    check_keys(data, TOP_KEYS, source)
    name = typed_value(data.get("name", Path(source).stem), str, f"{source}: name")
    name_problem = scenario_name_problem(name, "name")
    if name_problem:
        raise SuiteError(f"{source}: {name_problem}")
    description = typed_value(data.get("description", ""), str, f"{source}: description")
    keep_runs = typed_value(data.get("keep_runs", False), bool, f"{source}: keep_runs")

    run_table = dict(_table(data, "run", source))
    check_keys(run_table, (*RUN_KEYS, COMPARED_KEY), f"{source}: [run]")
    controllers = _controllers(run_table, source)
    if "controller" in run_table:
        run_table["controller"] = fleet_setting(run_table["controller"], f"{source}: [run]")
    template = config_from_table(RunConfig(video=False, figures=False), run_table, f"{source}: [run]")
    try:
        check_fleet(template.controller)
    except ConfigError as exc:
        raise SuiteError(f"{source}: [run] {exc}") from None
    template = replace(template, **{key: config_from_table(getattr(template, key), _table(data, key, source),
                                                           f"{source}: [{key}]") for key in SECTIONS})
    if template.closed_loop.parallel:
        raise SuiteError(f"{source}: [closed_loop] parallel = true is not for suites (the workers run "
                         "scenarios in parallel already)")
    if template.model and base is not None and not Path(template.model).is_absolute():
        template = replace(template, model=str(base / template.model))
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
        raise SuiteError(f"{source}: scenarios listed twice: {listed(duplicates)}")
    jobs = tuple(SuiteJob(key, replace(template, scenario=scenario)) for key, scenario in scenarios)
    suite = Suite(name, description, keep_runs, jobs, source, content, scenario_jobs=jobs)
    return with_controllers(suite, controllers, f"{source}: [run] {COMPARED_KEY}") if controllers else suite


def _controllers(run_table: dict, source: str) -> tuple[str, ...]:
    """The fleets [run] controllers lists (taken out of the table), each a name, a fleet's text or a table."""
    where = f"{source}: [run] {COMPARED_KEY}"
    if COMPARED_KEY not in run_table:
        return ()
    if "controller" in run_table:
        raise SuiteError(f"{source}: [run] has controller and {COMPARED_KEY}; give one of them")
    listed_fleets = typed_value(run_table.pop(COMPARED_KEY), list, where)
    if not listed_fleets:
        raise SuiteError(f"{where} must list at least one controller")
    return tuple(typed_value(fleet_setting(f, f"{where}[{k}]"), str, f"{where}[{k}]")
                 for k, f in enumerate(listed_fleets))


def _scenarios(table: dict, source: str, base: Path | None) -> list[tuple[str, str]]:
    """(key, scenario) of every scenario listed; the key names the result file and the run folder."""
    where = f"{source}: [scenarios]"
    check_keys(table, SCENARIO_KEYS, where)
    names = typed_value(table.get("names", []), list, f"{where} names")
    count = typed_value(table.get("random_count", 0), int, f"{where} random_count")
    first = typed_value(table.get("random_first_seed", 0), int, f"{where} random_first_seed")
    vehicles = typed_value(table.get("random_vehicles", [2, 3, 4]), list, f"{where} random_vehicles")
    if count < 0 or first < 0 or max(first, first + count - 1) > MAX_RANDOM_SEED:
        raise SuiteError(f"{source}: [scenarios] random_count and random_first_seed must be >= 0, the seeds "
                         f"at most {MAX_RANDOM_SEED} (18 digits); got {count} and {first}")
    if len(names) + count > MAX_SUITE_SCENARIOS:
        raise SuiteError(f"{source}: [scenarios] lists {len(names) + count} scenarios, more than the "
                         f"{MAX_SUITE_SCENARIOS} a suite may have")
    out = []
    loaded: set[Path] = set()
    for k, name in enumerate(names):
        name = typed_value(name, str, f"{where} names[{k}]")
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
        if not vehicles or not all(isinstance(n, int) and not isinstance(n, bool)
                                   and 1 <= n <= MAX_RANDOM_VEHICLES for n in vehicles):
            raise SuiteError(f"{source}: [scenarios] random_vehicles must be a non-empty list of vehicle "
                             f"counts 1-{MAX_RANDOM_VEHICLES}, got {vehicles!r}")
        for k in range(count):
            name = f"random-{vehicles[k % len(vehicles)]}v-seed{first + k}"
            out.append((name, name))
    return out


def _table(data: dict, key: str, source: str) -> dict:
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise SuiteError(f"{source}: {key} must be a table ([{key}]), got {show(table)}")
    return table
