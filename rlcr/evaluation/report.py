"""The report of a suite: `metrics.csv` (one row per scenario), `summary.json`, `summary.md`, `plots/` and
`report.html` (all of it as one page, `rlcr.evaluation.report_page`).

Collisions are counted by FCL: `collisions` is the number of vehicle-vehicle and vehicle-obstacle pairs whose
signed distance went negative in some scenario; `intervals_below_d_min` counts the stretches any pair spent
closer than d_min; `contacts` are MuJoCo's (sampled poses and the plant's own). A scenario that failed or
crashed counts as not successful. Solve-time percentiles pool every MPC solve of every completed scenario.
`summary.json` is strict JSON: a figure over no values (no completed scenario, no solve) is null.

`summary.json` also holds the same figures per controller (`controllers`, keyed by the controller's name or
fleet); a suite that compares controllers gets them side by side in `summary.md` and in
`plots/controllers.png`. Controller faults and deadline misses are rlcr.control.harness's; the real-time
factor is each run's simulated time over the time its controllers took (the slowest per period).
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from pathlib import Path

import numpy as np

from rlcr.control.controllers import DEFAULT_CONTROLLER
from rlcr.core.provenance import label_of, machine_label_of
from rlcr.core.userfiles import write_json
from rlcr.evaluation.report_page import reference_times_text, stage_times_text, write_suite_page
from rlcr.evaluation.suite import Suite

CSV_COLUMNS = ("key", "controller", "outcome", "success", "status", "vehicles", "strategy_source",
               "policy_failed", "min_distance_vehicle_vehicle_m", "min_distance_vehicle_obstacle_m",
               "intervals_below_d_min", "collision_pairs", "contacts", "fallbacks", "step_duration_s",
               "max_time_to_goal_s", "solve_median_ms", "solve_p95_ms", "solve_max_ms", "solves",
               "stale_solves", "controller_faults", "deadline_misses", "real_time_factor", "messages_dropped",
               "messages_silenced", "wall_s", "error")
# rlcr.run.compute_strategy's note when the exact search stood in for a policy that failed
POLICY_FAILED = " (policy "
"""What a strategy note holds when the policy failed and the search stood in (rlcr.run.compute_strategy)."""


def policy_failed(note: str) -> bool:
    return POLICY_FAILED in note and " failed: " in note


def source_label(note: str) -> str:
    """A strategy note without the policy's failure message (that stays in each scenario's row)."""
    return note.split(" failed: ")[0] + " failed)" if policy_failed(note) else note


def _percentiles(values, qs=(50, 95, 99)) -> dict:
    values = np.asarray(values, dtype=float)
    if not values.size:
        return {**{("median" if q == 50 else f"p{q}"): None for q in qs}, "max": None, "count": 0}
    out = {("median" if q == 50 else f"p{q}"): float(np.percentile(values, q)) for q in qs}
    return {**out, "max": float(values.max()), "count": int(values.size)}


def scenario_row(result: dict) -> dict:
    """The CSV row of one scenario's result."""
    row = dict.fromkeys(CSV_COLUMNS, "")
    row |= {"key": result["key"], "controller": controller_of(result), "outcome": result["outcome"],
            "success": False,
            "wall_s": _round(result.get("wall_s"), 3),
            "error": (result.get("error") or "").splitlines()[0:1]}
    row["error"] = row["error"][0] if row["error"] else ""
    m = result.get("metrics")
    if m is None:
        return row
    ttg = [v["time_to_goal_s"] for v in m["vehicles"].values()]
    solve = m["solve_time_s"]
    messages = m.get("messages") or {}
    row |= {
        "success": m["success"], "status": m["status"], "vehicles": len(m["vehicles"]),
        "strategy_source": m["strategy_source"],
        "policy_failed": policy_failed(m["strategy_source"]),
        "min_distance_vehicle_vehicle_m": _round(m["min_distance_vehicle_vehicle_m"], 4),
        "min_distance_vehicle_obstacle_m": _round(m["min_distance_vehicle_obstacle_m"], 4),
        "intervals_below_d_min": m["intervals_below_d_min"], "collision_pairs": result["collision_pairs"],
        "contacts": m["contacts"], "fallbacks": m["fallbacks"],
        "step_duration_s": _round(m["step_duration_s"], 2),
        "max_time_to_goal_s": _round(max(ttg), 2) if None not in ttg else "",
        "solve_median_ms": _round(_ms(solve["median"]), 2), "solve_p95_ms": _round(_ms(solve["p95"]), 2),
        "solve_max_ms": _round(_ms(solve["max"]), 2), "solves": solve["count"],
        "stale_solves": result.get("stale_solves", 0),
        "controller_faults": m.get("controller_faults", 0), "deadline_misses": m.get("deadline_misses", 0),
        "real_time_factor": _round(m.get("real_time_factor"), 2),
        "messages_dropped": messages.get("dropped", 0), "messages_silenced": messages.get("silenced", 0),
    }
    return row


