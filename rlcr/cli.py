"""The `rlcr` command line. Thin: parse, call the library, print.

User errors (bad files, bad values, unknown names) print one line `rlcr: error: ...` and exit 2; they never
show a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from rlcr import __version__
from rlcr.core.errors import RlcrError
from rlcr.scenario import BUILTIN_SCENARIOS, check_scenario_file, load_scenario, save_scenario

SCENARIO_HELP = f"built-in name ({', '.join(BUILTIN_SCENARIOS)}) or TOML file"
CONTROLLER_HELP = ("what drives the vehicles: dmpc (the paper's MPC, default), tracking, replay, centralized,"
                   " an entry point (group rlcr.controllers), module:attribute, or per vehicle v0=NAME,*=...")
SHIELDED_HELP = ("roll the policy out with the shield: where the greedy joint step would bounce a vehicle or "
                 "repeat a joint state, vehicles of lower priority take their next-ranked actions by Q first")

# Errors of the operating system mean "the user asked for something that cannot be done here" (a missing file,
# a folder that cannot be written, a full disk); rlcr's own errors derive from RlcrError: both print one line.
USER_ERRORS: tuple[type[BaseException], ...] = (OSError,)


def one_line(text: str) -> str:
    """`text` on one line: characters that are not printable (a newline in a file name, say) as escapes."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class UserError(RlcrError):
    """An error in what the user asked for, worded for the user."""


# `rlcr scenario check` lists at most this many problems (a file of thousands of unknown keys has thousands).
MAX_LISTED_PROBLEMS = 100


def _cmd_scenario_check(args: argparse.Namespace) -> int:
    scenario, problems = check_scenario_file(args.file)
    if problems:
        print(f"{args.file}: {len(problems)} problem{'s' if len(problems) != 1 else ''}")
        for p in problems[:MAX_LISTED_PROBLEMS]:
            print(f"  - {p}")
        if len(problems) > MAX_LISTED_PROBLEMS:
            print(f"  ... and {len(problems) - MAX_LISTED_PROBLEMS} more")
        return 1
    print("ok")
    print(scenario.summary())
    return 0


def _cmd_scenario_show(args: argparse.Namespace) -> int:
    print(load_scenario(args.scenario).summary())
    return 0


def _cmd_scenario_export(args: argparse.Namespace) -> int:
    path = save_scenario(load_scenario(args.scenario), args.out)
    print(f"wrote {path}")
    return 0


def _cmd_scenario_random(args: argparse.Namespace) -> int:
    from rlcr.scenario import random_scenario

    path = save_scenario(random_scenario(args.vehicles, args.seed), args.out)
    print(f"wrote {path}")
    return 0


