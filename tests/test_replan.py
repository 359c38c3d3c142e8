"""Replanning a stuck vehicle's reference from where it stands, along the rest of its strategy."""

from __future__ import annotations

import numpy as np

from rlcr.geometry import front_axle
from rlcr.grid.world import apply_action
from rlcr.planning.reference import ReferenceConfig, solve_reference
from rlcr.planning.replan import Replanner
from rlcr.scenario import load_scenario
from rlcr.strategy.core import VehicleStrategy
from rlcr.strategy.sets import strategy_sets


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
