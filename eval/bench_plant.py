"""MuJoCo plant: mismatch against the MPC's kinematic prediction, simulation speed, and audit cost.

Four vehicles far apart on an open field drive seeded smooth random inputs (within the limits) for 30 s at
the paper's control period 0.1 s. Mismatch: from every control step, the kinematic bicycle (RK4) predicts
1 step and 30 steps (the MPC horizon) ahead with the applied inputs; reported is the largest and RMS gap to
the MuJoCo state. Speed: simulated seconds per wall second. Audit: wall time for the paper-4v audit of 30 s
sampled 10 times per period (4 vehicles, 6 obstacles, 30 pairs, two engines). Last line JSON.
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

from rlcr.audit import audit
from rlcr.core.geometry import Polytope
from rlcr.scenario import Lot, Placement, Pose, Scenario, TargetSet, VehicleTask, load_scenario
from rlcr.sim.mujoco_plant import MujocoPlant, prediction_error

PERIOD, STEPS = 0.1, 300


def open_field(n: int) -> Scenario:
    lot = Lot(geofence=Polytope.box((-200, 200), (-200, 200)), obstacles=())
    tasks = tuple(VehicleTask(f"car{k}", Pose(0.0, 60.0 * k, 0.0), TargetSet((0, 1), (0, 1), 0.0),
                              Placement((1, 0), (0, 0)), Placement((2, 0), (1, 0))) for k in range(n))
    return Scenario("open-field", lot, tasks)


def smooth_inputs(rng: np.random.Generator, n: int, spec) -> np.ndarray:
    """(STEPS, n, 2) sums of random sines, scaled to the input limits."""
    k = np.arange(STEPS)[:, None, None]
    freq = rng.uniform(0.02, 0.3, (1, n, 2))
    phase = rng.uniform(0, 2 * np.pi, (1, n, 2))
    return np.sin(freq * k + phase) * np.array([spec.a_max, spec.omega_max])


def main() -> None:
    scenario = open_field(4)
    rng = np.random.default_rng(0)
    inputs = smooth_inputs(rng, 4, scenario.vehicle)
    plant = MujocoPlant(scenario)
    states = [plant.states]
    start = time.perf_counter()
    for u in inputs:
        states.append(plant.step(u, PERIOD).final)
    wall = time.perf_counter() - start
    states = np.stack(states)
    one = prediction_error(states, inputs, PERIOD, scenario.vehicle, 1)
    horizon = prediction_error(states, inputs, PERIOD, scenario.vehicle, 30)
    print(f"simulated {STEPS * PERIOD:.0f} s of 4 vehicles in {wall:.2f} s: {STEPS * PERIOD / wall:.1f}x "
          f"real time")
    print(one.summary())
    print(horizon.summary())

    paper = load_scenario("paper-4v")
    t = np.arange(STEPS * 10 + 1) * PERIOD / 10
    parked = np.repeat(np.stack([v.start.as_state() for v in paper.vehicles])[:, None, :], len(t), axis=1)
    times = []
    for _ in range(3):
        start = time.perf_counter()
        result = audit(t, parked, paper.vehicle_ids, paper, PERIOD)
        times.append(time.perf_counter() - start)
    audit_s = statistics.median(times)
    print(f"audit of paper-4v, {result.n_samples} samples x {len(result.pairs)} pairs: {audit_s:.2f} s "
          f"(median of 3), engines agree to {result.engine_max_disagreement:.1e} m")
    print(json.dumps({
        "realtime_factor": round(STEPS * PERIOD / wall, 1),
        "one_step_position_max_m": one.position_max, "one_step_position_rms_m": one.position_rms,
        "one_step_heading_max_rad": one.heading_max, "one_step_speed_max_mps": one.speed_max,
        "horizon30_position_max_m": horizon.position_max, "horizon30_position_rms_m": horizon.position_rms,
        "horizon30_heading_max_rad": horizon.heading_max,
        "audit_s_3000_samples": round(audit_s, 2),
        "engine_max_disagreement_m": result.engine_max_disagreement,
    }))


if __name__ == "__main__":
    main()
