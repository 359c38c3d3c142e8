"""ParkingGridEnv: PettingZoo API, episodes (goal removal, truncation), determinism, observations,
pictures."""

from dataclasses import replace

import numpy as np
import pytest
from grid_scenarios import two_car_scenario
from pettingzoo.test import parallel_api_test

from rlcr.grid.env import ParkingGridEnv
from rlcr.grid.episode import GridEpisode, GridFrames
from rlcr.grid.observe import GRID_CHANNELS, PAIRED_GRID_CHANNELS, Observer
from rlcr.grid.render import VEHICLE_COLOURS, WALL_COLOUR, render_global
from rlcr.grid.world import GridTask
from rlcr.scenario import ScenarioError, load_scenario, paper_lot, random_scenario


def pixel(picture_hwc, cell, ppc=10, ny=14):
    """The colour at the centre of a cell of a (H, W, 3) picture."""
    x, y = cell
    return tuple(int(c) for c in picture_hwc[(ny - 1 - y) * ppc + ppc // 2, x * ppc + ppc // 2])


@pytest.mark.parametrize("obs_mode", ["grid", "grid-paired", "rgb"])
def test_pettingzoo_parallel_api(obs_mode):
    parallel_api_test(ParkingGridEnv("paper-4v", obs_mode=obs_mode), num_cycles=100)


def test_agents_spaces_and_reset_infos():
    env = ParkingGridEnv("paper-4v")
    observations, infos = env.reset(seed=3)
    assert env.possible_agents == ["v0", "v1", "v2", "v3"] == env.agents
    assert infos["v0"] == {"front": (6, 8), "back": (6, 7)}
    assert infos["v3"] == {"front": (5, 6), "back": (4, 6)}
    assert env.action_space("v1").n == 7
    for agent, obs in observations.items():
        assert obs.shape == (len(GRID_CHANNELS), 14, 14) and obs.dtype == np.float32
        assert env.observation_space(agent).contains(obs)


def test_bad_arguments_are_refused():
    with pytest.raises(ScenarioError, match="no built-in scenario"):
        ParkingGridEnv("no-such-scenario")
    with pytest.raises(ValueError, match="obs_mode"):
        ParkingGridEnv("paper-2v", obs_mode="pixels")
    with pytest.raises(ValueError, match="render_mode"):
        ParkingGridEnv("paper-2v", render_mode="human")
    env = ParkingGridEnv("paper-2v")
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"v1": 0, "v2": 0})
    env.reset()
    with pytest.raises(ValueError, match="missing"):
        env.step({"v1": 0})
    with pytest.raises(ValueError, match="action must be an integer"):
        env.step({"v1": 7, "v2": 0})


def test_goal_removal_and_parked_vehicle_keeps_blocking():
    env = ParkingGridEnv(two_car_scenario())
    env.reset()
    obs, rewards, terminations, truncations, infos = env.step({"a": 2, "b": 2})
    assert terminations == {"a": True, "b": False} and not any(truncations.values())
    assert infos["a"]["reached"] and rewards["a"] == pytest.approx(-1 + 10000)
    assert env.agents == ["b"]
    # b sees a as parked (channel 9), not as a driving vehicle (channel 5)
    parked, others_fronts = obs["b"][GRID_CHANNELS.index("parked vehicles")], obs["b"][5]
    assert parked[13 - 6, 5] == 1 and parked[13 - 6, 4] == 1 and others_fronts.sum() == 0
    obs, rewards, terminations, truncations, infos = env.step({"b": 2})  # into a's front cell
    assert set(obs) == {"b"} and infos["b"]["collided"] and infos["b"]["front"] == (6, 6)
    assert rewards["b"] < -1000
    with pytest.raises(ValueError, match="not live"):
        env.step({"a": 0, "b": 0})