def controller_of(result: dict) -> str:
    """The controller (fleet) a scenario's result was run with; results from before RunConfig named
    controllers ran the default."""
    return result.get("controller") or (result.get("metrics") or {}).get("controller") or DEFAULT_CONTROLLER


def _ms(seconds):
    return None if seconds is None or not math.isfinite(seconds) else 1e3 * seconds


def _slow_solves(times) -> dict:
    """How many control periods' solves took more than half a period's second and more than a second (issue
    19: no period may take seconds)."""
    times = np.asarray(times, dtype=float)
    return {"over_0_5_s": int((times > 0.5).sum()), "over_1_s": int((times > 1.0).sum())}


def _round(x, digits):
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else round(x, digits)


def summarize(suite: Suite, results: list[dict]) -> dict:
    """`summary.json`: the suite's headline numbers (wall times and the code that ran it aside, a function of
    the suite alone)."""
    completed = [r for r in results if r["outcome"] == "completed"]
    ms = [r["metrics"] for r in completed]
    rows = [scenario_row(r) for r in results]
    times = [v["time_to_goal_s"] for m in ms for v in m["vehicles"].values()]
    reached = [t for t in times if t is not None]
    vv = [m["min_distance_vehicle_vehicle_m"] for m in ms if m["min_distance_vehicle_vehicle_m"] is not None]
    vo = [m["min_distance_vehicle_obstacle_m"] for m in ms
          if m["min_distance_vehicle_obstacle_m"] is not None]
    solve_times = [t for r in completed for t in r["solve_times_s"]]
    strategy_failures = [r["key"] for r in results if r["outcome"] == "failed"
                         and r.get("error", "").startswith("StrategyError")]
    outcomes = Counter(r["outcome"] for r in results)
    return {
        "suite": suite.name,
        "scenarios": len(results),
        "completed": outcomes["completed"], "failed": outcomes["failed"], "crashed": outcomes["crashed"],
        "successes": sum(m["success"] for m in ms),
        "success_rate": sum(m["success"] for m in ms) / len(results) if results else None,
        "collisions": sum(r["collision_pairs"] for r in completed),
        "scenarios_with_collisions": sum(r["collision_pairs"] > 0 for r in completed),
        "intervals_below_d_min": sum(m["intervals_below_d_min"] for m in ms),
        "scenarios_below_d_min": sum(m["intervals_below_d_min"] > 0 for m in ms),
        "contacts": sum(m["contacts"] for m in ms),
        "fallbacks": sum(m["fallbacks"] for m in ms),
        "solve_time_s": _percentiles(solve_times),
        "slow_solves": _slow_solves(solve_times),
        "time_to_goal_s": {**_percentiles(reached, (50, 95)), "vehicles": len(times),
                           "reached": len(reached)},
        "min_distance_vehicle_vehicle_m": _distribution(vv),
        "min_distance_vehicle_obstacle_m": _distribution(vo),
        "status": dict(Counter(m["status"] for m in ms)),
        "strategy_sources": dict(Counter(source_label(m["strategy_source"]) for m in ms)),
        "step_durations_s": {("-" if d is None else f"{d:g}"): k for d, k in
                             sorted(Counter(m["step_duration_s"] for m in ms).items(), key=_none_first)},
        "policy_failures": sum(row["policy_failed"] is True for row in rows),
        "strategy_failures": strategy_failures,
        "stale_solves": sum(r.get("stale_solves", 0) for r in completed),
        "messages": dict(sum((Counter(m.get("messages") or {}) for m in ms), Counter())),
        "failed_scenarios": {r["key"]: r["error"] for r in results if r["outcome"] != "completed"},
        "unsuccessful_scenarios": [r["key"] for r in completed if not r["metrics"]["success"]],
        "controller_faults": sum(m.get("controller_faults", 0) for m in ms),
        "deadline_misses": sum(m.get("deadline_misses", 0) for m in ms),
        "controllers": {name: compare_figures(group) for name, group in by_controller(results).items()},
        "wall_s": sum(r["wall_s"] or 0.0 for r in results),
        "worker_time_s": _worker_time(ms),
        "code": dict(Counter(label_of(r.get("code")) for r in results)),
        "machines": dict(Counter(machine_label_of(r.get("machine")) for r in results)),
        "unsuccessful_causes": {r["key"]: unsuccessful_cause(r) for r in completed
                                if not r["metrics"]["success"]},
    }


