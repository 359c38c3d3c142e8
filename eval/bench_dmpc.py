"""Benchmark: the distributed MPC on paper-4v, closed loop on the kinematic plant, beside the centralized MPC.

Strategy from the shipped policy (what `rlcr run` uses; `--strategy search`: the exact grid search, `both`:
one after the other), references from problem (9), then Algorithm 1's loop until every vehicle rests in its
target set (or deadlock / timeout), once with the MPC settings `--variant` and once more with `--compare`
(`none`: skip) on the same strategy and references. The variants:

- `default`: rlcr's MPC settings (MpcConfig()): IPOPT on just the OBCA pairs that can bind (pair_reach);
- `ipopt`: the MPC as it was before pair_reach: the paper's fixed program, every pair in every solve
  (pair_reach None), IPOPT with MUMPS, adaptive barrier updates and IPOPT's default refinement;
- `fatrop`: the default with FATROP in place of IPOPT.

Prints per run, per vehicle and overall the solve times as the control loop sees them (median, p95, p99,
max), iterations, OBCA pairs per solve and failures, the sampled clearances, and the centralized baseline's
solve times (IPOPT) over its first periods; ends with one JSON line: the figures of the first strategy with
`--variant`, the compared variant's as `<variant>_median_ms`, `_p95_ms`, `_p99_ms`, `_max_ms`, `_failures`,
`_success`, `_min_distance_m`, `_wall_s`, `_cpu_s` (the closed loop's wall and CPU seconds in this process:
on a busy machine the CPU time compares the variants better), and `speedup_median` (the compared variant's
median over `--variant`'s); with `both` every strategy's under `by_strategy`.

    .venv/bin/python eval/bench_dmpc.py [--scenario paper-4v] [--strategy policy|search|both] [--parallel]
                                        [--variant default|ipopt|fatrop] [--compare ipopt|default|fatrop|none]
                                        [--central-steps 40]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np

from rlcr.control.centralized import run_centralized
from rlcr.control.clearance import sampled_clearances
from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.output import HELD
from rlcr.planning.reference import solve_references
from rlcr.run import RunConfig, compute_strategy
from rlcr.scenario import Scenario, load_scenario
from rlcr.sim.kinematic import KinematicPlant

VARIANTS = {
    "default": MpcConfig(),
    "ipopt": replace(MpcConfig(), pair_reach=None,
                     solver=replace(MpcConfig().solver, mu_strategy="adaptive", min_refinement_steps=1)),
    "fatrop": replace(MpcConfig(), solver=replace(MpcConfig().solver, method="fatrop")),
}
"""The MPC settings a run can be benchmarked with (the module docstring says what each is)."""


def _stats(ms: np.ndarray) -> dict[str, float]:
    if len(ms) == 0:
        return {key: float("nan") for key in ("median_ms", "p95_ms", "p99_ms", "max_ms")}
    p50, p95, p99, top = np.percentile(ms, [50, 95, 99, 100])
    return {"median_ms": float(p50), "p95_ms": float(p95), "p99_ms": float(p99), "max_ms": float(top)}


def _line(name: str, ms: np.ndarray, iters: np.ndarray, failures: int) -> str:
    s = _stats(ms)
    return (f"  {name:8s} solves {len(ms):4d}  median {s['median_ms']:7.1f} ms  p95 {s['p95_ms']:7.1f}  "
            f"p99 {s['p99_ms']:7.1f}  max {s['max_ms']:7.1f}  iterations median {np.median(iters):4.0f} "
            f"max {iters.max(initial=0):4d}  failures {failures}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-4v")
    parser.add_argument("--strategy", choices=("policy", "search", "both"), default="policy",
                        help="where the strategy comes from, as in `rlcr run` (both: policy, then search)")
    parser.add_argument("--parallel", action="store_true", help="one process per vehicle")
    parser.add_argument("--max-time", type=float, default=90.0, help="simulated seconds before timeout")
    parser.add_argument("--central-steps", type=int, default=40,
                        help="periods of the centralized baseline (0: skip)")
    parser.add_argument("--variant", choices=tuple(VARIANTS), default="default",
                        help="the MPC settings whose figures the JSON line has first")
    parser.add_argument("--compare", choices=(*VARIANTS, "none"), default="ipopt",
                        help="a second variant on the same strategy")
    args = parser.parse_args()
    if args.compare == args.variant:
        parser.error(f"--compare {args.compare} is --variant itself")
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    scenario = load_scenario(args.scenario)
    sources = ("policy", "search") if args.strategy == "both" else (args.strategy,)
    summaries = {source: bench_strategy(scenario, source, args) for source in sources}
    first = summaries[sources[0]]
    print(json.dumps({**first, "by_strategy": summaries} if len(sources) > 1 else first))


def bench_strategy(scenario: Scenario, source: str, args: argparse.Namespace) -> dict:
    """The closed loops with `args.method` and `args.compare` (and the centralized baseline) with the strategy
    from `source`; its summary figures."""
    t0 = time.perf_counter()
    strategy, note = compute_strategy(scenario, RunConfig(scenario=args.scenario, strategy=source))
    solutions = solve_references(scenario, strategy, RunConfig().reference)
    references = {v: s.reference for v, s in solutions.items()}
    print(f"{scenario.name}, strategy from {note}: lengths {strategy.lengths}, strategy and references in "
          f"{time.perf_counter() - t0:.1f} s")
    base = MpcConfig()
    summary, result = bench_variant(scenario, references, args.variant, args)
    if args.compare != "none":
        other, _ = bench_variant(scenario, references, args.compare, args)
        keys = ("median_ms", "p95_ms", "p99_ms", "max_ms", "failures", "success", "min_distance_m", "wall_s",
                "cpu_s")
        summary.update({f"{args.compare}_{k}": other[k] for k in keys})
        summary["speedup_median"] = other["median_ms"] / summary["median_ms"]
        print(f"{args.compare} median / {args.variant} median: {summary['speedup_median']:.2f}")
    central = {}
    if args.central_steps > 0:
        t0 = time.perf_counter()
        # the same problem settings, but room to finish: the distributed caps would fail every central solve
        central_mpc = replace(base, solver=replace(base.solver, method="ipopt", max_wall_time=60.0,
                                                   max_iter=1000))
        cres = run_centralized(scenario, references, args.central_steps, central_mpc,
                               plant=KinematicPlant(scenario))
        cms = 1000 * cres.solve_times()
        first = [r for r in result.records if r.step < args.central_steps]
        dist_first = 1000 * np.array([r.wall_time for r in first])
        caps = central_mpc.solver
        print(f"centralized MPC (problem 3), first {args.central_steps} periods "
              f"({time.perf_counter() - t0:.0f} s wall, IPOPT caps {caps.max_iter} iterations / "
              f"{caps.max_wall_time:.0f} s):")
        print(_line("central", cms, np.array([r.iterations for r in cres.records]),
                    sum(not r.success for r in cres.records)))
        first_iterations = np.array([r.iterations for r in first])
        print(_line("dmpc", dist_first, first_iterations, sum(r.fallback for r in first))
              + f"  (same periods, per vehicle, {args.variant})")
        central = {f"central_{k}": v for k, v in _stats(cms).items()}
    return {**summary, "variant": args.variant, "strategy": source, "strategy_note": note, **central}


def bench_variant(scenario: Scenario, references: dict, variant: str, args: argparse.Namespace
                  ) -> tuple[dict, object]:
    """The distributed MPC's closed loop with the settings VARIANTS[variant]; its figures and the result."""
    mpc = VARIANTS[variant]
    t0, cpu0 = time.perf_counter(), time.process_time()
    loop = ClosedLoopConfig(max_time=args.max_time, parallel=args.parallel)
    result = run_closed_loop(scenario, references, mpc, loop, plant=KinematicPlant(scenario))
    run_s, cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    clear = sampled_clearances(scenario, result.sub_states)
    print(f"closed loop, {variant} (method {mpc.solver.method}, pair_reach {mpc.pair_reach}): "
          f"{result.status} after {result.times[-1]:.1f} s "
          f"simulated ({run_s:.0f} s wall, {cpu_s:.0f} s CPU in this process, "
          f"{'parallel' if args.parallel else 'sequential'}); "
          f"N={mpc.horizon}, tau={mpc.tau}, K={mpc.obstacle_slots} obstacle slots"
          + (f", linear solver {mpc.solver.linear_solver}" if mpc.solver.method == "ipopt" else ""))
    print(f"distributed MPC ({variant}), solve time as the loop sees it:")
    for v in result.vehicle_ids:
        recs = [r for r in result.records if r.vehicle_id == v]
        ttg = result.time_to_goal[v]
        iterations = np.array([r.iterations for r in recs])
        print(_line(v, 1000 * result.solve_times(v), iterations, result.fallbacks[v])
              + f"  reached {result.reached[v]} at {'-' if ttg is None else f'{ttg:.1f} s'}")
    all_ms = 1000 * result.solve_times()
    failures = sum(result.fallbacks.values())
    print(_line("all", all_ms, np.array([r.iterations for r in result.records]), failures))
    statuses: dict[str, int] = {}
    for r in result.records:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    pairs = np.array([r.pairs for r in result.records if r.status != HELD] or [0])  # periods that solved
    print(f"  statuses {statuses}; periods with more obstacles in reach than slots: "
          f"{sum(r.obstacle_overflow > 0 for r in result.records)}; OBCA pairs per solve: mean "
          f"{pairs.mean():.2f}, max {pairs.max()}")
    per_tau = mpc.tau / (result.sub_times[1] - result.sub_times[0])
    print(f"clearances sampled {len(result.sub_times) - 1} times ({per_tau:.0f} per tau), exact polygon "
          f"distance: vehicle-vehicle {clear.vehicle_vehicle:.4f} m at {clear.vehicle_vehicle_at}, "
          f"vehicle-obstacle {clear.vehicle_obstacle:.4f} m at {clear.vehicle_obstacle_at}, "
          f"geofence {clear.geofence:.4f} m (d_min {scenario.safety_distance} m)")
    summary = {**_stats(all_ms), "failures": failures, "success": result.success,
               "min_distance_m": float(clear.minimum), "vehicle_vehicle_m": float(clear.vehicle_vehicle),
               "vehicle_obstacle_m": float(clear.vehicle_obstacle), "status": result.status,
               "sim_time_s": float(result.times[-1]), "wall_s": run_s, "cpu_s": cpu_s,
               "pairs_mean": float(pairs.mean())}
    return summary, result


if __name__ == "__main__":
    main()
