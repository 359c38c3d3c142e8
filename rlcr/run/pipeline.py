"""Algorithm 1 end to end: scenario -> strategy -> references -> distributed MPC in a plant -> audit -> files.

`run(config)` computes; `write_run(outcome, out_dir)` writes the run folder; `rlcr run` does both with
progress bars and prints a summary table. A run folder is written whole or not at all, and only into a new or
empty folder or over a run folder of rlcr's with `overwrite` (`rlcr.run.files.RunFolderWriter`). It holds:

- `config.toml`: everything the run used (the scenario in full, every stage's settings), the file
  `rlcr run --config` reads to run it again (`read_run_config`);
- `scenario.toml`, `strategy.json`, `references.npz`, `trajectories.npz`, `solves.csv`;
- `audit.json` (FCL distances cross-checked with MuJoCo), `metrics.json` (the headline numbers);
- `controller_fault.txt` when a controller faulted: the first fault and its traceback
  (rlcr.control.harness);
- `video.mp4` (unless disabled) and `figures/`;
- `report.html`: the run as one page (summary, video, figures, audit; `rlcr.run.report_page`);
- `.rlcr-run`, the marker that says rlcr wrote the folder.

`audit.json` and `metrics.json` are strict JSON; in `metrics.json` null means "none": no pair of that kind
(`min_distance_vehicle_vehicle_m` of a one-vehicle run), no solve (the solve-time figures), never arrived
(`time_to_goal_s`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import tomli_w

from rlcr import __version__
from rlcr.audit import Audit, AuditConfig, audit
from rlcr.control.closed_loop import ClosedLoopConfig, ClosedLoopResult, run_closed_loop
from rlcr.control.controllers import (
    DEFAULT_CONTROLLER,
    assign_controllers,
    check_fleet,
    fleet_text,
)
from rlcr.control.faults import FaultConfig
from rlcr.control.mpc_problem import MpcConfig
from rlcr.core.config import (
    ConfigError,
    check_keys,
    config_from_table,
    config_to_table,
    read_config_file,
    show,
)
from rlcr.core.userfiles import write_json
from rlcr.planning.reference import ReferenceConfig, ReferenceSolution, solve_references
from rlcr.planning.replan import ReplanConfig, Replanner, replan_settings
from rlcr.run.files import RunFolderWriter
from rlcr.scenario import (
    BUILTIN_SCENARIOS,
    RANDOM_SCENARIO_NAME,
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from rlcr.sim import PLANTS
from rlcr.sim.config import PlantConfig
from rlcr.strategy.core import STRATEGY_SOURCES, Strategy, StrategyError
from rlcr.strategy.search import SearchConfig, search_strategy


class RunError(ConfigError):
    """Run settings that cannot be used, worded for the user."""


@dataclass(frozen=True)
class RunConfig:
    """Everything one run of Algorithm 1 uses; written to `config.toml` next to the results."""

    scenario: str = "paper-4v"
    """A built-in scenario name or a scenario TOML file."""
    strategy: str = "policy"
    """Where the strategy comes from: `policy` (the shipped DQN, rolled out greedily) or `search` (exact)."""
    model: str = ""
    """Model file for `strategy = policy`; empty means the shipped paper-scenario model."""
    shielded: bool = False
    """Roll the policy out with the shield (`rlcr.strategy.rollout`): where everyone's greedy step would
    bounce a vehicle or repeat a joint state, vehicles of lower priority take their next-ranked actions by Q
    first. Not in the paper; how often each roll-out resolves random scenarios is in the model cards
    (models/*.md)."""
    search_if_policy_fails: bool = True
    """When the policy does not resolve the scenario, use the exact search instead (reported, not silent)."""
    plant: str = "mujoco"
    """`mujoco` (physics, contacts) or `kinematic` (the bicycle model integrated accurately)."""
    controller: str = DEFAULT_CONTROLLER
    """What drives the vehicles in the closed loop (rlcr.control.controllers): a built-in (`dmpc`, the paper's
    distributed MPC; `tracking`, `replay`, `centralized`), an entry point of the group `rlcr.controllers` or
    `module:attribute`; or a fleet, one per vehicle, `v0=mypkg:make,*=dmpc` (`*`: the others; dmpc when left
    out). In Python a mapping {vehicle: name} is accepted too; either is kept in that text's one form
    (`rlcr.control.controllers.fleet_text`)."""
    video: bool = True
    """Render `video.mp4` off-screen."""
    figures: bool = True
    """Write the paper's figures to `figures/`."""
    search: SearchConfig = field(default_factory=lambda: SearchConfig(body_gap=0.3))
    """The exact search, when it is the strategy source: by default it keeps the vehicles' bodies apart, not
    just their cells (`SearchConfig.body_gap`), so the references it leads to do not overlap."""
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    """The references of problem 9 (`rlcr.planning.reference`): collocation, weights, margins, solver."""
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    """How a vehicle stuck in the closed loop has its reference solved again (`rlcr.planning.replan`)."""
    mpc: MpcConfig = field(default_factory=MpcConfig)
    """Every vehicle's MPC of problem 10/3 (`rlcr.control.mpc_problem`): horizon, period, weights, solver."""
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    """When the closed loop stops: time limit, goal tolerances, deadlock detection
    (`rlcr.control.closed_loop`)."""
    physics: PlantConfig = field(default_factory=PlantConfig)
    """The simulated plant (`rlcr.sim.config`): the MuJoCo vehicles' physics and collision boxes (the audit's
    too) and the states a plant reports per control period; `plant` names which plant."""
    audit: AuditConfig = field(default_factory=AuditConfig)
    """The collision-margin audit of the driven trajectories (`rlcr.audit`): sampling, engine tolerance."""
    faults: FaultConfig = field(default_factory=FaultConfig)
    """Injected communication, actuation and state-estimation faults (none by default)."""

    def __post_init__(self) -> None:
        # the syntax, kept in its one form (the names are found when the run starts)
        fleet = dict(self.controller) if isinstance(self.controller, Mapping) else self.controller
        object.__setattr__(self, "controller", fleet_text(fleet))
        if self.plant not in PLANTS:
            raise RunError(f"unknown plant {self.plant!r}; choose one of {', '.join(PLANTS)}")
        if self.strategy not in STRATEGY_SOURCES:
            raise RunError(f"unknown strategy source {self.strategy!r}; choose one of "
                           f"{', '.join(STRATEGY_SOURCES)}")


@dataclass(frozen=True, eq=False)
class RunOutcome:
    config: RunConfig
    scenario: Scenario
    strategy: Strategy
    strategy_note: str  # how the strategy was obtained, e.g. why the search replaced the policy
    references: dict[str, ReferenceSolution]
    closed_loop: ClosedLoopResult
    audit: Audit
    timings: dict[str, float]  # wall seconds per stage

    @property
    def success(self) -> bool:
        return self.closed_loop.success and self.audit.ok


Progress = Callable[[str, int, int], None]  # (stage, done, total)


def _no_progress(stage: str, done: int, total: int) -> None:
    return None


def compute_strategy(scenario: Scenario, config: RunConfig) -> tuple[Strategy, str]:
    """The strategy of Algorithm 1 lines 1-6, and a note on how it was obtained."""
    if config.strategy == "search":
        found = search_strategy(scenario, config.search)
        return found.strategy, found.label
    from rlcr.rl.policy import PAPER_MODEL, load_policy
    from rlcr.strategy.rollout import rollout_strategy

    model = Path(config.model) if config.model else PAPER_MODEL
    policy = load_policy(model)
    try:
        return rollout_strategy(scenario, policy, shielded=config.shielded), \
            f"policy {model.name}{', shielded' if config.shielded else ''}"
    except StrategyError as exc:
        if not config.search_if_policy_fails:
            raise
        found = search_strategy(scenario, config.search)
        return found.strategy, f"{found.label} (policy {model.name} failed: {exc})"


def make_plant(scenario: Scenario, config: RunConfig):
    """The plant `config.plant` names, with the settings of `config.physics`."""
    config.physics.check_period(config.mpc.tau, config.plant)
    if config.plant == "kinematic":
        from rlcr.sim.kinematic import KinematicPlant

        return KinematicPlant(scenario, samples_per_period=config.physics.samples_per_period)
    from rlcr.sim.mujoco_plant import MujocoPlant

    return MujocoPlant(scenario, physics=config.physics, samples_per_period=config.physics.samples_per_period)


def run(config: RunConfig, progress: Progress = _no_progress, scenario: Scenario | None = None) -> RunOutcome:
    """Run Algorithm 1 on the configured scenario, or on `scenario` when given (a config.toml's
    `scenario_definition`); raises on failures of the strategy or the references."""
    timings: dict[str, float] = {}
    config_to_table(config)  # config.toml must be writable (finite numbers): refused now, not after the run
    config.physics.check_period(config.mpc.tau, config.plant)
    scenario = load_scenario(config.scenario if scenario is None else scenario)
    config.faults.check_against(scenario)  # before the strategy and references are paid for
    fleet = assign_controllers(config.controller, scenario.vehicle_ids)
    check_fleet(config.controller)  # every controller named can be found and imported
    n = len(scenario.vehicles)

    t0 = time.perf_counter()
    progress("strategy", 0, 1)
    strategy, note = compute_strategy(scenario, config)
    progress("strategy", 1, 1)
    timings["strategy_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("references", 0, n)
    references = solve_references(scenario, strategy, config.reference,
                                  progress=lambda done, total: progress("references", done, total))
    timings["references_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    plant = make_plant(scenario, config)
    trajectories = {v: r.reference for v, r in references.items()}
    steps = math.ceil(config.closed_loop.time_limit(trajectories) / config.mpc.tau - 1e-9)
    replan = replan_settings(config.reference, config.replan, _step_duration(references),
                             config.mpc.obstacle_margin(scenario.vehicle))
    replanners = {v: Replanner(scenario, strategy.of(v), replan, trajectories, config.replan)
                  for v in scenario.vehicle_ids}
    closed = run_closed_loop(scenario, trajectories, config.mpc, config.closed_loop, plant=plant,
                             progress=lambda k: progress("closed loop", k, steps), faults=config.faults,
                             replanners=replanners, controller=fleet)
    timings["closed_loop_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("audit", 0, 1)
    result = audit(closed.sub_times, closed.sub_states, closed.vehicle_ids, scenario, config.mpc.tau,
                   closed.contacts, config.audit, config.physics)
    progress("audit", 1, 1)
    timings["audit_s"] = time.perf_counter() - t0
    return RunOutcome(config, scenario, strategy, note, references, closed, result, timings)


# ---------------------------------------------------------------- files


CONTROLLER_FAULT_FILE = "controller_fault.txt"
"""The file of a run folder that holds the run's first controller fault and its traceback (when there was
one)."""
VERSION_KEY, SCENARIO_KEY = "rlcr_version", "scenario_definition"
"""The keys of `config.toml` besides RunConfig's: the rlcr that wrote it, and the scenario in full."""


def config_document(config: RunConfig, scenario: Scenario) -> dict:
    """The `config.toml` document: the rlcr version, every setting (`rlcr.core.config.config_to_table`) and
    the scenario itself."""
    return {VERSION_KEY: __version__, **config_to_table(config), SCENARIO_KEY: scenario_to_dict(scenario)}


def run_config_from_document(document: dict, source: str) -> tuple[RunConfig, Scenario | None]:
    """The settings and the scenario of a `config.toml` document, or of a hand-written part of one (any subset
    of its keys; the others keep RunConfig's defaults). The scenario is None when the document has no
    `scenario_definition`: the run then loads the `scenario` it names. ConfigError naming `source` and the key
    for unknown keys, wrong values and a `scenario` naming a built-in or random scenario other than the
    definition's."""
    check_keys(document, (VERSION_KEY, *(f.name for f in fields(RunConfig)), SCENARIO_KEY), source)
    version = document.get(VERSION_KEY, __version__)
    if not isinstance(version, str):
        raise ConfigError(f"{source}: {VERSION_KEY} must be a string, got {show(version)}")
    table = {k: v for k, v in document.items() if k not in (VERSION_KEY, SCENARIO_KEY)}
    if "controller" in table:
        table["controller"] = fleet_setting(table["controller"], source)
    config = config_from_table(RunConfig(), table, source)
    if SCENARIO_KEY not in document:
        return config, None
    scenario = scenario_from_dict(document[SCENARIO_KEY], f"{source}: {SCENARIO_KEY}")
    if "scenario" not in table:
        return replace(config, scenario=scenario.name), scenario
    named = config.scenario in BUILTIN_SCENARIOS or RANDOM_SCENARIO_NAME.fullmatch(config.scenario)
    if named and scenario.name != config.scenario:
        raise ConfigError(f"{source}: scenario = {show(config.scenario)} but {SCENARIO_KEY} is scenario "
                          f"{show(scenario.name)}; remove one of them")
    return config, scenario


def fleet_setting(value: object, source: str) -> object:
    """A `controller` setting as read from TOML: a fleet given as a table (`controller = {v0 = "mine",
    "*" = "dmpc"}`) as its text, anything else as it is (for `config_from_table` to check)."""
    if not isinstance(value, dict):
        return value
    if not value or not all(isinstance(k, str) and isinstance(n, str) for k, n in value.items()):
        raise ConfigError(f"{source}: controller must map vehicle ids to controller names, got {show(value)}")
    try:
        return fleet_text(value)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def read_run_config(path: str | Path) -> tuple[RunConfig, Scenario | None]:
    """`run_config_from_document` of a TOML file (a run folder's `config.toml`, or one written by hand), read
    within `rlcr.core.userfiles`' limits."""
    return run_config_from_document(read_config_file(path, "run config"), str(path))


def metrics(outcome: RunOutcome) -> dict:
    """The headline numbers of a run (`metrics.json`): plain JSON values, None where there is no value (see
    the module docstring)."""
    closed, result = outcome.closed_loop, outcome.audit
    solve = closed.solve_times()
    percentile = (lambda q: float(np.percentile(solve, q))) if solve.size else (lambda q: None)
    fallbacks = closed.fallbacks
    faults, misses = closed.controller_faults, closed.deadline_misses
    rtf, first = closed.real_time_factor, closed.first_fault
    return {
        "scenario": outcome.scenario.name,
        "success": bool(outcome.success),
        "status": closed.status,
        "controller": outcome.config.controller,
        "strategy_source": outcome.strategy_note,
        "strategy_lengths": outcome.strategy.lengths,
        "step_duration_s": _step_duration(outcome.references),
        "vehicles": {
            vid: {
                "reached": bool(closed.reached[vid]),
                "time_to_goal_s": closed.time_to_goal[vid],
                "reference_duration_s": float(outcome.references[vid].reference.duration),
                "reference_solve_s": float(outcome.references[vid].record.wall_s),
                "fallbacks": int(fallbacks.get(vid, 0)),
                "controller": closed.controllers.get(vid, DEFAULT_CONTROLLER),
                "controller_faults": int(faults.get(vid, 0)),
                "deadline_misses": int(misses.get(vid, 0)),
            }
            for vid in outcome.scenario.vehicle_ids
        },
        "min_distance_vehicle_vehicle_m": _finite_or_none(result.min_vehicle_vehicle),
        "min_distance_vehicle_obstacle_m": _finite_or_none(result.min_vehicle_obstacle),
        "intervals_below_d_min": result.violations,
        "contacts": result.contacts,
        "engines_max_disagreement_m": float(result.engine_max_disagreement),
        "solve_time_s": {"median": percentile(50), "p95": percentile(95), "p99": percentile(99),
                         "max": float(solve.max()) if solve.size else None, "count": int(solve.size)},
        "fallbacks": int(sum(fallbacks.values())),
        "controller_faults": int(sum(faults.values())),
        "first_controller_fault": None if first is None else first.text().splitlines()[0],
        "deadline_misses": int(sum(misses.values())),
        "real_time_factor": None if rtf is None else float(rtf),
        "plant": outcome.config.plant,
        "plant_model_mismatch_m": _mismatch(closed),
        "messages": closed.bus_counts,
        "timings_s": outcome.timings,
    }


def _step_duration(references: dict[str, ReferenceSolution]) -> float | None:
    """The clock the references share: seconds per strategy step (the paper's Ts, or the slower one needed);
    None when no vehicle takes a step."""
    steps = np.concatenate([np.diff(r.reference.step_times) for r in references.values()])
    return float(np.median(steps)) if steps.size else None


def _mismatch(closed: ClosedLoopResult) -> dict:
    """One-period-ahead position error of every vehicle's MPC prediction against the plant, max and RMS."""
    errors = closed.prediction_errors
    if not errors.size:
        return {"max": None, "rms": None, "per_vehicle_max": dict.fromkeys(closed.vehicle_ids)}
    return {"max": float(errors.max()), "rms": float(np.sqrt(np.mean(errors**2))),
            "per_vehicle_max": {v: float(e.max()) if e.size else None
                                for v, e in zip(closed.vehicle_ids, errors)}}


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def write_run(outcome: RunOutcome, out_dir: str | Path, progress: Progress = _no_progress,
              overwrite: bool = False) -> Path:
    """Write the run folder `out_dir`, whole or not at all; an existing run folder of rlcr's is replaced only
    with `overwrite`, any other non-empty folder is refused (RunFolderError). Returns the folder."""
    with RunFolderWriter(out_dir, overwrite) as writer:
        write_run_files(outcome, writer, progress)
    return writer.target


def write_run_files(outcome: RunOutcome, writer: RunFolderWriter, progress: Progress = _no_progress) -> None:
    """Write the run's files into `writer.folder`; the video and figures last, so that when one of them fails
    the folder is still put in place with the numbers (and the error raised)."""
    from rlcr.core.trajectory import Trajectories
    from rlcr.run.files import save_references, save_run_scenario, save_solve_records, save_trajectories
    from rlcr.run.report_page import write_run_page

    out = writer.folder
    config = outcome.config
    document = config_document(config, outcome.scenario)
    (out / "config.toml").write_text(tomli_w.dumps(document), encoding="utf-8")
    save_run_scenario(outcome.scenario, out)
    outcome.strategy.save(out / "strategy.json")
    save_references({v: r.reference for v, r in outcome.references.items()}, out / "references.npz")
    closed = outcome.closed_loop
    save_trajectories(Trajectories(t=closed.sub_times, states=closed.sub_states, inputs=closed.sub_inputs,
                                   vehicles=closed.vehicle_ids, control_period=config.mpc.tau,
                                   contacts=dict(closed.contacts)), out)
    save_solve_records(closed.records, out / "solves.csv", config.mpc.tau)
    outcome.audit.write(out / "audit.json")
    write_json(metrics(outcome), out / "metrics.json")
    if closed.first_fault is not None:
        (out / CONTROLLER_FAULT_FILE).write_text(closed.first_fault.text(), encoding="utf-8")
    try:
        try:
            _write_pictures(outcome, out, progress)
        finally:
            write_run_page(out)  # report.html last: it shows what the folder holds
    except Exception:
        writer.commit()
        raise


def _write_pictures(outcome: RunOutcome, out: Path, progress: Progress) -> None:
    config, closed = outcome.config, outcome.closed_loop
    if config.video:
        from rlcr.sim.render import Overlays, render_video

        progress("video", 0, 1)
        paths = tuple(r.reference.sample(np.arange(0.0, r.reference.duration, 0.1))[:, :2]
                      for r in outcome.references.values())
        try:
            render_video(outcome.scenario, closed.sub_times, closed.sub_states, out / "video.mp4",
                         overlays=Overlays(references=paths, prediction_times=closed.times[:-1],
                                           predictions=closed.predictions))
        except BaseException:
            (out / "video.mp4").unlink(missing_ok=True)  # no half-written video in a folder put in place
            raise
        progress("video", 1, 1)
    if config.figures:
        from rlcr.run.figures import write_run_figures

        progress("figures", 0, 1)
        write_run_figures(out)
        progress("figures", 1, 1)


def summary_table(outcome: RunOutcome) -> str:
    """The end-of-run table: one line per vehicle, then the safety and timing figures."""
    m = metrics(outcome)
    rows = [(f"{'vehicle':<8} {'steps':>5} {'reached':>8} {'time to goal':>13} {'ref solve':>10} "
             f"{'fallbacks':>9}")]
    for vid, v in m["vehicles"].items():
        ttg = f"{v['time_to_goal_s']:.1f} s" if v["time_to_goal_s"] is not None else "-"
        reached = "yes" if v["reached"] else "NO"
        rows.append(f"{vid:<8} {m['strategy_lengths'][vid]:>5} {reached:>8} {ttg:>13} "
                    f"{v['reference_solve_s']:>8.2f} s {v['fallbacks']:>9}")
    st, mismatch = m["solve_time_s"], m["plant_model_mismatch_m"]

    def scaled(x: float | None, unit: str, scale: float = 1.0, digits: int = 3) -> str:
        return "-" if x is None else f"{scale * x:.{digits}f} {unit}"

    rows += [
        (f"status: {m['status']}   success: {'yes' if m['success'] else 'NO'}   "
         f"strategy: {m['strategy_source']}"),
        (f"min distance (FCL, d_min {outcome.scenario.safety_distance} m): vehicle-vehicle "
         f"{scaled(m['min_distance_vehicle_vehicle_m'], 'm')}, vehicle-obstacle "
         f"{scaled(m['min_distance_vehicle_obstacle_m'], 'm')}; "
         f"intervals below d_min {m['intervals_below_d_min']}; contacts {m['contacts']}"),
        (f"plant-model mismatch (one period ahead): max {scaled(mismatch['max'], 'mm', 1e3, 1)}, "
         f"RMS {scaled(mismatch['rms'], 'mm', 1e3, 2)}"),
        (f"MPC solve time: median {scaled(st['median'], 'ms', 1e3, 1)}, "
         f"p95 {scaled(st['p95'], 'ms', 1e3, 1)}, p99 {scaled(st['p99'], 'ms', 1e3, 1)}, "
         f"max {scaled(st['max'], 'ms', 1e3, 1)} over {st['count']} solves; fallbacks {m['fallbacks']}"),
        (f"controller {m['controller']}: faults {m['controller_faults']}, deadline misses "
         f"{m['deadline_misses']}, real-time factor {scaled(m['real_time_factor'], '', digits=2).strip()}"),
    ]
    if m["first_controller_fault"]:
        rows.append(f"first controller fault: {m['first_controller_fault']} (controller_fault.txt)")
    return "\n".join(rows)