def test_truncation_at_max_steps():
    env = ParkingGridEnv("paper-3v", max_steps=4)
    env.reset()
    for t in range(4):
        _, _, terminations, truncations, _ = env.step({a: 0 for a in env.agents})
        assert not any(terminations.values())
        assert all(truncations.values()) == (t == 3)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="over"):
        env.step({})
    assert ParkingGridEnv("paper-2v").max_steps == 500


def test_same_actions_same_rollout():
    rng = np.random.default_rng(5)
    actions = rng.integers(0, 7, size=(60, 4))

    def rollout(seed):
        env = ParkingGridEnv("paper-4v")
        obs, _ = env.reset(seed=seed)
        trace = [np.stack(list(obs.values()))]
        for row in actions:
            if not env.agents:
                break
            step = env.step({a: int(row[i]) for i, a in enumerate(env.possible_agents) if a in env.agents})
            trace.append((np.stack(list(step[0].values())), step[1], step[4]))
        return trace

    first, second = rollout(0), rollout(1)
    assert len(first) == len(second)
    np.testing.assert_array_equal(first[0], second[0])
    for (o1, r1, i1), (o2, r2, i2) in zip(first[1:], second[1:]):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2 and i1 == i2


def test_reset_into_another_scenario():
    env = ParkingGridEnv("paper-4v")
    env.reset()
    obs, _ = env.reset(options={"scenario": "paper-2v"})
    assert env.possible_agents == ["v1", "v2"] == sorted(obs) and env.scenario.name == "paper-2v"
    env.reset(options={"other": 1})  # keys other than "scenario" are left alone
    assert env.possible_agents == ["v1", "v2"]
    with pytest.raises(ScenarioError):
        env.reset(options={"scenario": "nope"})


def test_grid_observation_channels_are_ego_relative():
    env = ParkingGridEnv("paper-4v")
    obs, _ = env.reset()
    o = obs["v0"]

    def cells(channel):
        rows, cols = np.nonzero(o[channel])
        return {(int(c), int(13 - r)) for r, c in zip(rows, cols)}

    assert cells(1) == {(6, 8)} and cells(2) == {(6, 7)} and cells(3) == {(12, 6)} and cells(4) == {(11, 6)}
    assert cells(5) == {(8, 7), (6, 5), (5, 6)} and cells(6) == {(9, 7), (6, 4), (4, 6)}
    assert cells(7) == {(6, 3), (1, 7), (6, 10)} and cells(8) == {(6, 4), (2, 7), (6, 9)}
    assert cells(9) == set() and len(cells(0)) == 14 * 14 - 36
    # every ego sees the same map with itself swapped into the ego channels
    np.testing.assert_array_equal(obs["v1"][0], o[0])
    assert np.array_equal(obs["v1"][1] + obs["v1"][5], o[1] + o[5])


def _cells(picture):
    rows, cols = np.nonzero(picture)
    return {(int(c), int(13 - r)) for r, c in zip(rows, cols)}


def test_paired_grid_observation_draws_each_other_vehicle_with_its_own_goal():
    env = ParkingGridEnv("paper-4v", obs_mode="grid-paired")
    obs, _ = env.reset()
    assert obs["v0"].shape == (len(PAIRED_GRID_CHANNELS), 14, 14) == (18, 14, 14)
    assert env.observation_space("v0").contains(obs["v0"])
    grid = ParkingGridEnv("paper-4v").reset()[0]["v0"]
    o = obs["v0"]
    np.testing.assert_array_equal(o[:5], grid[:5])  # walls and the ego's own channels as in `grid`
    # v0's others v1, v2, v3 in scenario order, each with its cells and its goal in one group of four
    assert [_cells(o[5 + 4 * k]) for k in range(3)] == [{(8, 7)}, {(6, 5)}, {(5, 6)}]
    assert [_cells(o[8 + 4 * k]) for k in range(3)] == [{(6, 4)}, {(2, 7)}, {(6, 9)}]
    np.testing.assert_array_equal(o[5:17:4].sum(0), grid[5])  # together they are `grid`'s shared channels
    np.testing.assert_array_equal(o[8:17:4].sum(0), grid[8])
    # v1 sees v0 in the first group, v2 and v3 after it
    assert [_cells(obs["v1"][5 + 4 * k]) for k in range(3)] == [{(6, 8)}, {(6, 5)}, {(5, 6)}]


