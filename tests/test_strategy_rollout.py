"""Policy roll-outs: a scripted pure policy replays the search's strategy, every vehicle's own copy of the
world gives the same steps, stuck or broken policies fail with clear errors, and the shield's yielding
rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rlcr.grid.episode import GridEpisode, GridFrames
from rlcr.grid.observe import Observer
from rlcr.grid.world import GridTask, resolve
from rlcr.scenario import Placement, Scenario, load_scenario, random_scenario
from rlcr.strategy.core import Strategy, StrategyError
from rlcr.strategy.replay import joint_actions, replay_strategy
from rlcr.strategy.rollout import GridPolicy, rollout_for_vehicle, rollout_strategy, shielded_actions
from rlcr.strategy.search import search_strategy

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

STOP_ACTION, FORWARD, BACKWARD = 0, 2, 5


class LookupPolicy:
    """A pure policy that maps each observation met along a given strategy to that vehicle's action there."""

    def __init__(self, scenario: Scenario, strategy: Strategy, obs_mode: str = "grid"):
        self.obs_mode = obs_mode
        task = GridTask.from_scenario(scenario)
        episode = GridEpisode(task)
        observe = Observer(obs_mode)
        self.table: dict[bytes, int] = {}
        for actions in joint_actions(scenario, strategy):
            obs = observe(GridFrames.from_episodes(task.walls, [episode], episode.n_vehicles))[0]
            for i in np.flatnonzero(episode.driving):
                self.table[obs[i].tobytes()] = actions[i]
            episode.step(actions)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.array([self.table.get(o.tobytes(), 0) for o in obs], dtype=np.int64)


class ConstantPolicy:
    def __init__(self, action: int, obs_mode: str = "grid"):
        self.action, self.obs_mode = action, obs_mode

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.full(len(obs), self.action, dtype=np.int64)


@pytest.mark.parametrize(("name", "obs_mode"),
                         [("paper-4v", "grid"), ("paper-3v", "grid"), ("paper-2v", "rgb")])
def test_rollout_of_a_scripted_policy_reproduces_the_search_strategy(name, obs_mode):
    scenario = load_scenario(name)
    searched = search_strategy(scenario).strategy
    rolled = rollout_strategy(scenario, LookupPolicy(scenario, searched, obs_mode))
    assert rolled.source == "policy"
    assert rolled.vehicles == searched.vehicles
    replay_strategy(scenario, rolled)


@pytest.mark.parametrize("scenario", [load_scenario("paper-4v"), random_scenario(4, 1)], ids=lambda s: s.name)
def test_every_vehicles_own_copy_gives_the_shared_rollout(scenario):
    policy = LookupPolicy(scenario, search_strategy(scenario).strategy)
    shared = rollout_strategy(scenario, policy)
    for vid in scenario.vehicle_ids:
        assert rollout_for_vehicle(scenario, policy, vid) == shared.of(vid)


def test_copies_agree_for_an_untrained_network_too():
    from rlcr.rl.config import NETWORKS
    from rlcr.rl.networks import build_network
    from rlcr.rl.policy import GreedyPolicy

    scenario = load_scenario("paper-3v")
    shape = Observer("grid").shape(scenario.lot.walls)
    torch.manual_seed(0)
    policy: GridPolicy = GreedyPolicy(build_network(next(iter(NETWORKS)), shape, 7).eval(), "grid", shape)
    outcomes = []
    for vid in (None, *scenario.vehicle_ids):
        try:
            result = (rollout_strategy(scenario, policy) if vid is None
                      else rollout_for_vehicle(scenario, policy, vid))
            outcomes.append(result if vid is None else ("ok", result))
        except StrategyError as exc:
            outcomes.append(("error", str(exc)))
    first = outcomes[0]
    if isinstance(first, Strategy):
        assert all(o == ("ok", first.of(v)) for o, v in zip(outcomes[1:], scenario.vehicle_ids))
    else:
        assert all(o == first for o in outcomes[1:])


def test_policy_that_only_stops_fails_naming_every_stuck_vehicle():
    scenario = load_scenario("paper-4v")
    with pytest.raises(StrategyError, match=r"vehicles \['v0', 'v1', 'v2', 'v3'\] still not at their goals "
                                            r"after 1 step;.*repeats that of step 0"):
        rollout_strategy(scenario, ConstantPolicy(0))


def test_step_cap_names_the_vehicles_still_driving():
    scenario = load_scenario("paper-4v")
    policy = LookupPolicy(scenario, search_strategy(scenario).strategy)
    # After 5 of the 7 steps, v1 (4 steps) is parked and the other three still drive.
    with pytest.raises(StrategyError, match=r"vehicles \['v0', 'v2', 'v3'\] still not at their goals after "
                                            r"5 steps \(the step cap\)"):
        rollout_strategy(scenario, policy, max_steps=5)


