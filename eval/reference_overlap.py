r"""How close the references of a scenario come to each other, every pair until the later of its two ends.

A reference that has ended holds its end pose, so a pair is checked until the later end: where the closest
distance is below d_min the closed loop must undo an overlap the references planned (a reference solved
alone, or, before 080706d, one that ended first and parked in an earlier one's way). Solves the strategy
(the exact search with the run's settings) and the references as `rlcr run` does, prints each reference's
record and each pair's closest distance, and ends with one JSON line.

    .venv/bin/python eval/reference_overlap.py random-3v-seed60000382 [--config run.toml]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from itertools import combinations

from rlcr.planning.reference import solve_references
from rlcr.planning.reference_checks import pair_clearance
from rlcr.run.pipeline import RunConfig, compute_strategy, read_run_config
from rlcr.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", help="built-in scenario name or scenario TOML file")
    p.add_argument("--config", help="run settings (TOML, as for rlcr run --config); default: rlcr run's, "
                                    "with the exact-search strategy")
    args = p.parse_args(argv)
    config = read_run_config(args.config)[0] if args.config else RunConfig()
    config = replace(config, scenario=args.scenario, strategy="search")
    scenario = load_scenario(args.scenario)
    strategy, note = compute_strategy(scenario, config)
    started = time.perf_counter()
    solutions = solve_references(scenario, strategy, config.reference)
    print(f"{scenario.name}: {note}, references in {time.perf_counter() - started:.1f} s")
    for vid, solution in solutions.items():
        record = solution.record
        alone = f", solved alone ({record.alone_because[:60]})" if record.alone_because else ""
        print(f"  {vid}: {solution.reference.duration:.1f} s, yields to {list(record.yielded_to)}{alone}")
    pairs = {}
    for a, b in combinations(solutions, 2):  # sampled every check_dt, as the references' own checks
        closest = pair_clearance(solutions[a].reference, solutions[b].reference, scenario.vehicle,
                                 config.reference.check_dt)
        pairs[f"{a}-{b}"] = {"distance_m": closest.distance, "time_s": closest.time}
        print(f"  {a}-{b}: closest {closest.distance:.3f} m at t = {closest.time:.2f} s")
    overlapping = sorted(k for k, v in pairs.items() if v["distance_m"] < scenario.safety_distance)
    print(json.dumps({"bench": "reference_overlap", "scenario": scenario.name, "pairs": pairs,
                      "below_d_min": overlapping}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