def test_paired_grid_observation_tells_whose_goal_is_whose():
    scenario = load_scenario("paper-3v")
    first, second = scenario.vehicles[1], scenario.vehicles[2]
    swapped = replace(scenario, vehicles=(scenario.vehicles[0], replace(first, grid_goal=second.grid_goal),
                                          replace(second, grid_goal=first.grid_goal)))

    def ego_view(s, mode):
        task = GridTask.from_scenario(s)
        return Observer(mode)(GridFrames.from_episodes(task.walls, [GridEpisode(task)], 3))[0, 0]

    # the others trade goals: `grid` cannot see it, `grid-paired` can
    np.testing.assert_array_equal(ego_view(scenario, "grid"), ego_view(swapped, "grid"))
    assert not np.array_equal(ego_view(scenario, "grid-paired"), ego_view(swapped, "grid-paired"))


def test_paired_grid_observation_parks_arrived_vehicles_and_takes_at_most_three_others():
    env = ParkingGridEnv(two_car_scenario(), obs_mode="grid-paired")
    env.reset()
    obs = env.step({"a": 2, "b": 2})[0]["b"]  # a reaches its goal and parks
    assert _cells(obs[PAIRED_GRID_CHANNELS.index("parked vehicles")]) == {(5, 6), (4, 6)}
    assert obs[5:17].sum() == 0
    frames = GridFrames.from_episodes(paper_lot().walls,
                                      [GridEpisode(GridTask.from_scenario(random_scenario(5, 3)))], 5)
    with pytest.raises(ValueError, match="at most 3 other"):
        Observer("grid-paired")(frames)


def test_rgb_observation_and_global_picture_use_the_papers_colours():
    env = ParkingGridEnv("paper-4v", obs_mode="rgb", render_mode="rgb_array")
    obs, _ = env.reset()
    assert obs["v0"].shape == (3, 140, 140) and obs["v0"].dtype == np.uint8
    orange, cyan = VEHICLE_COLOURS[0], VEHICLE_COLOURS[1]
    ego_v2 = obs["v2"].transpose(1, 2, 0)
    assert pixel(ego_v2, (6, 5)) == orange[0] and pixel(ego_v2, (6, 4)) == orange[1]  # the ego is orange
    assert pixel(ego_v2, (5, 6)) == cyan[0]  # the next vehicle, v3, is cyan
    assert pixel(ego_v2, (0, 0)) == WALL_COLOUR and pixel(ego_v2, (3, 6)) == (0, 0, 0)
    picture = env.render()
    assert picture.shape == (140, 140, 3)
    for k, front in enumerate([(6, 8), (8, 7), (6, 5), (5, 6)]):
        assert pixel(picture, front) == VEHICLE_COLOURS[k][0]
    assert pixel(picture, (6, 7)) == orange[1]  # back darker than front
    goal_centre = pixel(picture, (12, 6))
    corner = tuple(int(c) for c in picture[(13 - 6) * 10 + 1, 12 * 10 + 1])
    assert goal_centre == orange[0] and corner == (0, 0, 0)  # a goal is a circle, not a square
    big = render_global(env.frames(), 40)
    assert big.shape == (560, 560, 3) and pixel(big, (6, 8), ppc=40) == orange[0]


def test_pixels_per_cell_is_configurable():
    env = ParkingGridEnv("paper-2v", obs_mode="rgb", pixels_per_cell=4)
    obs, _ = env.reset()
    assert obs["v1"].shape == (3, 56, 56) and env.observation_space("v1").shape == (3, 56, 56)
    with pytest.raises(ValueError, match="pixels_per_cell"):
        Observer("rgb", 0)


def test_render_without_render_mode_returns_none():
    env = ParkingGridEnv("paper-2v")
    env.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
