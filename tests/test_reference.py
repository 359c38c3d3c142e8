import math
from dataclasses import replace

import numpy as np
import pytest

from rlcr.core.config import ConfigError
from rlcr.core.dynamics import rk4
from rlcr.core.geometry import front_axle
from rlcr.core.solver import SolverOptions
from rlcr.grid.world import apply_action
from rlcr.planning.reference import (
    SUCCESS_STATUSES,
    ReferenceConfig,
    ReferenceSolveError,
    obstacle_clearance,
    solve_reference,
    solve_references,
)
from rlcr.planning.warm_start import nearest_equivalent, strategy_path, unwrapped_headings
from rlcr.scenario import Placement, load_scenario
from rlcr.strategy.core import Strategy, VehicleStrategy
from rlcr.strategy.sets import strategy_sets

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

CONFIG = ReferenceConfig()


def _replay(start: Placement, actions: tuple[int, ...], vehicle_id: str) -> VehicleStrategy:
    placements = [start]
    for action in actions:
        placements.append(apply_action(placements[-1], action))
    return VehicleStrategy(vehicle_id, tuple(placements))


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-2v")


@pytest.fixture(scope="module")
def v1_strategy(scenario):
    """Paper-2v vehicle v1: west along the aisle, a left turn south, forward into bottom spot 6 (5 steps)."""
    strategy = _replay(scenario.task("v1").grid_start, (2, 3, 3, 2, 2), "v1")
    assert strategy.placements[-1] == scenario.task("v1").grid_goal
    return strategy


@pytest.fixture(scope="module")
def v1_solution(scenario, v1_strategy):
    return solve_reference(scenario, v1_strategy, CONFIG)


def test_reference_meets_its_strategy_sets_at_the_step_times(scenario, v1_strategy, v1_solution):
    ref = v1_solution.reference
    np.testing.assert_allclose(ref.step_times, CONFIG.step_duration * np.arange(6))  # the shared clock
    states = ref.sample(ref.step_times)
    sets = strategy_sets(v1_strategy, scenario.lot.grid, CONFIG.shrink)
    assert sets.satisfied(states[:, :2], front_axle(states, scenario.vehicle.wheelbase), tol=1e-6).all()


def test_reference_respects_state_and_input_limits(scenario, v1_solution):
    spec, ref = scenario.vehicle, v1_solution.reference
    nodes = ref.states.values.reshape(-1, 5)
    assert np.all(nodes[:, 3] >= spec.v_min - 1e-7) and np.all(nodes[:, 3] <= spec.v_max + 1e-7)
    assert np.all(np.abs(nodes[:, 4]) <= spec.delta_max + 1e-7)
    inputs = ref.inputs.values.reshape(-1, 2)
    assert np.all(inputs >= spec.input_lower - 1e-7) and np.all(inputs <= spec.input_upper + 1e-7)
    dense = ref.sample(np.linspace(0, ref.duration, 3001))  # between nodes the polynomials barely overshoot
    assert np.all(np.abs(dense[:, 3]) <= spec.v_max + 1e-3)
    assert np.all(np.abs(dense[:, 4]) <= spec.delta_max + 1e-3)
    np.testing.assert_allclose(ref.sample(np.array([0.0]))[0], scenario.task("v1").start.as_state(),
                               atol=1e-9)


def test_reference_ends_in_the_target_at_rest_with_the_heading_reached_by_a_left_quarter_turn(scenario,
                                                                                              v1_solution):
    target = scenario.task("v1").target  # heading -pi/2, start heading pi
    ref = v1_solution.reference
    final = ref.sample(np.array([ref.duration]))[0]
    assert target.contains(final, heading_tol=1e-6)
    np.testing.assert_allclose(final[3:], 0.0, atol=1e-7)
    assert final[2] == pytest.approx(1.5 * math.pi, abs=1e-6)  # -pi/2 + 2 pi: the turn the strategy takes
    headings = ref.sample(np.linspace(0, ref.duration, 500))[:, 2]
    # no detour round the circle
    assert headings.min() > math.pi - 0.3 and headings.max() < 1.5 * math.pi + 0.3
    np.testing.assert_allclose(ref.sample(np.array([ref.duration + 5.0]))[0], final)  # holds its end


def test_reference_keeps_clear_of_obstacles_between_nodes(scenario, v1_solution):
    clearance = obstacle_clearance(v1_solution.reference, scenario, 0.01)
    assert clearance.distance >= scenario.safety_distance - 1e-3
    assert v1_solution.record.clearance >= scenario.safety_distance - 1e-3


