r"""Progress of a suite that spans several sittings: the figures of the scenarios finished so far.

`rlcr eval` writes a suite's report once every scenario has run; a long suite (random-1000: hours of both
cores) is run in sittings, resuming each time. This reads the results stored in OUT/results/ whose settings
are today's (the same fingerprint `rlcr eval` resumes by), prints their figures, writes OUT/progress.md (the
commits that ran them, every unsuccessful scenario with its cause) and ends with one JSON line.

    .venv/bin/python eval/suite_progress.py --suite random-1000 --out eval/reports/random-1000
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rlcr.evaluation.report import summarize, unsuccessful_cause
from rlcr.evaluation.report_page import reference_times_text, stage_times_text
from rlcr.evaluation.runner import finished_part
from rlcr.evaluation.suite import load_suite


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", required=True, help="built-in suite or suite file")
    p.add_argument("--out", required=True, help="the suite's report folder (rlcr eval --out)")
    args = p.parse_args(argv)
    suite, out = load_suite(args.suite), Path(args.out)
    part, done = finished_part(suite, out)
    if not done:
        print(f"no finished results of suite {suite.name!r} with today's settings in {out / 'results'}",
              file=sys.stderr)
        return 1
    s = summarize(part, done)
    unsuccessful = [r for r in done if not (r["outcome"] == "completed" and r["metrics"]["success"])]
    vv, vo = s["min_distance_vehicle_vehicle_m"]["min"], s["min_distance_vehicle_obstacle_m"]["min"]
    finished = (f"{s['scenarios']} of {len(suite.jobs)} scenarios finished: {s['successes']} successful "
                f"({100 * s['success_rate']:.1f} %), {s['failed']} failed, {s['crashed']} crashed")
    audit = (f"FCL collision pairs {s['collisions']}, intervals below d_min {s['intervals_below_d_min']}, "
             f"contacts {s['contacts']}")
    status = ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items()))
    code = ", ".join(f"{k}: {v}" for k, v in s["code"].items())
    machines = ", ".join(f"{k}: {v}" for k, v in s["machines"].items())
    st, slow = s["solve_time_s"], s["slow_solves"]
    solves = (f"MPC solves: max {_ms(st['max'])}, p99 {_ms(st['p99'])} over {st['count']}; "
              f"{slow['over_0_5_s']} over 0.5 s, {slow['over_1_s']} over 1 s")
    lines = [finished, audit, f"min distance vehicle-vehicle {_m(vv)}, vehicle-obstacle {_m(vo)}",
             f"end status: {status}", solves, f"summed worker time {s['wall_s']:.0f} s; code: {code}",
             f"machines: {machines}",
             f"worker time in strategies / references / closed loops / audits: {stage_times_text(s)}",
             ("references by step duration (scenarios, all solves / kept references): "
              f"{reference_times_text(s)}")]
    for line in lines:
        print(line)
    text = [f"# {suite.name}: in progress ({s['scenarios']} of {len(suite.jobs)} scenarios)", "",
            (f"Figures of the results in `results/` whose settings are today's (`eval/suite_progress.py "
             f"--suite {args.suite}`):"), ""]
    text += [f"- {line}" for line in lines]
    text += ["", "Unsuccessful scenarios:" if unsuccessful else "Unsuccessful scenarios: none.", ""]
    text += [f"- `{r['key']}`: {unsuccessful_cause(r)}" for r in unsuccessful]
    resume = (f"To go on, run `rlcr eval {args.suite} --out {args.out}` (it skips finished scenarios); the "
              "report (summary.md, summary.json, plots/) is written when every scenario has run.")
    text += ["", resume, ""]
    (out / "progress.md").write_text("\n".join(text), encoding="utf-8")
    print(json.dumps({"bench": "suite_progress", "suite": suite.name, "finished": s["scenarios"],
                      "scenarios": len(suite.jobs), "success_rate": s["success_rate"],
                      "collisions": s["collisions"], "intervals_below_d_min": s["intervals_below_d_min"],
                      "contacts": s["contacts"], "crashed": s["crashed"], "code": s["code"],
                      "max_solve_s": st["max"], "slow_solves": slow,
                      "unsuccessful": [r["key"] for r in unsuccessful]}))
    return 0


def _m(x) -> str:
    return "-" if x is None else f"{x:.3f} m"


def _ms(x) -> str:
    return "-" if x is None else f"{1e3 * x:.0f} ms"


if __name__ == "__main__":
    sys.exit(main())
