"""Speed of rlcr/ParkingMujoco-v0: env steps per second, the others parked and the others on the DMPC.

    OMP_NUM_THREADS=1 .venv/bin/python eval/bench_env.py [--steps 3000] [--dmpc-steps 30] [--no-dmpc]

Three set-ups, each driven by the same seeded smooth random actions (sums of sines in [-1, 1]):

- `parked`: paper-4v, ego v0, the three others parked (static boxes) among the six rows; episodes reset when
  they end (the reset time is counted). Random actions drive into the rows and cars much of the time, and
  contacts cost MuJoCo's solver and the contact count: `parked-idle` is the same with zero actions (the ego
  stands, no contact), the cost of a step without contacts.
- `random-1v`: the env's defaults, single-vehicle parking in random scenarios of the paper's lot (a new
  scenario, and so a new MuJoCo model, at every reset; episodes are cut to 100 steps to count resets).
- `dmpc`: paper-4v, ego v0, the three others on the distributed MPC along their references; the first reset
  (strategy and references) and a second one (new controllers) are timed apart from the steps.

Per set-up: wall-clock and CPU (process) steps per second, and the share of a step spent in the plant (the
MuJoCo physics) and in the exact distances and observation. The machine may be shared: the CPU figures are
the steadier ones. Last line JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rlcr.sim.parking_env import ParkingMujocoEnv


def smooth_actions(n: int, seed: int = 0) -> np.ndarray:
    """(n, 2) sums of two random sines per input, within [-1, 1]."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)[:, None]
    freq, phase = rng.uniform(0.01, 0.2, (2, 2)), rng.uniform(0, 2 * np.pi, (2, 2))
    return 0.5 * (np.sin(freq[0] * k + phase[0]) + np.sin(freq[1] * k + phase[1]))


class Timed:
    """Wraps a callable, adding its wall time to a total."""

    def __init__(self, fn):
        self.fn, self.total = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total += time.perf_counter() - start


def drive(env: ParkingMujocoEnv, n: int, episode_cap: int | None = None, idle: bool = False) -> dict:
    """Step `env` n times (resetting when an episode ends or reaches episode_cap steps); figures. `idle`:
    zero actions (the ego stands, no contacts) instead of the smooth random ones."""
    actions = np.zeros((n, 2)) if idle else smooth_actions(n)
    env.reset(seed=0)
    world = env.world
    plant_step, observe = Timed(world.plant.step), Timed(world.observe)
    world.plant.step, world.observe = plant_step, observe  # instance attributes shadow the methods
    resets, length, touching = 0, 0, 0
    wall, cpu = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, info = env.step(a)
        length += 1
        touching += info["contacts"] > 0
        if terminated or truncated or (episode_cap is not None and length >= episode_cap):
            env.reset()
            resets, length = resets + 1, 0
            if env.world is not world:  # a new scenario: time the new world's plant and observations too
                world = env.world
                plant_step.fn, observe.fn = world.plant.step, world.observe
                world.plant.step, world.observe = plant_step, observe
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"steps": n, "resets": resets, "wall_s": round(wall, 3), "steps_per_s": round(n / wall, 3),
            "cpu_steps_per_s": round(n / cpu, 3), "plant_share": round(plant_step.total / wall, 3),
            "observe_share": round(observe.total / wall, 3), "contact_step_share": round(touching / n, 3)}


def rate(x: float) -> str:
    return f"{x:.0f}" if x >= 10 else f"{x:.2f}"


def line(name: str, r: dict) -> str:
    return (f"{name:>11}: {r['steps']} steps in {r['wall_s']:.2f} s, {rate(r['steps_per_s'])} steps/s "
            f"({rate(r['cpu_steps_per_s'])} per CPU second), {r['resets']} resets, "
            f"{100 * r['contact_step_share']:.0f} % of steps in contact; plant "
            f"{100 * r['plant_share']:.0f} %, distances and observation {100 * r['observe_share']:.0f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="steps of the parked and random set-ups")
    parser.add_argument("--dmpc-steps", type=int, default=30, help="steps with the others on the DMPC")
    parser.add_argument("--no-dmpc", action="store_true", help="skip the DMPC set-up (it takes minutes)")
    args = parser.parse_args()
    results = {}
    parked = {"scenario": "paper-4v", "others": "parked"}
    results["parked"] = drive(ParkingMujocoEnv(**parked), args.steps)
    print(line("parked", results["parked"]), flush=True)
    results["parked-idle"] = drive(ParkingMujocoEnv(**parked), args.steps, idle=True)
    print(line("parked-idle", results["parked-idle"]), flush=True)
    results["random-1v"] = drive(ParkingMujocoEnv(), args.steps, episode_cap=100)
    print(line("random-1v", results["random-1v"]), flush=True)
    if not args.no_dmpc:
        env = ParkingMujocoEnv(scenario="paper-4v", others="dmpc")
        start = time.perf_counter()
        env.reset(seed=0)
        first = time.perf_counter() - start
        start = time.perf_counter()
        env.reset(seed=1)
        again = time.perf_counter() - start
        results["dmpc"] = {**drive(env, args.dmpc_steps), "first_reset_s": round(first, 2),
                           "reset_s": round(again, 2)}
        print(line("dmpc", results["dmpc"]) + f"; first reset {first:.1f} s (strategy, references, "
              f"controllers), later resets {again:.1f} s", flush=True)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