def test_refinement_repairs_between_node_dips_or_raises(scenario, v1_strategy):
    """With one element per step and no margin at the nodes, the body dips below d_min between nodes on this
    strategy; check points added where it does must bring it back, and without refinement it must fail."""
    coarse = ReferenceConfig(elements_per_step=1, obca_margin=0.0)
    solution = solve_reference(scenario, v1_strategy, coarse)
    assert solution.record.rounds >= 2
    assert obstacle_clearance(solution.reference, scenario, 0.01).distance >= scenario.safety_distance - 1e-3
    with pytest.raises(ReferenceSolveError, match="between-node clearance"):
        solve_reference(scenario, v1_strategy, replace(coarse, max_refinements=0))


def test_sampling_is_continuous_across_elements_and_follows_the_dynamics(scenario, v1_solution):
    ref, spec = v1_solution.reference, scenario.vehicle
    inner = ref.states.breaks[1:-1]
    np.testing.assert_allclose(ref.sample(inner - 1e-9), ref.sample(inner + 1e-9), atol=1e-6)
    dt = 0.01
    for t0 in np.arange(0.0, ref.duration - 1.0, 1.0):  # integrate the sampled inputs over one-second windows
        z = ref.sample(np.array([t0]))[0]
        for t in np.arange(t0, t0 + 1.0 - 1e-9, dt):
            z = rk4(z, ref.sample_inputs(np.array([t + dt / 2]))[0], dt, spec.wheelbase)
        np.testing.assert_allclose(z[:3], ref.sample(np.array([t0 + 1.0]))[0][:3], atol=1e-3)


def test_solve_record_reports_a_successful_solve(v1_solution):
    record = v1_solution.record
    assert record.vehicle_id == "v1" and record.status in SUCCESS_STATUSES
    assert record.iterations > 0 and record.rounds >= 1
    np.testing.assert_allclose(record.step_durations, CONFIG.step_duration)
    assert len(record.obstacles_per_step) == 5 and all(record.obstacles_per_step)


def test_an_infeasible_strategy_raises_naming_the_vehicle_status_and_step(scenario):
    task = scenario.task("v1")
    jump = VehicleStrategy("v1", (task.grid_start, task.grid_goal))  # 8 m and a quarter turn in one 3 s step
    with pytest.raises(ReferenceSolveError) as info:
        solve_reference(scenario, jump, CONFIG)
    error = info.value
    assert error.vehicle_id == "v1" and "'v1'" in str(error)
    assert error.status not in SUCCESS_STATUSES and error.status in str(error)
    assert "step 1" in error.detail


def test_a_strategy_that_does_not_start_on_the_vehicles_cells_is_refused(scenario, v1_strategy):
    shifted = VehicleStrategy("v1", v1_strategy.placements[1:])
    with pytest.raises(ReferenceSolveError, match="grid_start"):
        solve_reference(scenario, shifted, CONFIG)


def test_solve_references_checks_the_strategy_against_the_scenario(scenario, v1_strategy):
    with pytest.raises(ValueError, match="vehicles"):
        solve_references(scenario, Strategy("paper-2v", "search", (v1_strategy,)), CONFIG)


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ConfigError, match="elements_per_step"):
        ReferenceConfig(elements_per_step=0)
    with pytest.raises(ConfigError, match="step_duration"):
        ReferenceConfig(free_step_durations=True, step_duration=9.0)
    with pytest.raises(ConfigError, match="max_refinements must be 0..20"):
        ReferenceConfig(max_refinements=21)
    with pytest.raises(ConfigError, match="solver.method must be 'ipopt' for the reference"):
        ReferenceConfig(solver=SolverOptions(method="fatrop"))


def test_the_solver_options_are_the_ones_ipopt_is_given(scenario, v1_strategy):
    with pytest.raises(ReferenceSolveError, match="Maximum_Iterations_Exceeded"):
        solve_reference(scenario, v1_strategy, ReferenceConfig(solver=SolverOptions(max_iter=2)))