def _worker_time(ms: list[dict]) -> dict:
    """Where the completed scenarios' worker time went (s, summed): the pipeline's stages, and per step
    duration the references' time beside that of the final solve of each vehicle's reference (`kept_s`; the
    rest went to step durations and solve orders that were tried and not used)."""
    stages = {name: sum((m.get("timings_s") or {}).get(f"{name}_s", 0.0) for m in ms)
              for name in ("strategy", "references", "closed_loop", "audit")}
    by_duration: dict[str, dict] = {}
    for m in sorted(ms, key=lambda m: _none_first((m["step_duration_s"],))):
        kept = sum(v.get("reference_solve_s") or 0.0 for v in m["vehicles"].values())
        row = by_duration.setdefault("-" if m["step_duration_s"] is None else f"{m['step_duration_s']:g}",
                                     {"scenarios": 0, "references_s": 0.0, "kept_s": 0.0})
        row["scenarios"] += 1
        row["references_s"] += (m.get("timings_s") or {}).get("references_s", 0.0)
        row["kept_s"] += kept
    return {**stages, "references_by_step_duration": by_duration}


def unsuccessful_cause(result: dict) -> str:
    """Why a completed scenario was not a success: its end status, the vehicles that did not reach their
    goals (with their braking fallbacks, where the run had any: one whose controller failed period after
    period, not one that was merely blocked), and any breach of the audit (a run that reached every goal but
    came closer than d_min fails). A scenario that did not complete (failed or crashed) has no metrics: its
    outcome and the first line of its error."""
    if result["outcome"] != "completed":
        error = (result.get("error") or "").strip()
        return f"{result['outcome']}: {error.splitlines()[0] if error else 'no error recorded'}"
    m = result["metrics"]
    missed = [v + (f" ({row['fallbacks']} fallbacks)" if row.get("fallbacks") else "")
              for v, row in sorted(m["vehicles"].items()) if not row["reached"]]
    breaches = [f"{n} {what}" for n, what in ((result.get("collision_pairs", 0), "FCL collision pairs"),
                                              (m["intervals_below_d_min"], "intervals below d_min"),
                                              (m["contacts"], "contacts")) if n]
    return "; ".join([f"status {m['status']}",
                      f"not at the goal: {', '.join(missed)}" if missed else "every vehicle reached its goal",
                      *breaches])


def by_controller(results: list[dict]) -> dict[str, list[dict]]:
    """The results grouped by controller, in the order the controllers first appear."""
    groups: dict[str, list[dict]] = {}
    for r in results:
        groups.setdefault(controller_of(r), []).append(r)
    return groups