def test_policy_with_bad_actions_or_observation_mode_is_rejected():
    scenario = load_scenario("paper-2v")
    with pytest.raises(StrategyError, match=r"policy returned actions \[9, 9\]"):
        rollout_strategy(scenario, ConstantPolicy(9))
    with pytest.raises(StrategyError, match="policy observes 'pixels'"):
        rollout_strategy(scenario, ConstantPolicy(0, obs_mode="pixels"))
    with pytest.raises(StrategyError, match="no vehicle 'v7'"):
        rollout_for_vehicle(scenario, ConstantPolicy(0), "v7")


# ---------------------------------------------------------------- the shield


def _head_on() -> tuple[np.ndarray, tuple[Placement, ...]]:
    """An open 8 x 3 grid; a faces east with its front at (2, 1), b faces west with its front at (3, 1)."""
    return np.zeros((8, 3), dtype=bool), (Placement((2, 1), (1, 1)), Placement((3, 1), (4, 1)))


def _scores(best: int, second: int, gap: float) -> np.ndarray:
    """Q-values ranking `best` first, `second` `gap` below it, the rest further down."""
    q = np.full(7, -20.0)
    q[best], q[second] = 10.0, 10.0 - gap
    return q


@pytest.mark.parametrize("a_gap, b_gap, expected",
                         [(5.0, 1.0, [FORWARD, BACKWARD]), (1.0, 5.0, [BACKWARD, FORWARD])])
def test_the_shield_makes_the_vehicle_with_less_to_lose_yield(a_gap, b_gap, expected):
    walls, placements = _head_on()
    q = np.stack([_scores(FORWARD, BACKWARD, a_gap), _scores(FORWARD, BACKWARD, b_gap)])
    # greedy bounces
    assert resolve(walls, placements, [FORWARD, FORWARD], [True, True]).collided == (True, True)
    joint = shielded_actions(walls, placements, np.array([0, 1]), q, set())
    assert joint == expected
    assert not any(resolve(walls, placements, joint, [True, True]).collided)


def test_the_shield_avoids_a_joint_state_already_met_and_falls_back_to_greedy_when_nothing_is_left():
    walls, placements = _head_on()
    q = np.stack([_scores(BACKWARD, STOP_ACTION, 5.0), _scores(BACKWARD, STOP_ACTION, 1.0)])
    backed = resolve(walls, placements, [BACKWARD, BACKWARD], [True, True]).placements
    assert shielded_actions(walls, placements, np.array([0, 1]), q, set()) == [BACKWARD, BACKWARD]
    assert shielded_actions(walls, placements, np.array([0, 1]), q, {backed}) == [BACKWARD, STOP_ACTION]
    every = {resolve(walls, placements, [a, b], [True, True]).placements for a in range(7) for b in range(7)}
    assert shielded_actions(walls, placements, np.array([0, 1]), q, every) == [BACKWARD, BACKWARD]  # greedy


def test_the_shielded_rollout_resolves_where_the_greedy_one_loops_and_every_copy_agrees():
    from rlcr.rl.policy import GENERALIST_MODEL, load_policy

    policy = load_policy(GENERALIST_MODEL)
    scenario = random_scenario(4, 900_000)  # a training-range seed: the greedy roll-out repeats its step 2
    with pytest.raises(StrategyError, match="greedy policy would loop forever"):
        rollout_strategy(scenario, policy)
    shared = rollout_strategy(scenario, policy, shielded=True)
    shared.check_against(scenario)
    replay_strategy(scenario, shared)  # no wall hit, no bounce
    for vid in scenario.vehicle_ids:
        assert rollout_for_vehicle(scenario, policy, vid, shielded=True) == shared.of(vid)
    with pytest.raises(StrategyError, match="ranks actions by the policy's q_values"):
        rollout_strategy(scenario, ConstantPolicy(0), shielded=True)


def test_a_vehicle_of_lower_priority_gives_way_even_if_it_was_not_bounced():
    """a drives east into the cell b backs out of; b's back would go where c stands (c stops: it is not
    bounced, b is). c has the least to lose, so c backs off and a and b keep their best actions."""
    walls = np.zeros((10, 3), dtype=bool)
    a, b, c = Placement((2, 1), (1, 1)), Placement((3, 1), (4, 1)), Placement((5, 1), (6, 1))
    q = np.stack([_scores(FORWARD, STOP_ACTION, 5.0), _scores(BACKWARD, STOP_ACTION, 3.0),
                  _scores(STOP_ACTION, BACKWARD, 1.0)])
    greedy = resolve(walls, (a, b, c), [FORWARD, BACKWARD, STOP_ACTION], [True] * 3)
    assert greedy.collided == (True, True, False)  # b backs into c, and a into b, who is bounced back
    joint = shielded_actions(walls, (a, b, c), np.array([0, 1, 2]), q, set())
    assert joint == [FORWARD, BACKWARD, BACKWARD]
    assert not any(resolve(walls, (a, b, c), joint, [True] * 3).collided)