def test_headings_unwrap_along_the_cells_and_targets_take_the_nearest_equivalent():
    # west, then south-west, then south: pi, 5 pi / 4, 3 pi / 2 (not -3 pi / 4, -pi / 2)
    cells = (Placement((8, 7), (9, 7)), Placement((7, 6), (8, 7)), Placement((7, 5), (7, 6)))
    np.testing.assert_allclose(unwrapped_headings(cells, -math.pi),
                               [-math.pi, -0.75 * math.pi, -0.5 * math.pi])
    np.testing.assert_allclose(unwrapped_headings(cells, math.pi), [math.pi, 1.25 * math.pi, 1.5 * math.pi])
    assert nearest_equivalent(-math.pi / 2, 1.5 * math.pi) == pytest.approx(1.5 * math.pi)
    assert nearest_equivalent(math.pi, -2.9) == pytest.approx(-math.pi)
    assert nearest_equivalent(0.0, 4 * math.pi + 0.2) == pytest.approx(4 * math.pi)


def test_warm_start_passes_through_the_strategy_poses_within_limits(scenario, v1_strategy):
    task, spec = scenario.task("v1"), scenario.vehicle
    times = 3.0 * np.arange(6)
    path = strategy_path(v1_strategy.placements, task.start.as_state(), task.target, times,
                         scenario.lot.grid, spec)
    states, inputs = path.guess(np.linspace(0, 15, 301), spec)
    np.testing.assert_allclose(states[0, :3], task.start.as_state()[:3])
    assert task.target.contains(states[-1], heading_tol=1e-9)
    assert states[-1, 2] == pytest.approx(1.5 * math.pi)
    assert np.all(states[:, 3] <= spec.v_max) and np.all(np.abs(states[:, 4]) <= spec.delta_max)
    assert np.all(inputs >= spec.input_lower) and np.all(inputs <= spec.input_upper)
    assert np.all(states[:, 3] >= 0)  # the strategy only drives forward


def test_a_step_too_hard_for_3_s_is_solved_on_a_slower_shared_clock():
    """random-2v-seed20000006, v1: backs out diagonally, noses into top spot 6 and backs out again. IPOPT
    proves 3 s per step infeasible; solve_references slows every vehicle's clock until all solve."""
    from rlcr.scenario import random_scenario

    full = random_scenario(2, 20_000_006)
    scenario = full.subset(["v1"])
    strategy = Strategy(scenario.name, "test", (VehicleStrategy("v1", (
        Placement((5, 7), (6, 7)), Placement((6, 7), (7, 6)), Placement((6, 8), (6, 7)),
        Placement((6, 7), (5, 6)), Placement((5, 6), (4, 6)), Placement((4, 6), (3, 6)),
        Placement((3, 6), (2, 6)), Placement((2, 6), (1, 6)))),))
    paper_clock = replace(CONFIG, slower_step_durations=())
    with pytest.raises(ReferenceSolveError, match="vehicle 'v1': reference failed"):
        solve_references(scenario, strategy, paper_clock)
    done = []
    slower = solve_references(scenario, strategy, replace(CONFIG, slower_step_durations=(3.5, 4.0, 5.0)),
                              progress=lambda k, n: done.append((k, n)))
    durations = np.diff(slower["v1"].reference.step_times)
    assert durations[0] > CONFIG.step_duration and np.allclose(durations, durations[0])
    assert done[-1] == (1, 1)
    with pytest.raises(ReferenceSolveError, match=r"at step duration 3.5 s; it also failed at 3 s"):
        solve_references(scenario, strategy, replace(CONFIG, slower_step_durations=(3.5,)))


def test_slower_step_durations_must_increase():
    with pytest.raises(ValueError, match="slower_step_durations must be finite and increase"):
        ReferenceConfig(step_duration=3.0, slower_step_durations=(4.0, 3.5))


def _closest_bodies(scenario, solutions, dt=0.05):
    """Smallest body-body distance between two vehicles' references, sampled every dt."""
    from rlcr.core.geometry import body_corners, polygon_distances

    a, b = (s.reference for s in solutions.values())
    t = np.arange(0.0, max(a.duration, b.duration) + dt, dt)
    return float(polygon_distances(body_corners(a.sample(t), scenario.vehicle),
                                   body_corners(b.sample(t), scenario.vehicle)).min())


