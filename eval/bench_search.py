"""Benchmark of the exact joint-space search: the paper scenarios and seeded random scenarios of 2-4 vehicles.

Prints per scenario the per-vehicle lengths, makespan, total steps, expanded nodes and the median wall time
over repeats; the last line is one JSON object with the figures. Target (issue 3): paper-4v under 10 s.

    .venv/bin/python eval/bench_search.py [--repeats 5] [--random-per-size 3]

Random scenarios are the first seeds from 0 on that have a strategy: `random_scenario` can place a car
north-south in the 2-cell aisle, where it cannot turn; those seeds are listed as skipped with the reason.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time

from rlcr.scenario import load_scenario, random_scenario
from rlcr.strategy.core import StrategyError
from rlcr.strategy.replay import replay_strategy
from rlcr.strategy.search import SearchResult, search_strategy


def timed(scenario, repeats: int) -> tuple[SearchResult, float]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = search_strategy(scenario)
        times.append(time.perf_counter() - start)
    return result, statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per scenario (median reported)")
    parser.add_argument("--random-per-size", type=int, default=3,
                        help="solvable random scenarios per vehicle count 2, 3 and 4")
    args = parser.parse_args()

    scenarios = [load_scenario(name) for name in ("paper-2v", "paper-3v", "paper-4v")]
    skipped = {}
    for n in (2, 3, 4):
        found = 0
        for seed in itertools.count():
            if found == args.random_per_size:
                break
            scenario = random_scenario(n, seed)
            try:
                search_strategy(scenario)
            except StrategyError as exc:
                skipped[scenario.name] = str(exc)
                continue
            scenarios.append(scenario)
            found += 1
    for name, reason in skipped.items():
        print(f"skipped {name}: {reason}")
    figures: dict = {"repeats": args.repeats, "skipped": sorted(skipped), "scenarios": {}}
    print(f"{'scenario':24s} {'lengths':28s} {'makespan':>8s} {'total':>5s} {'expanded':>9s} "
          f"{'median s':>9s}")
    for scenario in scenarios:
        result, seconds = timed(scenario, args.repeats)
        replay_strategy(scenario, result.strategy)  # every benchmarked strategy is also a checked one
        s = result.strategy
        lengths = [s.of(v).n_steps for v in scenario.vehicle_ids]
        print(f"{scenario.name:24s} {lengths!s:28s} {s.makespan:8d} {s.total_steps:5d} {result.expanded:9d} "
              f"{seconds:9.4f}")
        figures["scenarios"][scenario.name] = {"lengths": lengths, "makespan": s.makespan,
                                               "total": s.total_steps, "expanded": result.expanded,
                                               "seconds": round(seconds, 5)}
    paper = figures["scenarios"]["paper-4v"]
    figures["paper_4v_seconds"] = paper["seconds"]
    figures["paper_4v_lengths"] = paper["lengths"]
    figures["paper_4v_rl_lengths_in_paper"] = [10, 5, 6, 8]
    figures["max_seconds"] = max(v["seconds"] for v in figures["scenarios"].values())
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
