r"""Fault sweep: a suite under each fault level (bus drops and delays, a silent vehicle, noise).

The levels: drops of 0, 10 and 30 %; delays of 1 and 3 periods; v0 falling silent; one noise level. Each
level is the suite with its [faults] replaced, run by rlcr's evaluation machinery into OUT/LEVEL/
(crash-isolated, resumable: a rerun skips finished scenarios); the table of success and FCL collisions per
level, for the levels run now and those already in OUT (each row says which commit ran it and the summed
worker time), goes to OUT/fault_sweep.md and, as one JSON line, to stdout. `--report-only` runs nothing and
also gives the figures of a level not finished, marked with how many of its scenarios have run.

    .venv/bin/python eval/fault_sweep.py --suite paper --plant kinematic --workers 2 \
        --out eval/reports/fault-sweep
    .venv/bin/python eval/fault_sweep.py --suite eval/suites/fault-random-30.toml \
        --levels none drop-30 delay-3 silent noise --workers 2 --out eval/reports/fault-sweep/random-30
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from rlcr.control.faults import FaultConfig
from rlcr.evaluation.report import summarize, write_report
from rlcr.evaluation.runner import finished_part, run_suite
from rlcr.evaluation.suite import Suite, load_suite

# One noise level: RTK-GNSS-grade estimates and actuators a few percent off their command.
NOISE = {"actuation_noise": (0.05, 0.02), "state_noise": (0.01, 0.01, 0.005, 0.02, 0.005)}
LEVELS: dict[str, dict] = {
    "none": {},
    "drop-10": {"drop_probability": 0.1},
    "drop-30": {"drop_probability": 0.3},
    "delay-1": {"delay_periods": 1},
    "delay-3": {"delay_periods": 3},
    # v0 (every scenario has one) stops broadcasting 2 s in, while the vehicles are still moving off: its
    # radio knows, so it brakes to rest and holds there; the others hold it within its reach (LinkConfig).
    "silent": {"silent_vehicle": "v0", "silent_from": 2.0},
    "noise": NOISE,
}


def with_faults(suite: Suite, level: str, settings: dict, seed: int) -> Suite:
    faults = FaultConfig(seed=seed, **settings)
    jobs = tuple(replace(j, config=replace(j.config, faults=faults)) for j in suite.jobs)
    return replace(suite, name=f"{suite.name}-{level}", jobs=jobs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="paper", help="built-in suite or suite file (default paper)")
    p.add_argument("--out", default="eval/reports/fault-sweep", help="report folder")
    p.add_argument("--plant", choices=("mujoco", "kinematic"), help="override the suite's plant")
    p.add_argument("--strategy", choices=("policy", "search"), help="override the suite's strategy source")
    p.add_argument("--levels", nargs="+", choices=tuple(LEVELS), default=tuple(LEVELS), help="levels to run")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0, help="seed of the fault draws")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: the table of the results OUT holds, a level not finished marked with "
                        "how many of its scenarios have run")
    args = p.parse_args(argv)

    base = load_suite(args.suite)
    overrides = {k: v for k, v in (("plant", args.plant), ("strategy", args.strategy)) if v is not None}
    if overrides:
        base = replace(base, jobs=tuple(replace(j, config=replace(j.config, **overrides)) for j in base.jobs))
    out = Path(args.out)
    summaries = {}
    for level in args.levels:
        suite = with_faults(base, level, LEVELS[level], args.seed)
        if args.report_only:
            part, results = finished_part(suite, out / level)
            if not results:
                continue
            if len(results) < len(suite.jobs):  # the figures of the scenarios run so far
                summaries[level] = summarize(part, results) | {"of": len(suite.jobs)}
                continue
        else:
            results = run_suite(suite, out / level, workers=args.workers)
        summaries[level] = write_report(suite, results, out / level)
        s = summaries[level]
        print(f"{level:8} success {_pct(s['success_rate'])}, collisions {s['collisions']}, "
              f"below d_min {s['intervals_below_d_min']}, contacts {s['contacts']}, "
              f"fallbacks {s['fallbacks']}", file=sys.stderr)
    for level in LEVELS:  # levels run before into OUT (by this or another commit: the table says which)
        stored = out / level / "summary.json"
        if level not in summaries and stored.is_file():
            summaries[level] = json.loads(stored.read_text(encoding="utf-8"))
    rows = [_row(level, summaries[level]) for level in LEVELS if level in summaries]
    table = [("| level | faults | scenarios | success | vehicles at goal | FCL collisions | "
              "intervals below d_min | contacts | fallbacks | stale solves | min veh-veh (m) | end status | "
              "worker s | code |"),
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        vv = r["min_distance_vehicle_vehicle_m"]
        run = r["scenarios"] if r["of"] is None else f"{r['scenarios']} of {r['of']} (not finished)"
        table.append(f"| {r['level']} | {_settings(r['faults'])} | {run} | {_pct(r['success_rate'])} | "
                     f"{r['reached']} of {r['vehicles']} | {r['collisions']} | "
                     f"{r['intervals_below_d_min']} | {r['contacts']} | {r['fallbacks']} | "
                     f"{r['stale_solves']} | "
                     f"{'-' if vv is None else f'{vv:.3f}'} | "
                     f"{', '.join(f'{k} {v}' for k, v in sorted(r['status'].items()))} | "
                     f"{r['wall_s']:.0f} | {', '.join(f'{k}: {v}' for k, v in r['code'].items())} |")
    plant = base.jobs[0].config.plant
    text = (f"# Fault sweep: suite `{base.name}`, plant `{plant}`, "
            f"strategy `{base.jobs[0].config.strategy}`, fault seed {args.seed}\n\n"
            + "\n".join(table) + "\n")
    out.mkdir(parents=True, exist_ok=True)
    (out / "fault_sweep.md").write_text(text, encoding="utf-8")
    print(text)
    print(json.dumps({"bench": "fault_sweep", "suite": base.name, "plant": plant, "levels": rows}))
    return 0


def _row(level: str, s: dict) -> dict:
    """A level's row from its suite summary (rlcr.evaluation.report.summarize)."""
    return {"level": level, "faults": LEVELS[level], "scenarios": s["scenarios"],
            "success_rate": s["success_rate"], "collisions": s["collisions"],
            "intervals_below_d_min": s["intervals_below_d_min"], "contacts": s["contacts"],
            "fallbacks": s["fallbacks"], "stale_solves": s["stale_solves"],
            "vehicles": s["time_to_goal_s"]["vehicles"], "reached": s["time_to_goal_s"]["reached"],
            "min_distance_vehicle_vehicle_m": s["min_distance_vehicle_vehicle_m"]["min"],
            "crashed": s["crashed"], "failed": s["failed"], "status": s["status"],
            "wall_s": s["wall_s"], "code": s["code"], "of": s.get("of")}


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _settings(faults: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in faults.items()) or "none"


if __name__ == "__main__":
    sys.exit(main())