def test_later_references_keep_away_from_earlier_ones():
    """random-2v-seed20000006 with the body-gap search strategy: solved alone (the paper), the two references
    overlap by 1.6 m at the same time; solved shortest first with yield_to_earlier, they stay apart."""
    from rlcr.scenario import random_scenario
    from rlcr.strategy.search import SearchConfig, search_strategy

    scenario = random_scenario(2, 20_000_006)
    strategy = search_strategy(scenario, SearchConfig(body_gap=0.3)).strategy
    assert strategy.of("v0").n_steps < strategy.of("v1").n_steps  # v0 goes first
    alone = solve_references(scenario, strategy, replace(CONFIG, yield_to_earlier=False))
    assert _closest_bodies(scenario, alone) < 0
    yielding = solve_references(scenario, strategy, CONFIG)
    assert yielding["v0"].record.yielded_to == () and yielding["v1"].record.yielded_to == ("v0",)
    assert yielding["v1"].record.alone_because == ""
    np.testing.assert_array_equal(yielding["v0"].reference.sample(np.arange(0, 10, 0.5)),
                                  alone["v0"].reference.sample(np.arange(0, 10, 0.5)))  # the first: unchanged
    # d_min + vehicle_margin at the nodes and, with the check points added where they came closer,
    # between them
    required = scenario.safety_distance + CONFIG.vehicle_margin - CONFIG.check_tolerance
    assert _closest_bodies(scenario, yielding, dt=CONFIG.check_dt) >= required
    assert yielding["v1"].record.vehicle_clearance >= required
    assert yielding["v0"].record.vehicle_clearance == math.inf


def test_yielding_references_keep_apart_between_nodes_too():
    """random-2v-seed20000066: with OBCA against the earlier reference at the collocation nodes only, the
    bodies overlapped by 0.029 m at t = 9.4 s, between two nodes."""
    from rlcr.scenario import random_scenario
    from rlcr.strategy.search import SearchConfig, search_strategy

    scenario = random_scenario(2, 20_000_066)
    strategy = search_strategy(scenario, SearchConfig(body_gap=0.3)).strategy
    solutions = solve_references(scenario, strategy, CONFIG)
    later = next(s for s in solutions.values() if s.record.yielded_to)
    assert later.record.alone_because == "" and later.record.rounds > 1  # check points were added
    required = scenario.safety_distance + CONFIG.vehicle_margin - CONFIG.check_tolerance
    assert _closest_bodies(scenario, solutions, dt=CONFIG.check_dt) >= required
    # between the check samples a few millimetres less, where it overlapped by 0.029 m before
    assert _closest_bodies(scenario, solutions, dt=CONFIG.check_dt / 5) >= required - 0.005


def test_a_vehicle_whose_reference_cannot_yield_goes_first_and_the_others_yield_to_it(monkeypatch):
    """random-2v-seed60000003: v0 (6 steps) reverses into its spot while v1 (10 steps) drives past it into
    the aisle below. Solved after v0, v1 cannot keep away from it (IPOPT: infeasible), and alone its
    reference ran through v0's by 1.5 m: the closed loop jammed for 40 s (random-1000). Solved first, v1's
    reference is the same (the very solve of the first order, remembered), and v0's keeps away from it."""
    import rlcr.planning.reference as reference_module
    from rlcr.scenario import random_scenario
    from rlcr.strategy.search import SearchConfig, search_strategy

    scenario = random_scenario(2, 60_000_003)
    strategy = search_strategy(scenario, SearchConfig(body_gap=0.3)).strategy
    first_set = solve_references(scenario, strategy, replace(CONFIG, yield_reorders=0))
    assert first_set["v0"].record.yielded_to == () and first_set["v1"].record.alone_because
    assert _closest_bodies(scenario, first_set) < -1.0
    solved, solve = [], reference_module._solve
    monkeypatch.setattr(reference_module, "_solve", lambda scenario, layout, *args: solved.append(
        (layout.vehicle_id, tuple(o.vehicle_id for o in layout.others))) or solve(scenario, layout, *args))
    reordered = solve_references(scenario, strategy, CONFIG)
    # v0 alone, v1 after v0 (infeasible), v1 alone; then v1 first: the same solve, not made again; v0 after v1
    assert solved == [("v0", ()), ("v1", ("v0",)), ("v1", ()), ("v0", ("v1",))]
    assert np.array_equal(reordered["v1"].reference.states.values, first_set["v1"].reference.states.values)
    assert reordered["v1"].record.yielded_to == () and reordered["v0"].record.yielded_to == ("v1",)
    assert not any(s.record.alone_because for s in reordered.values())
    assert np.allclose(np.diff(reordered["v0"].reference.step_times), CONFIG.step_duration)  # the paper's Ts
    required = scenario.safety_distance + CONFIG.vehicle_margin - CONFIG.check_tolerance
    assert _closest_bodies(scenario, reordered, dt=CONFIG.check_dt) >= required