def _add_scenario(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenario", help="check, show, export or generate scenarios")
    ssub = p.add_subparsers(dest="action", required=True)
    c = ssub.add_parser("check", help="validate a scenario file: prints 'ok' and a summary, or every problem")
    c.add_argument("file")
    c.set_defaults(func=_cmd_scenario_check)
    s = ssub.add_parser("show", help="print a scenario's summary")
    s.add_argument("scenario", help=SCENARIO_HELP)
    s.set_defaults(func=_cmd_scenario_show)
    e = ssub.add_parser("export", help="write a scenario as TOML")
    e.add_argument("scenario")
    e.add_argument("--out", required=True)
    e.set_defaults(func=_cmd_scenario_export)
    r = ssub.add_parser("random", help="write a seeded random scenario as TOML")
    r.add_argument("--vehicles", type=int, default=4)
    r.add_argument("--seed", type=int, required=True)
    r.add_argument("--out", required=True)
    r.set_defaults(func=_cmd_scenario_random)


def _cmd_train(args: argparse.Namespace) -> int:
    from dataclasses import fields as dc_fields
    from pathlib import Path

    from rlcr.rl.config import ConfigError, DQNConfig, load_config
    from rlcr.rl.dqn import train
    from rlcr.rl.policy import ModelError

    out = Path(args.out)
    # before its config is read; a checkpoint.pt that is a folder, a pipe or no checkpoint is train's to tell
    if args.resume and not (out / "checkpoint.pt").exists():
        raise UserError(f"cannot resume: {out / 'checkpoint.pt'} does not exist")
    try:
        config_file = args.config or (out / "config.toml" if args.resume else None)
        base = load_config(config_file).to_dict() if config_file else {}
        base.update({f.name: getattr(args, f.name) for f in dc_fields(DQNConfig)
                     if getattr(args, f.name, None) is not None})
        config = DQNConfig.from_dict(base, "rlcr train")
        result = train(config, out, resume=args.resume, progress_bar=not args.no_progress)
    except (ConfigError, ModelError) as exc:
        raise UserError(str(exc)) from None
    print(f"trained {result.env_steps} env steps ({result.world_steps} world steps, {result.gradient_steps} "
          f"gradient steps) in {result.wall_time:.0f} s")
    for e in result.final_evals:
        print(f"  {e.summary()}")
    print(f"wrote {result.model_path}, {out / 'train.csv'}, {out / 'eval.csv'}, "
          f"{out / 'learning_curve.png'}, {out / 'checkpoint.pt'}, {out / 'config.toml'}")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    from dataclasses import fields as dc_fields

    from rlcr.rl.config import DQNConfig, field_help

    p = sub.add_parser("train", help="train the shared DQN policy on the grid world",
                       description="Train the shared DQN. Settings: defaults < --config FILE.toml < flags.")
    p.add_argument("--out", required=True, help="folder for the logs, curve, checkpoint, config and model")
    p.add_argument("--config", help="TOML file of DQNConfig fields")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUT/checkpoint.pt (config from OUT/config.toml unless --config is "
                        "given)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    for f in dc_fields(DQNConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("int", "float", "str"):
            kind = {"int": int, "float": float, "str": str}[f.type]
            p.add_argument(flag, dest=f.name, type=kind, default=None, help=field_help(f.name))
        elif f.type == "bool":
            p.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                           help=field_help(f.name))
    p.set_defaults(func=_cmd_train)


def _cmd_sim_export(args: argparse.Namespace) -> int:
    from rlcr.sim.mjcf import MjcfError, write_mjcf

    try:
        path = write_mjcf(load_scenario(args.scenario), args.out)
    except MjcfError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path}")
    return 0


def _add_sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the MuJoCo world of a scenario")
    ssub = p.add_subparsers(dest="action", required=True)
    e = ssub.add_parser("export", help="write the scenario's MJCF (loads in plain MuJoCo)")
    e.add_argument("scenario", help=SCENARIO_HELP)
    e.add_argument("--out", required=True, help="the .xml file to write")
    e.set_defaults(func=_cmd_sim_export)


