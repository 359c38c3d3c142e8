"""Grid-world throughput: agent-steps per second (one live agent acting once = one agent-step), one core.

Random actions, episodes reset when they end (500-step cap), for the PettingZoo env (paper-4v) and for the
shared-parameter vector adapter (paper-4v, and random scenarios of 1 to 4 vehicles), in `grid` and `rgb`
observation modes. Each figure is the median of several repeats, per second of wall time and per second of
this process's CPU time; on a loaded shared machine the CPU-time figure is the one-core figure (the process
is single-threaded), the wall-time one shows how much of a core it got. Target (issue 2): at least 20,000
agent-steps/s in `grid` mode.

    .venv/bin/python eval/bench_grid.py [--repeats 5] [--seconds 1.0] [--worlds 16]

The last line is one JSON object of the figures.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core: set before numpy loads its BLAS

import argparse
import json
import statistics
import time

import numpy as np

from rlcr.grid.env import ParkingGridEnv
from rlcr.grid.gym import SharedPolicyVectorEnv, pool_sampler
from rlcr.scenario import random_scenario

TARGET_GRID = 20_000


class Clock:
    """Wall and CPU time since construction."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def elapsed(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall, time.process_time() - self.cpu


def pettingzoo_rate(obs_mode: str, seconds: float, seed: int) -> tuple[float, float]:
    env = ParkingGridEnv("paper-4v", obs_mode=obs_mode)
    env.reset()
    actions = np.random.default_rng(seed).integers(0, 7, size=(4096, 4)).tolist()
    agent_steps = k = 0
    clock = Clock()
    while clock.elapsed()[0] < seconds:
        for _ in range(20):
            row = actions[k % len(actions)]
            k += 1
            live = env.agents
            env.step({a: row[i] for i, a in enumerate(env.possible_agents) if a in live})
            agent_steps += len(live)
            if not env.agents:
                env.reset()
    wall, cpu = clock.elapsed()
    return agent_steps / wall, agent_steps / cpu


def vector_rate(env: SharedPolicyVectorEnv, seconds: float, seed: int) -> tuple[float, float]:
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 7, size=(256, env.n_slots))
    agent_steps = k = 0
    clock = Clock()
    while clock.elapsed()[0] < seconds:
        step = env.step(actions[k % len(actions)])
        k += 1
        agent_steps += int(step.active.sum())
    wall, cpu = clock.elapsed()
    return agent_steps / wall, agent_steps / cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=1.0, help="length of one timed run")
    parser.add_argument("--worlds", type=int, default=16, help="worlds of the vector adapter")
    args = parser.parse_args()
    pool = [random_scenario(n, seed) for n in (1, 2, 3, 4) for seed in range(5)]
    cases = {
        "pettingzoo_grid": lambda r: pettingzoo_rate("grid", args.seconds, r),
        "pettingzoo_rgb": lambda r: pettingzoo_rate("rgb", args.seconds, r),
        "vector_grid": lambda r: vector_rate(SharedPolicyVectorEnv("paper-4v", args.worlds), args.seconds, r),
        "vector_rgb": lambda r: vector_rate(SharedPolicyVectorEnv("paper-4v", args.worlds, obs_mode="rgb"),
                                            args.seconds, r),
        "vector_grid_random_1to4": lambda r: vector_rate(
            SharedPolicyVectorEnv(pool_sampler(pool), args.worlds, max_vehicles=4), args.seconds, r),
    }
    figures: dict[str, float | int | bool] = {"load_average_1min": round(os.getloadavg()[0], 2)}
    print(f"agent-steps per second, median of {args.repeats} runs of {args.seconds:g} s, "
          f"vector adapter with {args.worlds} worlds; load average {figures['load_average_1min']}")
    print(f"  {'':26s} {'per CPU s':>10s} {'per wall s':>11s}")
    for name, run in cases.items():
        wall, cpu = zip(*(run(r) for r in range(args.repeats)))
        figures[name] = round(statistics.median(cpu))
        figures[name + "_wall"] = round(statistics.median(wall))
        print(f"  {name:26s} {figures[name]:>10,d} {figures[name + '_wall']:>11,d}")
    figures["target_grid"] = TARGET_GRID
    figures["grid_target_met"] = (figures["pettingzoo_grid"] >= TARGET_GRID
                                  and figures["vector_grid"] >= TARGET_GRID)
    print(f"grid-mode target {TARGET_GRID:,d} per CPU second, PettingZoo env and vector adapter: "
          f"{'met' if figures['grid_target_met'] else 'NOT met'}")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
