"""The distributed MPC solves with just the OBCA pairs that can bind (MpcConfig.pair_reach): the disc bound
of a pair's clearance, the same plan as the full program, pairs that join when a plan falls short, and the
programs shared by a loop's vehicles."""

from __future__ import annotations

import pickle
from dataclasses import replace

import numpy as np
import pytest
from dmpc_fixtures import straight_reference, swap_scenario

from rlcr.control import dmpc
from rlcr.control.clearance import sampled_clearances
from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.dmpc import VehicleController
from rlcr.control.dmpc_program import DmpcSolvers, PairSet, fence_gap, pair_gaps, pairs_within
from rlcr.control.mpc_config import MpcConfig
from rlcr.core.config import ConfigError
from rlcr.core.geometry import Polytope, body_corners, polygon_distances
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario import Placement, Pose, Scenario, TargetSet, VehicleTask, paper_lot
from rlcr.sim.kinematic import KinematicPlant

SHORT = MpcConfig(horizon=10)


def test_the_disc_gap_never_exceeds_the_true_clearance_at_or_between_nodes():
    spec, d_min, m_obs, m_veh = VehicleSpec(), 0.05, 0.03, 0.1
    rng = np.random.default_rng(7)
    box = Polytope.box((10.0, 12.0), (10.0, 14.0))
    unit = box.normalized()
    vertices = box.vertices
    checked = 0
    for _ in range(200):
        start = rng.uniform([2, 2, -np.pi], [20, 22, np.pi])
        steps = np.cumsum(rng.uniform(-0.25, 0.25, size=(6, 3)) * [1, 1, 0.4], axis=0)
        nodes = np.vstack([start, start + steps])
        other = nodes + rng.uniform(-6, 6, size=3) * [1, 1, 0.3]
        extra = rng.uniform(0, 0.2, size=(1, len(nodes) - 1))
        obstacle_gap, vehicle_gap = pair_gaps(nodes, [(unit.A, unit.b)], [other], extra, spec, d_min, m_obs,
                                              m_veh)
        # between nodes: poses along each interval's chord
        fine = np.vstack([nodes[k] + t * (nodes[k + 1] - nodes[k]) for k in range(len(nodes) - 1)
                          for t in np.linspace(0, 1, 9)])
        clearance = polygon_distances(body_corners(fine, spec), vertices).min()
        assert obstacle_gap[0] <= clearance - d_min - m_obs + 1e-9
        apart = polygon_distances(body_corners(nodes[1:], spec), body_corners(other[1:], spec))
        assert vehicle_gap[0] <= (apart - extra[0]).min() - d_min - m_veh + 1e-9
        checked += obstacle_gap[0] > -1.0 and vehicle_gap[0] > -1.0
    assert checked > 20  # not only pairs far inside each other
    gaps = pair_gaps(nodes, [None], [], np.zeros((0, len(nodes) - 1)), spec, d_min, m_obs, m_veh)
    assert gaps[0][0] == np.inf and len(gaps[1]) == 0  # an empty slot never binds


def _drive(config: MpcConfig, steps: int):
    scenario, refs = swap_scenario(lane_gap=1.85)
    solvers = DmpcSolvers()
    controllers = {v: VehicleController(scenario, v, refs[v], config, solvers=solvers)
                   for v in scenario.vehicle_ids}
    inbox = {v: c.initial_message() for v, c in controllers.items()}
    outs = []
    for step in range(steps):
        out = {v: c.step(refs[v].sample([step * config.tau])[0],
                         {j: m for j, m in inbox.items() if j != v}, step) for v, c in controllers.items()}
        inbox = {v: o.message for v, o in out.items()}
        outs.append(out)
    return outs, controllers, solvers


def test_with_only_the_near_pairs_the_plan_is_the_full_programs():
    near, controllers, solvers = _drive(SHORT, 25)
    full, _, _ = _drive(replace(SHORT, pair_reach=None), 25)
    everyone = len(controllers["a"]._all_pairs)
    pairs = [out["a"].record.pairs for out in near]
    assert min(pairs) < everyone and all(out["a"].record.pairs == everyone for out in full)
    for mine, theirs in zip(near, full):
        for v in ("a", "b"):
            assert mine[v].record.success and theirs[v].record.success
            np.testing.assert_allclose(mine[v].input, theirs[v].input, atol=2e-3)
            np.testing.assert_allclose(mine[v].message.states, theirs[v].message.states, atol=2e-3)
    # both vehicles solved with the same solvers, each size built once
    assert solvers.sizes_built <= 2 * len({(r.pairs, v) for out in near for v, r in
                                           ((v, o.record) for v, o in out.items())})


def test_a_pair_left_out_whose_margin_the_plan_breaks_joins_and_the_problem_is_solved_again(monkeypatch):
    real = dmpc.pairs_within

    def none_at_first(obstacle_gaps, vehicle_gaps, reach, fence_gap, fence_reach):  # every pair left out
        if reach > 0:
            return PairSet((), (), False)
        return real(obstacle_gaps, vehicle_gaps, reach, fence_gap, fence_reach)

    monkeypatch.setattr(dmpc, "pairs_within", none_at_first)
    scenario, refs = swap_scenario(lane_gap=1.85)
    result = run_closed_loop(scenario, refs, SHORT, ClosedLoopConfig(max_time=12.0),
                             plant=KinematicPlant(scenario))
    # the references pass 0.05 m apart: only the pairs joining after a solve keep the vehicles apart
    assert any(r.pairs > 0 for r in result.records)
    assert sampled_clearances(scenario, result.sub_states).minimum >= scenario.safety_distance - 1e-4


