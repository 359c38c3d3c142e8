"""The closed loop: a two-vehicle swap that must make room for each other, sequential and parallel stepping,
deadlock and timeout endings."""

from __future__ import annotations

import numpy as np
import pytest
from dmpc_fixtures import straight_reference, swap_scenario

from rlcr.control.clearance import sampled_clearances
from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.mpc_config import MpcConfig
from rlcr.sim.kinematic import KinematicPlant

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

SHORT = MpcConfig(horizon=12)


def test_two_vehicle_swap_reaches_both_targets_and_keeps_d_min_between_samples():
    scenario, refs = swap_scenario(lane_gap=1.85)  # references pass 0.05 m apart: the MPC must make room
    result = run_closed_loop(scenario, refs, SHORT, ClosedLoopConfig(max_time=30.0),
                             plant=KinematicPlant(scenario))
    assert result.status == "success" and all(result.reached.values())
    assert all(t is not None and t <= 30.0 for t in result.time_to_goal.values())
    assert sum(result.fallbacks.values()) == 0
    assert all(r.success for r in result.records)
    clear = sampled_clearances(scenario, result.sub_states)
    d_min = scenario.safety_distance
    assert clear.vehicle_vehicle >= d_min - 1e-3
    # they did pass close (node margin plus the pass margin): the test exercises the vehicle constraints
    assert clear.vehicle_vehicle < 0.35
    assert clear.vehicle_obstacle >= d_min - 1e-3 and clear.geofence >= -1e-3
    V, T = 2, len(result.times) - 1
    assert result.states.shape == (V, T + 1, 5) and result.inputs.shape == (V, T, 2)
    assert result.sub_states.shape == (V, 1 + 10 * T, 5) and len(result.records) == V * T
    np.testing.assert_array_equal(result.sub_states[:, ::10], result.states)


def test_sequential_and_parallel_stepping_give_identical_runs():
    scenario, refs = swap_scenario(lane_gap=1.85)
    loop = ClosedLoopConfig(max_time=2.0)
    mpc = MpcConfig(horizon=8)
    sequential = run_closed_loop(scenario, refs, mpc, loop, plant=KinematicPlant(scenario))
    parallel = run_closed_loop(scenario, refs, mpc, ClosedLoopConfig(max_time=2.0, parallel=True),
                               plant=KinematicPlant(scenario))
    np.testing.assert_array_equal(sequential.states, parallel.states)
    np.testing.assert_array_equal(sequential.inputs, parallel.inputs)
    assert [r.iterations for r in sequential.records] == [r.iterations for r in parallel.records]
    assert sequential.status == parallel.status == "timeout"


def test_nobody_moving_ends_the_run_as_deadlock():
    scenario, _ = swap_scenario()
    parked = {v: straight_reference(v, (t.start.x, t.start.y), (t.start.x, t.start.y), t.start.psi)
              for v, t in zip(scenario.vehicle_ids, scenario.vehicles)}
    result = run_closed_loop(scenario, parked, MpcConfig(horizon=6), ClosedLoopConfig(deadlock_time=1.0),
                             plant=KinematicPlant(scenario))
    assert result.status == "deadlock" and not any(result.reached.values())
    assert result.times[-1] <= 1.2
    assert set(result.time_to_goal.values()) == {None}


def test_a_vehicle_that_backs_off_and_comes_forward_again_has_moved():
    """random-2v-seed60000468 (random-1000): v1, backing out of a spot entrance and driving in again at
    0.5 m/s, stood 8 s later within 0.05 m of where it had been, and the run ended as a deadlock."""
    from rlcr.control.closed_loop import stood_still

    t = np.linspace(0.0, 8.0, 81)
    rocking = np.zeros((81, 2, 5))
    rocking[:, 1, 0] = -0.5 * np.sin(np.pi * t / 8.0)  # out 0.5 m and back: net motion 0
    assert not stood_still(rocking, 0.05)
    creeping = np.zeros((81, 2, 5))
    creeping[:, 0, 1] = 0.04 * t / 8.0
    assert stood_still(creeping, 0.05) and not stood_still(creeping, 0.03)


def test_running_out_of_time_ends_the_run_as_timeout():
    scenario, refs = swap_scenario()
    result = run_closed_loop(scenario, refs, MpcConfig(horizon=6), ClosedLoopConfig(max_time=0.5),
                             plant=KinematicPlant(scenario))
    assert result.status == "timeout" and not result.success
    assert result.inputs.shape == (2, 5, 2)


def test_time_limit_is_max_time_or_the_latest_reference_end_plus_settle_time():
    _, refs = swap_scenario(lane_gap=1.85)
    end = max(float(r.step_times[-1]) for r in refs.values())
    assert ClosedLoopConfig(settle_time=12.0).time_limit(refs) == end + 12.0
    assert ClosedLoopConfig(max_time=5.0).time_limit(refs) == 5.0


def test_two_vehicles_passing_head_on_keep_d_min_between_the_nodes():
    """random-4v-seed20000026, first 4.6 s: v2 reverses at 2.2 m/s past v3. With the node margin alone the
    plans kept 0.126 m at the nodes and 1 mm between them (-6 mm on MuJoCo); the pass margin keeps d_min
    throughout."""
    from rlcr.planning.reference import solve_references
    from rlcr.run import RunConfig, compute_strategy
    from rlcr.scenario import load_scenario

    scenario = load_scenario("random-4v-seed20000026")
    config = RunConfig(scenario=scenario.name, strategy="search")
    strategy, _ = compute_strategy(scenario, config)
    references = {v: s.reference for v, s in solve_references(scenario, strategy, config.reference).items()}
    result = run_closed_loop(scenario, references, config.mpc, ClosedLoopConfig(max_time=4.6),
                             plant=KinematicPlant(scenario))
    clear = sampled_clearances(scenario, result.sub_states)
    assert clear.vehicle_vehicle >= scenario.safety_distance, clear.vehicle_vehicle_at