def test_a_reference_that_ends_first_keeps_its_end_pose_away_from_an_earlier_one_still_moving():
    """random-4v-seed60000269: v1 (8 steps) cannot yield to v2 (4 steps) and goes first after a reorder; v2,
    solved after it, kept away from it only while v2 itself moved. Its end pose overlapped v1's by 0.71 m
    from t = 12 s, where v1 reversed into its spot until t = 24 s: in random-1000's closed loop v1 stood
    2.4 m short of its goal for 40 s (timeout). The held end pose now keeps away until v1's reference ends."""
    from rlcr.planning.reference_problem import hold_times
    from rlcr.scenario import random_scenario
    from rlcr.strategy.search import SearchConfig, search_strategy

    scenario = random_scenario(4, 60_000_269)
    strategy = search_strategy(scenario, SearchConfig(body_gap=0.3)).strategy
    assert strategy.of("v2").n_steps < strategy.of("v1").n_steps
    first = solve_reference(scenario, strategy.of("v1"), CONFIG)
    later = solve_reference(scenario, strategy.of("v2"), CONFIG, {"v1": first.reference})
    assert later.record.yielded_to == ("v1",) and later.record.alone_because == ""
    assert later.reference.duration < first.reference.duration
    required = scenario.safety_distance + CONFIG.vehicle_margin - CONFIG.check_tolerance
    solutions = {"v1": first, "v2": later}
    assert _closest_bodies(scenario, solutions, dt=CONFIG.check_dt) >= required  # until v1 ends, at 24 s
    assert later.record.vehicle_clearance >= required
    assert later.record.vehicle_clearance == pytest.approx(_closest_bodies(scenario, solutions,
                                                                           dt=CONFIG.check_dt), abs=1e-9)
    # the hold times: at the nodes' mean spacing after v2's end, v1's end included
    times = hold_times(later.reference.duration, first.reference.duration, CONFIG)
    assert times[0] > later.reference.duration and times[-1] == first.reference.duration
    assert np.allclose(np.diff(times)[:-1], CONFIG.step_duration / (CONFIG.elements_per_step * CONFIG.degree))


def test_the_overlap_script_reports_every_pair_until_the_later_end(capsys):
    """eval/reference_overlap.py on paper-2v: one pair, apart by at least d_min, as its JSON line says."""
    import json

    from conftest import load_eval_script

    assert load_eval_script("reference_overlap").main(["paper-2v"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures["bench"] == "reference_overlap" and list(figures["pairs"]) == ["v1-v2"]
    assert figures["pairs"]["v1-v2"]["distance_m"] >= 0.05 and figures["below_d_min"] == []
    assert any(line.startswith("  v1-v2: closest ") for line in lines)


def test_hold_times_are_empty_when_the_earlier_reference_ends_first():
    from rlcr.planning.reference_problem import hold_times

    assert hold_times(12.0, 12.0, CONFIG).size == 0 and hold_times(12.0, 9.0, CONFIG).size == 0
    assert hold_times(12.0, 12.1, CONFIG).tolist() == [12.1]


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_yield_reorders_must_be_a_whole_number(bad):
    with pytest.raises(ValueError, match="yield_reorders must be a whole number >= 0"):
        ReferenceConfig(yield_reorders=bad)


def test_start_margins_must_lie_between_zero_and_the_margin():
    assert ReferenceConfig(start_vehicle_margin=0.0, start_obca_margin=0.01).start_vehicle_margin == 0.0
    for bad in ({"start_vehicle_margin": -0.01}, {"start_vehicle_margin": 0.2}, {"start_obca_margin": 0.02},
                {"start_obca_margin": float("nan")}):
        with pytest.raises(ValueError, match="start_"):
            ReferenceConfig(**bad)


def test_a_reference_that_cannot_keep_away_is_solved_alone_or_raises_if_asked(scenario, v1_strategy,
                                                                              v1_solution):
    """Another vehicle on v1's own reference: keeping away from it is infeasible from the first node."""
    blocker = {"x": v1_solution.reference}
    alone = solve_reference(scenario, v1_strategy, CONFIG, blocker)
    assert alone.record.alone_because and alone.record.yielded_to == ()
    np.testing.assert_allclose(alone.reference.sample([0.0, 6.0, 12.0]),
                               v1_solution.reference.sample([0.0, 6.0, 12.0]), atol=1e-6)
    with pytest.raises(ReferenceSolveError):
        solve_reference(scenario, v1_strategy, CONFIG, blocker, alone_if_infeasible=False)
