"""The generalist policy on held-out random scenarios: success rate and extra steps over the exact search.

    .venv/bin/python eval/eval_policy.py [--model models/generalist.pt] [--n 200] [--no-search]
                                         [--validation | --first-seed SEED]

Scenarios: `random_scenario(n_vehicles, seed)` with n_vehicles = 2, 3, 4, 2, 3, 4, ... and seeds
HELD_OUT_SEED_START + k (10_000_000 + k) for k = 0..n-1. Training draws its random scenarios with seeds below
TRAIN_SEED_BOUND (1_000_000) only, so none of these was seen in training. `--validation` uses seeds
VALIDATION_SEED_START + k (30_000_000 + k) instead, for tuning and model selection, so that the held-out seeds
judge only the model finally chosen.

Per scenario the policy is rolled out for all vehicles (`rlcr.strategy.rollout`), greedily and then with the
shield (`shielded`: where the greedy joint step would bounce a vehicle or repeat a joint state, vehicles of
lower priority take their next-ranked actions by Q first); it succeeds when every vehicle reaches its goal and
the strategy replays without a bounce. On the scenarios it solves, the exact search (`rlcr.strategy.search`:
minimum makespan, then minimum total steps) gives the optimum; we print the mean extra total steps (sum over
vehicles of L) and the mean extra makespan. Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from rlcr.rl.config import HELD_OUT_SEED_START, TRAIN_SEED_BOUND, VALIDATION_SEED_START
from rlcr.rl.evaluate import greedy_evaluation
from rlcr.rl.policy import GENERALIST_MODEL, load_policy
from rlcr.scenario import random_scenario


def held_out_scenarios(n: int, first_seed: int = HELD_OUT_SEED_START):
    for k in range(n):
        yield random_scenario(2 + k % 3, first_seed + k)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(GENERALIST_MODEL))
    parser.add_argument("--n", type=int, default=200, help="number of held-out scenarios")
    parser.add_argument("--no-search", action="store_true", help="skip the optimality gap")
    parser.add_argument("--validation", action="store_true",
                        help=f"the validation seeds from {VALIDATION_SEED_START} instead of the held-out "
                             f"ones")
    parser.add_argument("--first-seed", type=int,
                        help="seeds from this one instead (a fresh range for a check; must not reach the "
                             f"training seeds below {TRAIN_SEED_BOUND})")
    args = parser.parse_args(argv)
    if args.first_seed is not None and (args.validation or args.first_seed < TRAIN_SEED_BOUND):
        parser.error("--first-seed goes without --validation and must be >= the training seed bound")
    first_seed = VALIDATION_SEED_START if args.validation else HELD_OUT_SEED_START
    if args.first_seed is not None:
        first_seed = args.first_seed
    if HELD_OUT_SEED_START < TRAIN_SEED_BOUND:
        raise SystemExit("held-out seeds overlap the training seeds")
    policy = load_policy(args.model)
    from rlcr.strategy.core import StrategyError
    from rlcr.strategy.search import search_strategy

    scenarios = list(held_out_scenarios(args.n, first_seed))
    optima: dict[str, object] = {}  # scenario name -> the search's strategy, or None where the search failed

    def optimum(scenario):
        if scenario.name not in optima:
            try:
                optima[scenario.name] = search_strategy(scenario).strategy
            except StrategyError as exc:  # a search that runs out of budget is counted, not fatal
                print(f"  search failed on {scenario.name}: {exc}")
                optima[scenario.name] = None
        return optima[scenario.name]

    kind = "validation" if args.validation else "held-out" if args.first_seed is None else "fresh"
    figures = {}
    for rollout, shielded in (("greedy", False), ("shielded", True)):
        by_count: dict[int, list[bool]] = {2: [], 3: [], 4: []}
        extra_total, extra_makespan, search_failures = [], [], 0
        t0 = time.perf_counter()
        for scenario in scenarios:
            result = greedy_evaluation(policy, scenario, max_steps=100, shielded=shielded)
            by_count[len(scenario.vehicles)].append(result.resolved)
            if result.resolved and not args.no_search:
                best = optimum(scenario)
                if best is None:
                    search_failures += 1
                    continue
                extra_total.append(sum(result.lengths.values()) - best.total_steps)
                extra_makespan.append(max(result.lengths.values()) - best.makespan)
        wall = time.perf_counter() - t0
        solved = sum(sum(v) for v in by_count.values())
        print(f"model {args.model}, {rollout} roll-out: {solved}/{args.n} {kind} scenarios resolved "
              f"({100 * solved / args.n:.1f} %; target >= 90 %)")
        for k, v in by_count.items():
            if v:
                print(f"  {k} vehicles: {sum(v)}/{len(v)} ({100 * np.mean(v):.1f} %)")
        if extra_total:
            print(f"  on the {len(extra_total)} solved: mean extra total steps over the search optimum "
                  f"{np.mean(extra_total):.2f} (max {max(extra_total)}), mean extra makespan "
                  f"{np.mean(extra_makespan):.2f}")
        print(f"  seeds {first_seed}..{first_seed + args.n - 1}; {wall:.0f} s")
        figures[rollout] = {
            "success_rate": solved / args.n,
            "success_rate_by_vehicles": {str(k): float(np.mean(v)) for k, v in by_count.items() if v},
            "mean_extra_total_steps": float(np.mean(extra_total)) if extra_total else None,
            "mean_extra_makespan": float(np.mean(extra_makespan)) if extra_makespan else None,
            "search_failures": search_failures,
        }
    print(json.dumps({"model": args.model, "n_scenarios": args.n, **figures["greedy"],
                      "shielded": figures["shielded"], "seed_range": [first_seed, first_seed + args.n - 1]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