def test_the_fence_gap_is_the_nearest_corner_inside_the_fence_less_the_margin():
    spec, fence = VehicleSpec(), Polytope.box((0.0, 20.0), (0.0, 10.0))
    nodes = np.array([[5.0, 5.0, 0.0], [10.0, 5.0, 0.0], [15.0, 5.0, 0.0]])  # the first node is not counted
    expected = min(20.0 - (15.0 + spec.front_length), 5.0 - spec.width / 2) - 0.1
    assert fence_gap(nodes, fence, spec, 0.1) == pytest.approx(expected)
    assert fence_gap(nodes, None, spec, 0.1) == np.inf
    assert pairs_within(np.zeros(0), np.zeros(0), 0.5, expected).fence == (expected < 0.5)
    assert pairs_within(np.zeros(0), np.zeros(0), 0.0, -0.01).fence
    assert not pairs_within(np.zeros(0), np.zeros(0), 0.5, 0.6).fence
    assert pairs_within(np.zeros(0), np.zeros(0), 0.5, 0.6, fence_reach=1.0).fence
    assert pairs_within(np.zeros(0), np.zeros(0), 0.5).fence  # without a gap: in every solve


@pytest.mark.parametrize("fence_joins", [True, False])
def test_the_fence_left_out_joins_when_the_plan_crosses_it(monkeypatch, fence_joins):
    # one vehicle whose reference runs out of the lot's east side (x = 32.5 m)
    real = dmpc.pairs_within

    def fence_at_last(obstacle_gaps, vehicle_gaps, reach, fence_gap, fence_reach):
        pairs = real(obstacle_gaps, vehicle_gaps, reach, fence_gap, fence_reach)
        return replace(pairs, fence=pairs.fence and fence_reach == 0 and fence_joins)

    monkeypatch.setattr(dmpc, "pairs_within", fence_at_last)
    lot = paper_lot()
    east = float(lot.geofence.vertices[:, 0].max())
    task = VehicleTask("a", Pose(22.0, 17.5, 0.0), TargetSet((35.0, 37.0), (17.0, 18.0), 0.0),
                       Placement((8, 7), (9, 7)), Placement((12, 7), (13, 7)))
    scenario = Scenario("out", lot, (task,))
    refs = {"a": straight_reference("a", (22.0, 17.5), (36.0, 17.5), 0.0, speed=1.0)}
    result = run_closed_loop(scenario, refs, replace(SHORT, fence_reach=0.5), ClosedLoopConfig(max_time=14.0),
                             plant=KinematicPlant(scenario))
    front = body_corners(result.sub_states[0], scenario.vehicle)[..., 0].max()
    if fence_joins:
        assert front <= east + 1e-3 and all(r.success for r in result.records)
    else:  # what the join prevents: the plan drives through the fence
        assert front > east + 0.5


def test_the_solvers_are_shared_in_a_process_and_start_empty_in_another():
    solvers = DmpcSolvers()
    scenario, refs = swap_scenario()
    a = VehicleController(scenario, "a", refs["a"], SHORT, solvers=solvers)
    b = VehicleController(scenario, "b", refs["b"], SHORT, solvers=solvers)
    assert a._program(1, 1)[1] is b._program(1, 1)[1]
    key = a._program(1, 1)[0]
    assert solvers.solver(key, warm=True) is solvers.solver(key, warm=True)
    assert solvers.sizes_built == 1
    copy = pickle.loads(pickle.dumps(solvers))
    assert copy.sizes_built == 0 and copy._programs == {}


@pytest.mark.parametrize("reach", [-0.1, float("nan"), float("inf")])
def test_a_pair_reach_that_cannot_be_used_is_a_config_error(reach):
    with pytest.raises(ConfigError, match="pair_reach must be a finite distance"):
        MpcConfig(pair_reach=reach)


def test_building_a_size_first_needed_is_recorded_apart_from_the_solve_time():
    outs, _, solvers = _drive(SHORT, 6)
    records = [r for out in outs for r in (out["a"].record, out["b"].record)]
    assert records[0].build_s > 0  # the first period builds its size's solvers
    # each solver is built once, in the period that first needs it; the full program was built before
    assert 0 < sum(r.build_s > 0 for r in records) <= solvers.sizes_built
    assert sum(r.build_s for r in records) < solvers.build_s


def test_a_failed_solve_of_a_smaller_program_falls_back_to_braking():
    scenario, refs = swap_scenario(lane_gap=1.85)
    config = replace(SHORT, solver=replace(SHORT.solver, max_iter=1))
    controllers = {v: VehicleController(scenario, v, refs[v], config) for v in scenario.vehicle_ids}
    inbox = {v: c.initial_message() for v, c in controllers.items()}
    out = controllers["a"].step(refs["a"].sample([0.0])[0], {"b": inbox["b"]}, 0)
    assert out.record.pairs < len(controllers["a"]._all_pairs)  # a smaller program was solved
    assert out.record.status == "Maximum_Iterations_Exceeded" and out.record.fallback
    assert not out.record.success and np.all(np.abs(out.plan_inputs[:, 0]) <= scenario.vehicle.a_max)
