"""Reference solve time and IPOPT iterations per vehicle (target: at most 3 s each; the authors' code: 11 s).

On a scenario's strategy (exact search or the shipped policy, as `rlcr run` gets it), repeated, with medians;
and the exact body-obstacle distance of each reference sampled every 0.025 s (the authors' plan overlapped an
obstacle between nodes).

    .venv/bin/python eval/bench_reference.py [--scenario paper-4v] [--strategy search|policy] [--repeats 5]

Ends with one JSON line. The references are solved as `rlcr run` solves them (`solve_references`: shortest
strategy first, each keeping away from the earlier ones, on a shared clock slowed if a step needs it). Wall
time per vehicle is its whole `solve_reference` call (warm start, NLP construction, IPOPT, between-node checks
and any refinement solve).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

from rlcr.planning.reference import (
    ReferenceConfig,
    ReferenceSolveError,
    obstacle_clearance,
    solve_reference,
    solve_references,
)
from rlcr.run import RunConfig, compute_strategy
from rlcr.scenario import load_scenario

TARGET_S = 3.0
SAMPLE_DT = 0.025


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-4v")
    parser.add_argument("--strategy", choices=("search", "policy"), default="search")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    scenario = load_scenario(args.scenario)
    strategy, source = compute_strategy(scenario, RunConfig(scenario=args.scenario, strategy=args.strategy))
    config = ReferenceConfig()
    print(f"scenario {scenario.name}, strategy from {source}, steps {strategy.lengths}; "
          f"Ts {config.step_duration} s, {config.elements_per_step} elements/step, "
          f"Radau degree {config.degree}, shrink {config.shrink} m, d_min {scenario.safety_distance} m "
          f"+ node margin {config.obca_margin} m")

    wall: dict[str, list[float]] = {v: [] for v in scenario.vehicle_ids}
    solve: dict[str, list[float]] = {v: [] for v in scenario.vehicle_ids}
    iterations: dict[str, list[int]] = {v: [] for v in scenario.vehicle_ids}
    rounds: dict[str, int] = {}
    distance: dict[str, float] = {}
    for _ in range(args.repeats):
        solutions = solve_references(scenario, strategy, config)
        for vid, solution in solutions.items():
            record = solution.record
            wall[vid].append(record.wall_s)
            solve[vid].append(record.solve_s)
            iterations[vid].append(record.iterations)
            rounds[vid] = record.rounds
            distance[vid] = obstacle_clearance(solution.reference, scenario, SAMPLE_DT).distance

    records = {v: s.record for v, s in solutions.items()}
    step_duration = float(records[scenario.vehicle_ids[0]].step_durations[0])
    print(f"{'vehicle':>8} {'steps':>5} {'wall s':>7} {'ipopt s':>7} {'iters':>5} {'solves':>6} "
          f"{'min dist m':>10}  keeps away from")
    for vid in scenario.vehicle_ids:
        away = ", ".join(records[vid].yielded_to) or "-"
        alone = f" (solved alone: {records[vid].alone_because})" if records[vid].alone_because else ""
        print(f"{vid:>8} {strategy.lengths[vid]:>5} {statistics.median(wall[vid]):>7.2f} "
              f"{statistics.median(solve[vid]):>7.2f} {statistics.median(iterations[vid]):>5.0f} "
              f"{rounds[vid]:>6} {distance[vid]:>10.4f}  {away}{alone}")
    print(f"shared clock: {step_duration:g} s per strategy step")
    medians = {v: round(statistics.median(wall[v]), 3) for v in scenario.vehicle_ids}
    print(f"medians over {args.repeats} repeats; min dist: exact body-obstacle distance sampled every "
          f"{SAMPLE_DT} s")

    # the authors' 0.5 m shrink, once: which vehicles' strategies it makes infeasible
    authors_failures = {}
    for vid in scenario.vehicle_ids:
        try:
            solve_reference(scenario, strategy.of(vid), replace(config, shrink=0.5))
        except ReferenceSolveError as exc:
            authors_failures[vid] = exc.status
            print(f"with the authors' shrink 0.5 m: {exc}")

    summary = {
        "scenario": scenario.name,
        "strategy_source": source,
        "steps": strategy.lengths,
        "step_duration_s": step_duration,
        "yielded_to": {v: list(r.yielded_to) for v, r in records.items()},
        "repeats": args.repeats,
        "median_wall_s": medians,
        "max_median_wall_s": max(medians.values()),
        "median_ipopt_s": {v: round(statistics.median(solve[v]), 3) for v in scenario.vehicle_ids},
        "median_iterations": {v: statistics.median(iterations[v]) for v in scenario.vehicle_ids},
        "solves": rounds,
        "min_distance_m": {v: round(d, 5) for v, d in distance.items()},
        "overall_min_distance_m": round(min(distance.values()), 5),
        "d_min_m": scenario.safety_distance,
        "target_s": TARGET_S,
        "target_met": max(medians.values()) <= TARGET_S,
        "clearance_met": min(distance.values()) >= scenario.safety_distance - 1e-3,
        "failures_with_shrink_0.5": authors_failures,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