def compare_figures(results: list[dict]) -> dict:
    """One controller's figures for the comparison: success, FCL collisions, intervals below d_min, contacts,
    minimum margins, time to goal, solve-time percentiles, deadline misses, controller faults, real-time
    factor."""
    completed = [r for r in results if r["outcome"] == "completed"]
    ms = [r["metrics"] for r in completed]
    reached = [v["time_to_goal_s"] for m in ms for v in m["vehicles"].values()
               if v["time_to_goal_s"] is not None]
    rtf = [m["real_time_factor"] for m in ms if m.get("real_time_factor") is not None]
    return {
        "scenarios": len(results), "completed": len(completed),
        "successes": sum(m["success"] for m in ms),
        "success_rate": sum(m["success"] for m in ms) / len(results) if results else None,
        "collisions": sum(r["collision_pairs"] for r in completed),
        "scenarios_with_collisions": sum(r["collision_pairs"] > 0 for r in completed),
        "intervals_below_d_min": sum(m["intervals_below_d_min"] for m in ms),
        "contacts": sum(m["contacts"] for m in ms),
        "min_distance_vehicle_vehicle_m": _least(m["min_distance_vehicle_vehicle_m"] for m in ms),
        "min_distance_vehicle_obstacle_m": _least(m["min_distance_vehicle_obstacle_m"] for m in ms),
        "time_to_goal_s": {**_percentiles(reached, (50, 95)), "reached": len(reached),
                           "vehicles": sum(len(m["vehicles"]) for m in ms)},
        "solve_time_s": _percentiles([t for r in completed for t in r["solve_times_s"]]),
        "deadline_misses": sum(m.get("deadline_misses", 0) for m in ms),
        "controller_faults": sum(m.get("controller_faults", 0) for m in ms),
        "fallbacks": sum(m["fallbacks"] for m in ms),
        "real_time_factor": {"min": min(rtf), "median": float(np.median(rtf))} if rtf else
                            {"min": None, "median": None},
    }


