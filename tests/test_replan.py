"""Replanning a stuck vehicle's reference from where it stands, along the rest of its strategy."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rlcr.core.geometry import front_axle
from rlcr.grid.world import apply_action
from rlcr.planning.reference import ReferenceConfig, solve_reference
from rlcr.planning.replan import Replanner
from rlcr.scenario import load_scenario
from rlcr.strategy.core import VehicleStrategy
from rlcr.strategy.sets import strategy_sets

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses


def test_replan_starts_at_the_state_and_follows_the_remaining_strategy_sets():
    scenario = load_scenario("paper-2v")
    task = scenario.task("v1")
    placements = [task.grid_start]
    for action in (2, 3, 3, 2, 2):  # west along the aisle, a left turn south, into bottom spot 6
        placements.append(apply_action(placements[-1], action))
    strategy = VehicleStrategy("v1", tuple(placements))
    config = ReferenceConfig()
    original = solve_reference(scenario, strategy, config).reference
    # stuck half a metre off its reference, 4 s in (step 1 of 5 runs from 3 s to 6 s)
    state = original.sample([4.0])[0]
    state[1] += 0.5
    state[3:] = 0.0
    replanner = Replanner(scenario, strategy, config)
    fresh = replanner.replan(state, original, 4.0)
    assert fresh is not None
    np.testing.assert_allclose(fresh.sample([0.0])[0, :3], state[:3], atol=1e-6)
    np.testing.assert_allclose(fresh.step_times, config.step_duration * np.arange(5))  # steps 2..5 remain
    tail = VehicleStrategy("v1", tuple(placements[1:]))
    sets = strategy_sets(tail, scenario.lot.grid, config.shrink)
    states = fresh.sample(fresh.step_times)
    assert sets.satisfied(states[:, :2], front_axle(states, scenario.vehicle.wheelbase), tol=1e-6)[1:].all()
    assert task.target.contains(fresh.sample([fresh.duration])[0], heading_tol=1e-3)
    # replanning again, from the new reference, goes on from where that one stands
    again = replanner.replan(fresh.sample([3.5])[0], fresh, 3.5)
    np.testing.assert_allclose(again.step_times, config.step_duration * np.arange(4))


def test_a_reference_seen_from_a_later_time_is_the_same_trajectory_shifted():
    scenario = load_scenario("paper-2v")
    task = scenario.task("v1")
    placements = [task.grid_start]
    for action in (2, 3, 3, 2, 2):
        placements.append(apply_action(placements[-1], action))
    reference = solve_reference(scenario, VehicleStrategy("v1", tuple(placements)),
                                ReferenceConfig()).reference
    later = reference.from_time(4.0)
    times = np.array([0.0, 1.3, 7.9, reference.duration - 4.0, 100.0])
    np.testing.assert_allclose(later.sample(times), reference.sample(times + 4.0))
    np.testing.assert_allclose(later.sample_inputs(times[:3]), reference.sample_inputs(times[:3] + 4.0))
    np.testing.assert_allclose(later.step_times, reference.step_times - 4.0)


def test_a_replan_keeps_away_from_a_parked_neighbour_backing_out_a_step_if_it_must():
    """random-4v-seed20000008: v0 wedged 0.125 m from v1, parked at its goal. Solved alone (as before), the
    new reference runs through v1's body; yielding (from its current step, or backing out from the one
    before), it keeps d_min."""
    from rlcr.core.geometry import body_corners, polygon_distances
    from rlcr.planning.reference import solve_references
    from rlcr.scenario import random_scenario
    from rlcr.strategy.search import SearchConfig, search_strategy

    scenario = random_scenario(4, 20_000_008)
    strategy = search_strategy(scenario, SearchConfig(body_gap=0.3)).strategy
    config = ReferenceConfig()
    references = {v: s.reference for v, s in solve_references(scenario, strategy, config).items()}
    # where it stood, 13.8 s in, 10.5 s along its reference
    state = np.array([23.495, 15.514, 0.564, 0.0, 0.0])

    def closest_to_others(fresh, others, clock):
        t = np.arange(0.0, fresh.duration, 0.05)
        mine = body_corners(fresh.sample(t), scenario.vehicle)
        return min(polygon_distances(mine, body_corners(r.sample(t + clock), scenario.vehicle)).min()
                   for v, r in others.items() if v != "v0")

    alone = Replanner(scenario, strategy.of("v0"), config).replan(state, references["v0"], 10.5, 13.8)
    assert closest_to_others(alone, references, 13.8) < 0
    fresh = Replanner(scenario, strategy.of("v0"), config, references).replan(state, references["v0"],
                                                                               10.5, 13.8)
    np.testing.assert_allclose(fresh.sample([0.0])[0, :3], state[:3], atol=1e-6)
    assert closest_to_others(fresh, references, 13.8) >= scenario.safety_distance
    # this step or, backing out, the one before
    assert len(fresh.step_times) - len(alone.step_times) in (0, 1)


def test_a_replan_keeps_the_mpc_obstacle_margin_after_its_first_element():
    """random-3v-seed20000028: v2 stopped 22.2 s in, its left side at the MPC's margin from the corner of a
    parked row and its right front near v0, parked at its goal. Replanned with the run's reference settings,
    the new reference slid along that corner at d_min + obca_margin, closer than the MPC keeps, and the car
    never moved; with `replan_settings` it first asks only for the room it has, then for the MPC's margin."""
    from rlcr.control.mpc_problem import MpcConfig
    from rlcr.core.geometry import body_corners, polygon_distances
    from rlcr.planning.reference import solve_references
    from rlcr.planning.replan import ReplanConfig, replan_settings
    from rlcr.scenario import random_scenario
    from rlcr.strategy.search import SearchConfig, search_strategy

    scenario = random_scenario(3, 20_000_028)
    strategy = search_strategy(scenario, SearchConfig(body_gap=0.3)).strategy
    config = ReferenceConfig()
    references = {v: s.reference for v, s in solve_references(scenario, strategy, config).items()}
    state = np.array([20.53, 14.36, 2.59, 0.0, 0.0])  # where it stood, 19 s along its reference
    mpc_margin = MpcConfig().obstacle_margin(scenario.vehicle)

    def obstacle_gap(fresh, after):
        corners = body_corners(fresh.sample(np.arange(after, fresh.duration, 0.02)), scenario.vehicle)
        return min(polygon_distances(corners, o.vertices).min() for o in scenario.lot.obstacle_polytopes)

    before = Replanner(scenario, strategy.of("v2"), config, references).replan(state, references["v2"],
                                                                                19.0, 22.2)
    assert obstacle_gap(before, 1.0) < scenario.safety_distance + mpc_margin
    settings = replan_settings(config, ReplanConfig(), config.step_duration, mpc_margin)
    fresh = Replanner(scenario, strategy.of("v2"), settings, references).replan(state, references["v2"],
                                                                                 19.0, 22.2)
    np.testing.assert_allclose(fresh.sample([0.0])[0, :3], state[:3], atol=1e-6)
    assert obstacle_gap(fresh, 0.0) >= scenario.safety_distance
    assert obstacle_gap(fresh, 1.0) >= scenario.safety_distance + mpc_margin


def test_replan_settings_cap_the_iterations_and_raise_the_obstacle_margin():
    from rlcr.core.config import ConfigError
    from rlcr.core.solver import SolverOptions
    from rlcr.planning.replan import ReplanConfig, replan_settings

    config = ReferenceConfig(slower_step_durations=(3.5, 4.0, 5.0))
    settings = replan_settings(config, ReplanConfig(max_iter=200, extra_margin=0.02), 3.5, 0.03)
    assert settings.solver == SolverOptions(max_iter=200) and settings.obca_margin == pytest.approx(0.05)
    assert settings.step_duration == 3.5 and settings.slower_step_durations == (4.0, 5.0)
    low = replace(config, solver=SolverOptions(max_iter=50))
    assert replan_settings(low, ReplanConfig(), 3.0, 0.0).solver.max_iter == 50
    warm_capped = replace(config, solver=SolverOptions(max_iter=1000, warm_max_iter=500))
    assert replan_settings(warm_capped, ReplanConfig(max_iter=200), 3.0, 0.0).solver.warm_max_iter == 200
    for bad in ({"start_slack": -0.01}, {"extra_margin": float("inf")}, {"max_iter": 0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            ReplanConfig(**bad)