def _cmd_audit(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rlcr.core.userfiles import RunFileError
    from rlcr.sim.render import check_gl_setting

    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise UserError(f"{args.run_dir} is not a run folder")
    check_gl_setting(video=False)  # before `import mujoco` reads MUJOCO_GL
    from rlcr.run.files import audit_run_dir

    out = _audit_out(run_dir, args.out)
    try:
        result = audit_run_dir(run_dir)
    except RunFileError as exc:
        raise UserError(str(exc)) from None
    result.write(out)
    print(result.summary())
    print(f"wrote {out}")
    return 0 if result.ok else 1


def _audit_out(run_dir, out: str | None):
    """The file `rlcr audit` writes: RUN_DIR/audit.json, or --out, a .json file in an existing folder. A file
    there already is replaced when it is an audit JSON of rlcr's or the audit.json of a run folder of rlcr's;
    anything else is refused, not overwritten."""
    from pathlib import Path

    from rlcr.audit import AUDIT_FILE, Audit
    from rlcr.core.userfiles import InputFileError
    from rlcr.run.files import folder_kind

    path = run_dir / AUDIT_FILE if out is None else Path(out)
    if path.suffix.lower() != ".json":
        raise UserError(f"--out must be a .json file, got {out}")
    if not path.parent.is_dir():
        raise UserError(f"folder {path.parent} does not exist")
    if out is None and folder_kind(run_dir) == "run" and not path.is_symlink():
        return path  # the run folder's own audit.json
    if path.exists() or path.is_symlink():
        try:
            Audit.read(path)
        except (InputFileError, ValueError):
            raise UserError(f"{path} exists and is not an audit JSON of rlcr's; it is not overwritten: "
                            f"remove it or choose another --out") from None
    return path


def _add_audit(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("audit", help="recompute the collision-margin audit of a saved run (FCL and MuJoCo)")
    p.add_argument("run_dir", help="a run folder with trajectories.npz and scenario.toml")
    p.add_argument("--out", help="the audit JSON to write, and nothing else (default RUN_DIR/audit.json); a "
                                 ".json file that is new or an earlier audit, never any other file")
    p.set_defaults(func=_cmd_audit)


def _write_picture(picture, path) -> None:
    import imageio.v3 as iio

    try:
        iio.imwrite(path, picture)
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc}") from None


def _checked_grid_args(args: argparse.Namespace) -> None:
    if args.pixels_per_cell < 1:
        raise UserError(f"--pixels-per-cell must be at least 1, got {args.pixels_per_cell}")
    if getattr(args, "steps", 1) < 1:
        raise UserError(f"--steps must be at least 1, got {args.steps}")
    if getattr(args, "strip", 1) < 1:
        raise UserError(f"--strip must be at least 1, got {args.strip}")


def _cmd_grid_render(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rlcr.grid.env import ParkingGridEnv
    from rlcr.grid.render import render_global

    _checked_grid_args(args)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UserError(f"--out must be a .png file, got {args.out}")
    if not out.parent.is_dir():
        raise UserError(f"folder {out.parent} does not exist")
    env = ParkingGridEnv(args.scenario)
    env.reset()
    _write_picture(render_global(env.frames(), args.pixels_per_cell), out)
    print(f"wrote {out}")
    return 0


def _cmd_grid_play(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from rlcr.grid.env import ParkingGridEnv
    from rlcr.grid.render import render_global

    _checked_grid_args(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out must be a folder, {out} is a file")
    out.mkdir(parents=True, exist_ok=True)
    env = ParkingGridEnv(args.scenario, max_steps=args.steps)
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    returns = dict.fromkeys(env.possible_agents, 0.0)
    reached: list[str] = []
    pictures = [render_global(env.frames(), args.pixels_per_cell)]
    while env.agents:
        _, rewards, terminations, _, _ = env.step({a: int(rng.integers(7)) for a in env.agents})
        for agent, r in rewards.items():
            returns[agent] += r
        reached += [a for a, done in terminations.items() if done]
        pictures.append(render_global(env.frames(), args.pixels_per_cell))
    for t, picture in enumerate(pictures):
        _write_picture(picture, out / f"step_{t:04d}.png")
    gap = np.full((pictures[0].shape[0], max(1, args.pixels_per_cell // 4), 3), 255, dtype=np.uint8)
    parts = [part for picture in pictures[:args.strip] for part in (picture, gap)][:-1]
    strip = np.concatenate(parts, axis=1)
    _write_picture(strip, out / "strip.png")
    print(f"{env.scenario.name}: {len(pictures) - 1} steps of random actions (seed {args.seed}); "
          f"reached: {', '.join(reached) or 'none'}")
    for agent, total in returns.items():
        print(f"  {agent}: return {total:.1f}")
    print(f"wrote {len(pictures)} pictures step_0000.png .. step_{len(pictures) - 1:04d}.png and strip.png "
          f"(first {min(args.strip, len(pictures))}) to {out}")
    return 0


def _add_grid(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grid", help="the discrete grid world of a scenario: pictures and random rollouts")
    gsub = p.add_subparsers(dest="action", required=True)
    r = gsub.add_parser("render", help="write the picture of the scenario's initial grid state")
    r.add_argument("scenario", help=SCENARIO_HELP)
    r.add_argument("--out", required=True, help="the .png file to write")
    r.add_argument("--pixels-per-cell", type=int, default=40, help="picture scale (default 40)")
    r.set_defaults(func=_cmd_grid_render)
    g = gsub.add_parser("play", help="roll the scenario with seeded random actions; a picture per step and a "
                                     "strip")
    g.add_argument("scenario", help=SCENARIO_HELP)
    g.add_argument("--out", required=True, help="folder for step_NNNN.png and strip.png")
    g.add_argument("--steps", type=int, default=20, help="at most this many steps (default 20)")
    g.add_argument("--seed", type=int, default=0, help="seed of the random actions (default 0)")
    g.add_argument("--pixels-per-cell", type=int, default=20, help="picture scale (default 20)")
    g.add_argument("--strip", type=int, default=12, help="pictures in strip.png, from the start (default 12)")
    g.set_defaults(func=_cmd_grid_play)


def _strategy_from_policy(scenario, model: str | None, shielded: bool):
    from pathlib import Path

    from rlcr.rl.policy import PAPER_MODEL, ModelError, load_policy
    from rlcr.strategy.rollout import rollout_strategy

    path = Path(model) if model else PAPER_MODEL
    try:
        policy = load_policy(path)
    except ModelError as exc:
        raise UserError(f"{exc} (--source search needs no model)") from None
    how = f"the policy {path}{', shielded' if shielded else ''}"
    return rollout_strategy(scenario, policy, shielded=shielded), how


def _cmd_strategy(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from rlcr.run import RunConfig
    from rlcr.run.figures import plot_strategy_steps
    from rlcr.strategy.core import StrategyError
    from rlcr.strategy.replay import body_conflicts, replay_strategy
    from rlcr.strategy.search import SearchConfig, search_strategy

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise UserError(f"--out must be a .json file, got {args.out}")
    if not out.parent.is_dir():
        raise UserError(f"folder {out.parent} does not exist")
    if args.model is not None and args.source != "policy":
        raise UserError("--model goes with --source policy only")
    if args.shielded and args.source != "policy":
        raise UserError("--shielded goes with --source policy only")
    if args.grid_rule and args.source != "search":
        raise UserError("--grid-rule goes with --source search only")
    scenario = load_scenario(args.scenario)
    start = time.perf_counter()
    try:
        if args.source == "search":
            search = SearchConfig() if args.grid_rule else RunConfig().search
            result = search_strategy(scenario, search)
            rule = "grid rule only" if args.grid_rule else f"bodies kept {search.body_gap} m apart"
            strategy, how = result.strategy, f"exact search, {rule} ({result.expanded} nodes expanded)"
        else:
            strategy, how = _strategy_from_policy(scenario, args.model, args.shielded)
        replay_strategy(scenario, strategy)  # whatever the source, the grid world must reproduce it
    except StrategyError as exc:
        raise UserError(str(exc)) from None
    seconds = time.perf_counter() - start
    strategy.save(out)
    picture = plot_strategy_steps(scenario, strategy, out.with_suffix(".png"))
    print(f"{scenario.name}: strategy from {how} in {seconds:.2f} s: makespan {strategy.makespan}, "
          f"total {strategy.total_steps} steps")
    for vid in scenario.vehicle_ids:
        print(f"  {vid}: L = {strategy.of(vid).n_steps}")
    gap = RunConfig().search.body_gap
    close = body_conflicts(scenario, strategy, gap)
    overlaps = sum(c.distance < 0 for c in close)
    print(f"nominal bodies closer than {gap} m: {len(close)} times ({overlaps} overlapping)"
          + (f", first at step {close[0].step}: {' and '.join(close[0].vehicles)}" if close else ""))
    print(f"wrote {out} and {picture}")
    return 0


def _add_strategy(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("strategy",
                       help="a scenario's strategy (per vehicle its grid cells per step) as JSON and PNG")
    p.add_argument("scenario", help=SCENARIO_HELP)
    p.add_argument("--out", required=True,
                   help="the .json file to write; the picture of the steps goes next to it (.png)")
    p.add_argument("--source", choices=("policy", "search"), default="policy",
                   help="roll out the trained policy (default) or run the exact joint search")
    p.add_argument("--model", help="model file for --source policy (default models/paper-4v.pt)")
    p.add_argument("--shielded", action="store_true", help=SHIELDED_HELP)
    p.add_argument("--grid-rule", action="store_true",
                   help="search under the grid world's collision rule only (the optimum the policy is "
                        "measured against); by default the search also keeps the bodies apart, as `rlcr run` "
                        "does")
    p.set_defaults(func=_cmd_strategy)


# Each entry adds one subcommand; stages of the pipeline add theirs here.
def _cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rlcr.core.config import read_config_file
    from rlcr.sim.render import check_gl_setting

    document = read_config_file(args.config, "run config") if args.config else {}
    video = not args.no_video and document.get("video", True) is not False
    check_gl_setting(video=video)  # before `import mujoco` reads MUJOCO_GL, and before the long work
    from rlcr.run import RunConfig, run, summary_table, write_run_files
    from rlcr.run.pipeline import run_config_from_document

    config, scenario = run_config_from_document(document, args.config) if args.config else (RunConfig(), None)
    config, scenario = _run_overrides(config, scenario, args)
    from rlcr.run.progress import StageBars

    bars = StageBars(enabled=not args.no_progress)
    with _writable_folder(args.out, args.overwrite) as writer, bars:
        outcome = run(config, progress=bars, scenario=scenario)
        write_run_files(outcome, writer, progress=bars)
    out = Path(args.out)
    print(summary_table(outcome))
    print(f"wrote {out}/ (config.toml, metrics.json, audit.json, trajectories.npz, references.npz, "
          f"strategy.json{', video.mp4' if config.video else ''}{', figures/' if config.figures else ''})")
    return 0 if outcome.success else 1


def _run_overrides(config, scenario, args: argparse.Namespace):
    """The run's settings and scenario with the options given on the command line in place of --config's (or
    the defaults'); a SCENARIO argument replaces the file's scenario_definition too."""
    from dataclasses import replace

    def given(*pairs) -> dict:
        return {name: tuple(v) if isinstance(v, list) else v for name, v in pairs if v is not None}

    values = given(("scenario", args.scenario), ("strategy", args.strategy), ("model", args.model),
                   ("plant", args.plant), ("shielded", args.shielded or None),
                   ("controller", args.controller), ("video", False if args.no_video else None),
                   ("figures", False if args.no_figures else None))
    faults = given(("drop_probability", args.drop_probability), ("delay_periods", args.delay_periods),
                   ("actuation_noise", args.actuation_noise), ("state_noise", args.state_noise),
                   ("seed", args.fault_seed))
    if args.silent:
        silent, _, when = args.silent.partition("@")
        try:
            faults.update(silent_vehicle=silent, silent_from=float(when) if when else 0.0)
        except ValueError:
            raise UserError(f"--silent takes VEHICLE or VEHICLE@SECONDS, got {args.silent!r}") from None
    if args.max_time is not None:
        values["closed_loop"] = replace(config.closed_loop, max_time=args.max_time)
    config = replace(config, **values, **({"faults": replace(config.faults, **faults)} if faults else {}))
    if config.shielded and config.strategy == "search":
        if args.config and not (args.shielded and args.strategy == "search"):
            raise UserError(f"{args.config}: shielded = true goes with strategy = \"policy\" only (with "
                            "--strategy or --shielded given, theirs)")
        raise UserError("--shielded goes with --strategy policy only")
    return config, None if args.scenario is not None else scenario


def _writable_folder(path: str, overwrite: bool = False, suite: bool = False):
    """The output folder of `rlcr run` (a RunFolderWriter) or `rlcr eval` (`suite`: a SuiteFolder), to use in
    a `with` block: entering it locks the folder and refuses one rlcr may not write (see rlcr.run.files)."""
    from rlcr.run.files import RunFolderWriter, SuiteFolder

    return SuiteFolder(path) if suite else RunFolderWriter(path, overwrite)


def _add_run(sub: argparse._SubParsersAction) -> None:
    from rlcr.sim import PLANTS
    from rlcr.strategy.core import STRATEGY_SOURCES

    p = sub.add_parser("run", help="Algorithm 1 end to end: strategy, references, distributed MPC, audit, "
                                   "video",
                       description="Run a scenario end to end and write a run folder (config, metrics, "
                                   "audit, trajectories, references, strategy, video, figures). Settings: "
                                   "defaults < --config FILE < the options given here (a SCENARIO argument "
                                   "replaces the file's scenario and its scenario_definition).")
    p.add_argument("scenario", nargs="?", default=None,
                   help="built-in name or TOML file (default: --config's, else paper-4v)")
    p.add_argument("--out", required=True,
                   help="run folder to write: a new or empty folder, or (with --overwrite) a run folder of "
                        "rlcr's, replaced as a whole; any other folder is refused. Written beside it and "
                        "renamed into place once complete")
    p.add_argument("--config", metavar="FILE",
                   help="TOML file of run settings: a run folder's config.toml (its scenario_definition is "
                        "run, so the run is reproduced even if the named scenario file changed) or any "
                        "subset of its keys written by hand, e.g. scenario = \"paper-2v\" and [mpc] horizon "
                        "= 20; file paths in it are relative to the current folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT when it holds a run already (everything in it is deleted)")
    p.add_argument("--plant", choices=PLANTS, help="simulator driven by the MPC (default mujoco)")
    p.add_argument("--controller", metavar="NAME", help=CONTROLLER_HELP)
    p.add_argument("--strategy", choices=STRATEGY_SOURCES,
                   help="strategy source: the shipped DQN policy (default) or the exact search")
    p.add_argument("--model", help="policy model file (default: the shipped paper-scenario model)")
    p.add_argument("--shielded", action="store_true", help=SHIELDED_HELP)
    p.add_argument("--max-time", type=float, help="simulated seconds before the closed loop times out")
    p.add_argument("--no-video", action="store_true", help="skip video.mp4")
    p.add_argument("--no-figures", action="store_true", help="skip figures/")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    f = p.add_argument_group("faults", "injected faults (rlcr.control.faults); none by default")
    f.add_argument("--drop-probability", type=float, metavar="P",
                   help="each prediction is lost for each receiver with probability P (default 0)")
    f.add_argument("--delay-periods", type=int, metavar="K",
                   help="predictions arrive K periods late (default 0)")
    f.add_argument("--silent", metavar="VEHICLE[@SECONDS]",
                   help="this vehicle stops broadcasting (from SECONDS)")
    f.add_argument("--actuation-noise", type=float, nargs=2, metavar=("ACCEL", "STEER_RATE"),
                   help="standard deviations of the input noise (m/s^2, rad/s; default 0 0)")
    f.add_argument("--state-noise", type=float, nargs=5, metavar=("X", "Y", "PSI", "V", "DELTA"),
                   help="standard deviations of the state-estimation noise (m, m, rad, m/s, rad; default 0)")
    f.add_argument("--fault-seed", type=int, help="seed of the fault draws (default 0)")
    p.set_defaults(func=_cmd_run)


def _cmd_eval(args: argparse.Namespace) -> int:
    from rlcr.evaluation.report import write_report
    from rlcr.evaluation.runner import run_suite
    from rlcr.evaluation.suite import load_suite, with_controllers, with_settings

    suite = with_settings(load_suite(args.suite), plant=args.plant, strategy=args.strategy)
    if args.controllers is not None:
        suite = with_controllers(suite, args.controllers)
    with _writable_folder(args.out, suite=True) as out:
        results = run_suite(suite, out, workers=args.workers, backend=args.backend,
                            ray_address=args.ray_address, progress=not args.no_progress)
        s = write_report(suite, results, out)
    st = s["solve_time_s"]
    rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f} %"
    print(f"suite {suite.name}: {s['scenarios']} scenarios, success {rate} ({s['completed']} completed, "
          f"{s['failed']} failed, {s['crashed']} crashed)")
    median, p99 = (("-" if st[q] is None else f"{1e3 * st[q]:.1f} ms") for q in ("median", "p99"))
    print(f"collisions (FCL) {s['collisions']}, intervals below d_min {s['intervals_below_d_min']}, contacts "
          f"{s['contacts']}, fallbacks {s['fallbacks']}; MPC solve median {median}, p99 {p99}")
    print(f"wrote {out}/ (metrics.csv, summary.md, summary.json, plots/, results/)")
    return 1 if s["crashed"] else 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    from rlcr.evaluation import BACKENDS, BUILTIN_SUITES
    from rlcr.sim import PLANTS
    from rlcr.strategy.core import STRATEGY_SOURCES

    p = sub.add_parser("eval", help="run an evaluation suite (many scenarios, faults) and write its report",
                       description="Run every scenario of a suite (crash-isolated, resumable: a rerun skips "
                                   "finished scenarios) and write metrics.csv, summary.md, summary.json and "
                                   "plots/. Exit 1 when a scenario crashed.")
    p.add_argument("suite", help=f"built-in suite ({', '.join(BUILTIN_SUITES)}) or suite TOML file")
    p.add_argument("--out", required=True,
                   help="report folder: new, empty or a suite's own (results/ inside it make reruns resume); "
                        "any other folder is refused")
    p.add_argument("--workers", type=int, default=1, help="scenarios run at once, one core each (default 1)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="local processes (default) or Ray")
    p.add_argument("--ray-address", help="Ray cluster to join (default: RAY_ADDRESS, else a local instance)")
    p.add_argument("--plant", choices=PLANTS, help="override the suite's plant")
    p.add_argument("--strategy", choices=STRATEGY_SOURCES, help="override the suite's strategy source")
    p.add_argument("--controllers", metavar="A,B,...",
                   help="run every scenario with each of these controllers and compare them (a fleet's "
                        "entries separated by ';': 'v0=mine;*=dmpc')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_eval)


SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_scenario, _add_train, _add_sim, _add_audit, _add_grid, _add_strategy, _add_run, _add_eval]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlcr",
                                     description="Multi-vehicle conflict resolution in tight spaces.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RlcrError as exc:
        print(f"rlcr: error: {one_line(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except USER_ERRORS as exc:
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        text = f"{exc.strerror}{where}" if exc.strerror else str(exc)
        print(f"rlcr: error: {one_line(text)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rlcr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