def _least(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(min(values)) if values else None


def _none_first(item: tuple) -> tuple:
    return (item[0] is not None, item[0] or 0.0)


def _distribution(values) -> dict:
    values = np.asarray(values, dtype=float)
    if not values.size:
        return {"min": None, "p5": None, "median": None, "count": 0}
    return {"min": float(values.min()), "p5": float(np.percentile(values, 5)),
            "median": float(np.median(values)), "count": int(values.size)}


def write_report(suite: Suite, results: list[dict], out_dir: str | Path) -> dict:
    """Write metrics.csv, summary.json, summary.md, plots/*.png, suite.toml and report.html; return the
    summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "suite.toml").write_text(suite.text, encoding="utf-8")
    with (out / "metrics.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(scenario_row(r) for r in results)
    summary = summarize(suite, results)
    write_json(summary, out / "summary.json")
    plots = write_plots(results, out / "plots")
    (out / "summary.md").write_text(summary_markdown(suite, summary, results, plots, out), encoding="utf-8")
    write_suite_page(out, suite)  # report.html last: it shows the files above
    return summary


def _fmt(x, scale=1.0, digits=3, unit="") -> str:
    return "-" if x is None else f"{scale * x:.{digits}f}{unit}"


def summary_markdown(suite: Suite, s: dict, results: list[dict], plots: list[Path], out: Path) -> str:
    st, ttg = s["solve_time_s"], s["time_to_goal_s"]
    vv, vo = s["min_distance_vehicle_vehicle_m"], s["min_distance_vehicle_obstacle_m"]
    config = suite.jobs[0].config
    faults = config.faults
    compared = len(s["controllers"]) > 1 or bool(suite.controllers)
    controllers = ", ".join(f"`{c}`" for c in s["controllers"])
    lines = [
        f"# Suite `{suite.name}`", "", suite.description, "",
        (f"{s['scenarios']} {'runs' if compared else 'scenarios'}; plant `{config.plant}`, strategy "
         f"`{config.strategy}`, controller{'s' if len(s['controllers']) > 1 else ''} {controllers}"
         f"{', faults ' + str(faults) if faults.any else ', no faults'}."), "",
        *(comparison_markdown(s["controllers"], plots) if compared else []),
        "| figure | value |", "| --- | --- |",
        (f"| success rate | {_fmt(s['success_rate'], 100, 1, ' %')} "
         f"({s['successes']} of {s['scenarios']}) |"),
        f"| completed / failed / crashed | {s['completed']} / {s['failed']} / {s['crashed']} |",
        f"| end status | {', '.join(f'{k} {v}' for k, v in sorted(s['status'].items())) or '-'} |",
        (f"| collisions (FCL pairs with negative distance) | {s['collisions']} in "
         f"{s['scenarios_with_collisions']} scenarios |"),
        (f"| intervals below d_min (FCL) | {s['intervals_below_d_min']} in {s['scenarios_below_d_min']} "
         f"scenarios |"),
        f"| contacts (MuJoCo) | {s['contacts']} |",
        (f"| min distance vehicle-vehicle: min / p5 / median | {_fmt(vv['min'])} / {_fmt(vv['p5'])} / "
         f"{_fmt(vv['median'])} m |"),
        (f"| min distance vehicle-obstacle: min / p5 / median | {_fmt(vo['min'])} / {_fmt(vo['p5'])} / "
         f"{_fmt(vo['median'])} m |"),
        (f"| time to goal: median / p95 / max | {_fmt(ttg['median'], 1, 1)} / {_fmt(ttg['p95'], 1, 1)} / "
         f"{_fmt(ttg['max'], 1, 1)} s ({ttg['reached']} of {ttg['vehicles']} vehicles reached) |"),
        (f"| MPC solve time: median / p95 / p99 / max | {_fmt(st['median'], 1e3, 1)} / "
         f"{_fmt(st['p95'], 1e3, 1)} / {_fmt(st['p99'], 1e3, 1)} / {_fmt(st['max'], 1e3, 1)} ms over "
         f"{st['count']} solves |"),
        (f"| MPC solves over 0.5 s / over 1 s (periods) | {s['slow_solves']['over_0_5_s']} / "
         f"{s['slow_solves']['over_1_s']} |"),
        f"| braking fallbacks | {s['fallbacks']} |",
        (f"| controller faults / deadline misses (periods) | {s['controller_faults']} / "
         f"{s['deadline_misses']} |"),
        f"| stale predictions used (solves) | {s['stale_solves']} |",
        (f"| messages delivered / dropped / silenced | {s['messages'].get('delivered', '-')} / "
         f"{s['messages'].get('dropped', '-')} / {s['messages'].get('silenced', '-')} |"),
        (f"| step duration (s per strategy step): scenarios | "
         f"{'; '.join(f'{k}: {v}' for k, v in s['step_durations_s'].items()) or '-'} |"),
        (f"| strategy sources | "
         f"{'; '.join(f'{k}: {v}' for k, v in sorted(s['strategy_sources'].items())) or '-'} |"),
        f"| policy failures (search stood in) | {s['policy_failures']} |",
        f"| strategy failures | {len(s['strategy_failures'])} |",
        f"| worker wall time (sum) | {s['wall_s']:.0f} s |",
        f"| worker time: strategies / references / closed loops / audits (sum) | {stage_times_text(s)} |",
        ("| references' time by step duration: scenarios, all solves / kept references | "
         f"{reference_times_text(s)} |"),
        f"| code that ran the scenarios | {'; '.join(f'{k}: {v}' for k, v in sorted(s['code'].items()))} |",
        f"| machines that ran them | {'; '.join(f'{k}: {v}' for k, v in sorted(s['machines'].items()))} |",
        "",
        "## Scenarios", "",
        ("| scenario | outcome | success | status | min veh-veh (m) | min veh-obs (m) | below d_min | "
         "contacts | fallbacks | max time to goal (s) |"),
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        row = scenario_row(r)
        lines.append(f"| {row['key']} | {row['outcome']} | {'yes' if row['success'] else 'no'} | "
                     f"{row['status'] or '-'} | "
                     f"{row['min_distance_vehicle_vehicle_m']} | {row['min_distance_vehicle_obstacle_m']} | "
                     f"{row['intervals_below_d_min']} | {row['contacts']} | {row['fallbacks']} | "
                     f"{row['max_time_to_goal_s']} |")
    if s["unsuccessful_causes"]:
        lines += ["", "## Unsuccessful", ""]
        lines += [f"- `{k}`: {cause}" for k, cause in s["unsuccessful_causes"].items()]
    if s["failed_scenarios"]:
        lines += ["", "## Failed and crashed", ""]
        lines += [f"- `{k}`: {e.splitlines()[0] if e else '-'}" for k, e in s["failed_scenarios"].items()]
        lines += ["", f"Tracebacks of crashes are in `{out.name}/results/KEY.json`."]
    if plots:
        lines += ["", "## Distributions", ""] + [f"![{p.stem}](plots/{p.name})" for p in plots
                                                  if p.name != COMPARISON_PLOT]
    return "\n".join(lines) + "\n"


COMPARISON_PLOT = "controllers.png"


def comparison_markdown(controllers: dict[str, dict], plots: list[Path]) -> list[str]:
    """The side-by-side table of the controllers (summary.json's `controllers`), and its plot."""
    lines = [
        "## Controllers", "",
        ("| controller | success | collisions (FCL pairs) | intervals below d_min | contacts | "
         "min veh-veh / veh-obs (m) | time to goal median / max (s), reached | "
         "solve time median / p95 / p99 / max (ms) | deadline misses | controller faults | "
         "real-time factor min / median |"),
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, c in controllers.items():
        st, ttg, rtf = c["solve_time_s"], c["time_to_goal_s"], c["real_time_factor"]
        lines.append(
            f"| `{name}` | {c['successes']} of {c['scenarios']} | {c['collisions']} | "
            f"{c['intervals_below_d_min']} | {c['contacts']} | "
            f"{_fmt(c['min_distance_vehicle_vehicle_m'])} / {_fmt(c['min_distance_vehicle_obstacle_m'])} | "
            f"{_fmt(ttg['median'], 1, 1)} / {_fmt(ttg['max'], 1, 1)}, "
            f"{ttg['reached']} of {ttg['vehicles']} | "
            f"{_fmt(st['median'], 1e3, 1)} / {_fmt(st['p95'], 1e3, 1)} / {_fmt(st['p99'], 1e3, 1)} / "
            f"{_fmt(st['max'], 1e3, 1)} | {c['deadline_misses']} | {c['controller_faults']} | "
            f"{_fmt(rtf['min'], 1, 2)} / {_fmt(rtf['median'], 1, 2)} |")
    lines += ["", ("Collisions are FCL pairs whose signed distance went negative; the solve time is each "
                   "controller step's own record (the centralized MPC's is the whole fleet's problem); a "
                   "deadline miss is a step longer than the control period; the real-time factor is "
                   "simulated time over the time the controllers took, the slowest per period.")]
    if any(p.name == COMPARISON_PLOT for p in plots):
        lines += ["", f"![controllers](plots/{COMPARISON_PLOT})"]
    return [*lines, ""]


def write_plots(results: list[dict], folder: Path) -> list[Path]:
    """Histograms of the margins, times to goal and solve times of the completed scenarios."""
    from matplotlib.figure import Figure

    folder.mkdir(parents=True, exist_ok=True)
    ms = [r["metrics"] for r in results if r["outcome"] == "completed"]
    paths = []

    def save(fig, name):
        path = folder / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        paths.append(path)

    fig = Figure(figsize=(8, 3.2))
    for ax, key, title in zip(fig.subplots(1, 2),
                              ("min_distance_vehicle_vehicle_m", "min_distance_vehicle_obstacle_m"),
                              ("vehicle-vehicle", "vehicle-obstacle")):
        values = [m[key] for m in ms if m[key] is not None]
        ax.hist(values, bins=20, color="tab:blue")
        for d_min in sorted({r["d_min"] for r in results if r["outcome"] == "completed"}):
            ax.axvline(d_min, color="tab:red", ls="--", label=f"d_min {d_min} m")
        ax.set(title=f"min distance {title} (FCL)", xlabel="m", ylabel="scenarios")
        if values:
            ax.legend()
    save(fig, "margins.png")

    fig = Figure(figsize=(5, 3.2))
    ax = fig.subplots()
    ax.hist([v["time_to_goal_s"] for m in ms for v in m["vehicles"].values()
             if v["time_to_goal_s"] is not None], bins=20, color="tab:green")
    ax.set(title="time to goal", xlabel="s", ylabel="vehicles")
    save(fig, "time_to_goal.png")

    fig = Figure(figsize=(5, 3.2))
    ax = fig.subplots()
    solves = np.array([t for r in results if r["outcome"] == "completed" for t in r["solve_times_s"]]) * 1e3
    if solves.size:
        ax.hist(solves, bins=np.geomspace(max(solves.min(), 1e-2), max(solves.max(), 1e-1), 40),
                color="tab:purple")
        ax.set_xscale("log")
        for q, ls in ((50, "-"), (95, "--"), (99, ":")):
            ax.axvline(np.percentile(solves, q), color="k", ls=ls, label=f"p{q}")
        ax.legend()
    ax.set(title="MPC solve time", xlabel="ms", ylabel="solves")
    save(fig, "solve_times.png")
    groups = by_controller(results)
    if len(groups) > 1:
        save(_comparison_figure({name: compare_figures(group) for name, group in groups.items()}),
             COMPARISON_PLOT)
    return paths


def _comparison_figure(controllers: dict[str, dict]):
    """Bars per controller: success rate, minimum margins, solve time percentiles, time to goal."""
    from matplotlib.figure import Figure

    names = list(controllers)
    x = np.arange(len(names))
    fig = Figure(figsize=(11, 6.4))
    (success, margins), (solves, goal) = fig.subplots(2, 2)

    def values(get) -> np.ndarray:
        return np.array([np.nan if get(c) is None else get(c) for c in controllers.values()], dtype=float)

    success.bar(x, 100 * values(lambda c: c["success_rate"]), color="tab:green")
    success.set(title="success (all arrived, no interval below d_min)", ylabel="% of scenarios",
                ylim=(0, 105))
    for offset, key, label in ((-0.2, "min_distance_vehicle_vehicle_m", "vehicle-vehicle"),
                               (0.2, "min_distance_vehicle_obstacle_m", "vehicle-obstacle")):
        margins.bar(x + offset, values(lambda c, key=key: c[key]), width=0.4, label=label)
    margins.axhline(0.0, color="k", lw=0.8)
    margins.set(title="smallest distance over the scenarios (FCL)", ylabel="m")
    margins.legend(fontsize="small")
    for offset, q in ((-0.27, "median"), (0.0, "p95"), (0.27, "max")):
        solves.bar(x + offset, 1e3 * values(lambda c, q=q: c["solve_time_s"][q]), width=0.27, label=q)
    solves.set_yscale("log")
    solves.set(title="controller step (solve) time", ylabel="ms")
    solves.legend(fontsize="small")
    for offset, q in ((-0.2, "median"), (0.2, "max")):
        goal.bar(x + offset, values(lambda c, q=q: c["time_to_goal_s"][q]), width=0.4, label=q)
    goal.set(title="time to goal (vehicles that arrived)", ylabel="s")
    goal.legend(fontsize="small")
    for ax in (success, margins, solves, goal):
        ax.set_xticks(x, names, rotation=15, fontsize="small")
    return fig
