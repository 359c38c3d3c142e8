"""Strategies as data: JSON round trip, malformed files, and the strategy-guided sets in metres."""

import json

import numpy as np
import pytest

from rlcr.scenario import GridLayout, Placement, load_scenario
from rlcr.strategy.core import Strategy, StrategyError, VehicleStrategy
from rlcr.strategy.search import search_strategy
from rlcr.strategy.sets import strategy_sets

P = Placement


def test_json_round_trip_keeps_every_cell(tmp_path):
    strategy = search_strategy(load_scenario("paper-4v")).strategy
    path = strategy.save(tmp_path / "s.json")
    assert Strategy.load(path) == strategy
    data = json.loads(path.read_text())
    assert data["vehicles"]["v0"]["cells"][0] == [[6, 8], [6, 7]]  # [front, back] of Table I's grid start
    assert data["vehicles"]["v0"]["cells"][-1] == [[12, 6], [11, 6]]
    assert [len(v["cells"]) - 1 for v in data["vehicles"].values()] == [7, 4, 6, 6]


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "holds a JSON object"),
    ('{"format": 99, "scenario": "s", "source": "search", "vehicles": {}}', "unsupported strategy format 99"),
    ('{"format": 1, "scenario": "s", "source": "search"}', "malformed strategy JSON"),
    ('{"format": 1, "scenario": "s", "source": "search", "vehicles": {"v0": {"cells": []}}}',
     "'v0' has no cells"),
    (('{"format": 1, "scenario": "s", "source": "search", '
      '"vehicles": {"v0": {"cells": [[["a", 1], [2, 3]]]}}}'),
     "malformed strategy JSON"),
    ('{"format": 1, "scenario": "s", "source": "search", "vehicles": {"v0": {"cells": [[[1, 2]]]}}}',
     "malformed strategy JSON"),
])
def test_malformed_strategy_file_is_a_clear_error(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(StrategyError, match=message):
        Strategy.load(path)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(StrategyError, match="cannot read"):
        Strategy.load(tmp_path / "nothere.json")


def test_strategy_that_does_not_fit_the_scenario_is_named():
    scenario = load_scenario("paper-2v")
    strategy = search_strategy(scenario).strategy
    wrong = Strategy(strategy.scenario, strategy.source,
                     (strategy.of("v1"), VehicleStrategy("v2", strategy.of("v2").placements[:-1])))
    with pytest.raises(StrategyError, match="vehicle 'v2' ends on .* not its grid_goal"):
        wrong.check_against(scenario)


def test_sets_are_the_shrunk_squares_of_the_back_and_front_cells_in_metres():
    grid = GridLayout()  # 2.5 m cells from the origin
    strategy = VehicleStrategy("v1", (P((6, 5), (6, 4)), P((6, 4), (6, 3))))
    sets = strategy_sets(strategy, grid, shrink=0.5)
    # cell (6, 4) = [15, 17.5] x [10, 12.5]
    np.testing.assert_allclose(sets.back[0], [[15.5, 17.0], [10.5, 12.0]])
    np.testing.assert_allclose(sets.front[0], [[15.5, 17.0], [13.0, 14.5]])  # cell (6, 5)
    np.testing.assert_allclose(sets.back[1], [[15.5, 17.0], [8.0, 9.5]])  # cell (6, 3)
    assert sets.n_steps == 1
    rear = np.array([[16.25, 11.25], [16.25, 8.75]])  # cell centres
    front = rear + [0.0, 2.5]  # wheelbase 2.5 m, heading north
    assert sets.satisfied(rear, front).all()
    assert not sets.satisfied(rear + [0.8, 0.0], front + [0.8, 0.0]).any()  # 0.8 m east: outside the shrink


def test_shrink_must_leave_a_box():
    with pytest.raises(StrategyError, match="shrink must be in"):
        strategy_sets(VehicleStrategy("v", (P((1, 6), (2, 6)),)), GridLayout(), shrink=1.25)
