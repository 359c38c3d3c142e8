"""Train the shared DQN from scratch with the default config; time until the greedy policy resolves paper-4v.

    .venv/bin/python eval/bench_train.py [--seed 0] [--out DIR] [--threads 1]

Runs `rlcr.rl.dqn.train` with `DQNConfig()` (only seed and threads may be changed) and stops as soon as the
greedy policy resolves every evaluation scenario (paper-4v, paper-3v, paper-2v: all goals, no bounce).
Prints the wall time and the environment steps (vehicle transitions) at which paper-4v was first resolved;
the last line is JSON. The training wall time includes the periodic greedy evaluations.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

from rlcr.rl.config import DQNConfig
from rlcr.rl.dqn import train
from rlcr.rl.report import machine_summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--out", help="keep the run's files here (default: a temporary folder)")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    config = DQNConfig(seed=args.seed, torch_threads=args.threads, stop_on_success=True)
    out = args.out or tempfile.mkdtemp(prefix="rlcr-bench-train-")
    print(f"machine: {machine_summary(args.threads)}")
    print(f"config: default DQNConfig, seed {config.seed}, budget {config.total_steps} env steps, "
          f"{config.n_worlds} worlds, scenarios {config.scenarios}; files in {out}")
    t0 = time.perf_counter()
    result = train(config, out, progress_bar=sys.stderr.isatty())
    total = time.perf_counter() - t0
    first = result.first_resolved.get("paper-4v")
    for e in result.final_evals:
        print(f"  {e.summary()}")
    if first is None:
        print(f"paper-4v NOT resolved within {result.env_steps} env steps ({result.wall_time:.0f} s)")
    else:
        print(f"paper-4v first resolved after {first[1]:.0f} s and {first[0]} env steps "
              f"(target: at most 900 s on 2 cores)")
    figures = {
        "seed": config.seed,
        "threads": args.threads,
        "paper_4v_resolved": first is not None,
        "wall_time_to_resolve_s": None if first is None else round(first[1], 1),
        "env_steps_to_resolve": None if first is None else first[0],
        "all_paper_scenarios_resolved": all(e.resolved for e in result.final_evals),
        "env_steps_total": result.env_steps,
        "wall_time_total_s": round(total, 1),
    }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
