"""The `rlcr` command line. Thin: parse, call the library, print.

User errors (bad files, bad values, unknown names) print one line `rlcr: error: ...` and exit 2; they never
show a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from rlcr.scenario import ScenarioError, check_scenario_file, load_scenario, save_scenario

# Exceptions that mean "the user asked for something that cannot be done", reported without a traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (ScenarioError, FileNotFoundError, PermissionError, IsADirectoryError)


class UserError(Exception):
    """An error in what the user asked for, worded for the user."""


def _cmd_scenario_check(args: argparse.Namespace) -> int:
    scenario, problems = check_scenario_file(args.file)
    if problems:
        print(f"{args.file}: {len(problems)} problem{'s' if len(problems) != 1 else ''}")
        for p in problems:
            print(f"  - {p}")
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
    s.add_argument("scenario", help="built-in name (paper-4v, paper-3v, paper-2v) or TOML file")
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


# Each entry adds one subcommand; stages of the pipeline add theirs here.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_scenario]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlcr", description="Multi-vehicle conflict resolution in tight spaces.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, *USER_ERRORS) as exc:
        print(f"rlcr: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rlcr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
