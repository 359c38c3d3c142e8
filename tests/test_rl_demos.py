"""Demonstrations from the exact search (DQfD): optimal replayable actions, the large-margin loss, training
with them; DAgger: the search labels the states of the policy's own failed roll-outs."""

import numpy as np
import pytest
import torch
from grid_scenarios import two_car_scenario

from rlcr.grid.observe import GRID_CHANNELS
from rlcr.grid.world import apply_action
from rlcr.rl.config import ConfigError, DQNConfig
from rlcr.rl.demos import dagger_round, expert_transitions, generate_demonstrations, greedy_visited_states
from rlcr.rl.dqn import gradient_step, large_margin_loss, train
from rlcr.rl.networks import build_network
from rlcr.rl.replay import ReplayBuffer
from rlcr.rl.rewards import ego_goal_distance
from rlcr.rl.scenarios import demonstration_scenario, scenario_at
from rlcr.scenario import random_scenario
from rlcr.strategy.replay import joint_actions
from rlcr.strategy.search import search_strategy

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

OBS_SHAPE = (10, 14, 14)


def test_expert_transitions_follow_the_search_optimum_to_every_goal():
    config = DQNConfig(scenarios="random")
    scenario = random_scenario(3, 12)
    optimum = search_strategy(scenario).strategy
    obs, actions, returns, next_obs, discount = expert_transitions(scenario, config)
    # one transition per vehicle per step of its optimal strategy, with the search's actions (waits included)
    assert len(actions) == optimum.total_steps
    plan = joint_actions(scenario, optimum)
    lengths = [optimum.lengths[vid] for vid in scenario.vehicle_ids]
    expected = [row[i] for t, row in enumerate(plan) for i in range(len(row)) if t < lengths[i]]
    assert actions.tolist() == expected
    # each vehicle ends on its goal exactly once, and only there is nothing bootstrapped
    arrived = discount == 0
    assert arrived.sum() == len(scenario.vehicles)
    assert np.all(ego_goal_distance(next_obs[arrived]) == 0)
    assert np.all(ego_goal_distance(next_obs[~arrived]) > 0)
    assert np.allclose(discount[~arrived], config.gamma)
    assert obs.dtype == next_obs.dtype == np.uint8 and obs.shape[1:] == OBS_SHAPE
    assert np.all(returns[arrived] > 5)  # the goal reward, scaled


def test_generated_demonstrations_are_seeded():
    config = DQNConfig(scenarios="random", demo_scenarios=3, seed=5)
    a = generate_demonstrations(config, lambda m: None)
    b = generate_demonstrations(config, lambda m: None)
    assert a.size == a.capacity > 0
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.obs, b.obs)
    c = generate_demonstrations(DQNConfig(scenarios="random", demo_scenarios=3, seed=6), lambda m: None)
    assert a.size != c.size or not np.array_equal(a.obs, c.obs)


def test_large_margin_loss_is_zero_only_past_the_margin():
    q = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.0, 0.0]])
    expert = torch.tensor([0, 0, 2])
    # row 0: ahead by 1 > 0.8 -> 0; row 1: ahead by 0.5 -> 0.3; row 2: tie -> 0.8
    assert large_margin_loss(q, expert, 0.8).item() == pytest.approx((0.0 + 0.3 + 0.8) / 3)


def test_margin_loss_decreases_and_the_greedy_action_becomes_the_experts():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    n = 32
    obs = (rng.random((n, *OBS_SHAPE)) < 0.2).astype(np.uint8)
    actions = rng.integers(0, 7, n)
    demos = ReplayBuffer(n, OBS_SHAPE)
    demos.add(obs, actions, np.zeros(n), obs, np.zeros(n))
    online, target = build_network("grid-cnn", OBS_SHAPE), build_network("grid-cnn", OBS_SHAPE)
    optimizer = torch.optim.Adam(online.parameters(), lr=1e-3)
    batch = demos.sample(n, np.random.default_rng(1))

    def margin_loss() -> float:
        with torch.no_grad():
            return large_margin_loss(online(batch.obs), batch.actions, 0.8).item()

    before = margin_loss()
    for _ in range(60):
        gradient_step(online, target, optimizer, batch, 10.0, n_expert=n)
    assert margin_loss() < 0.2 * before
    with torch.no_grad():
        assert torch.equal(online(batch.obs).argmax(1), batch.actions)


def test_training_with_demonstrations_pretrains_and_mixes_them_in():
    config = DQNConfig(scenarios="random", total_steps=200, n_worlds=2, learning_starts=100, batch_size=16,
                       eval_period=0, eval_max_steps=5, demo_scenarios=2, demo_pretrain_steps=20,
                       demo_batch_fraction=0.5)
    result = train(config, progress_bar=False, log=lambda m: None)
    assert result.gradient_steps > 20


def test_pretraining_needs_demonstrations():
    with pytest.raises(ConfigError, match="demo_scenarios"):
        DQNConfig(demo_pretrain_steps=10)


class _ConstantPolicy:
    """A policy that takes one action everywhere (the roll-out protocol: obs_mode and act)."""

    obs_mode = "grid"

    def __init__(self, action: int):
        self.action = action

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.full(len(obs), self.action)


def test_greedy_visited_states_stop_at_the_first_repeat():
    scenario = two_car_scenario()
    a_start, b_start = (v.grid_start for v in scenario.vehicles)
    a_goal = scenario.vehicles[0].grid_goal
    # forward: a parks on its goal while b closes up behind it, then b runs into it and bounces back,
    # repeating the joint state
    states, resolved = greedy_visited_states(scenario, _ConstantPolicy(2), 60)
    assert states == [(a_start, b_start), (a_goal, apply_action(b_start, 2))] and not resolved
    states, resolved = greedy_visited_states(random_scenario(1, 4), _ConstantPolicy(0), 60)
    assert len(states) == 1 and not resolved  # stopping repeats the start at once


def test_dagger_labels_a_mid_episode_state_with_the_searchs_next_step():
    scenario = two_car_scenario()
    a_goal, b_start = scenario.vehicles[0].grid_goal, scenario.vehicles[1].grid_start
    config = DQNConfig(scenarios="random")
    at_state = scenario_at(scenario, (a_goal, b_start))
    obs, actions, *_ = expert_transitions(at_state, config, max_joint_steps=1)
    # a is parked on its goal: only b drives, and it takes the search's first step from this joint state
    assert actions.tolist() == [joint_actions(at_state, search_strategy(at_state).strategy)[0][1]]
    assert obs[0][GRID_CHANNELS.index("parked vehicles")].sum() == 2
    # a vehicle one forward move from its goal is labelled forward
    one_move = scenario.subset(["a"])
    assert expert_transitions(one_move, config, max_joint_steps=1)[1].tolist() == [2]


def test_dagger_round_labels_every_state_of_the_failed_roll_outs():
    config = DQNConfig(scenarios="random", dagger_scenarios=3, seed=2)
    parts = dagger_round(config, _ConstantPolicy(0), 0, lambda m: None)  # stopping fails at once everywhere
    # the only state of each roll-out is its start: the labels are the first steps of the optimal plans
    rng = np.random.default_rng([config.seed, 4, 0])
    expected = [expert_transitions(demonstration_scenario(config, rng), config, max_joint_steps=1)
                for _ in range(3)]
    assert len(parts) == 3
    for got, want in zip(parts, expected):
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


def test_training_with_dagger_adds_its_gradient_steps_and_cannot_resume(tmp_path):
    config = DQNConfig(scenarios="random", obs_mode="grid-paired", total_steps=20, n_worlds=1,
                       learning_starts=100, batch_size=8, eval_period=0, eval_max_steps=5, demo_scenarios=2,
                       demo_pretrain_steps=5, dagger_rounds=2, dagger_scenarios=2, dagger_steps=3)
    result = train(config, tmp_path, progress_bar=False, log=lambda m: None)
    assert result.gradient_steps == 5 + 2 * 3  # no DQN step: learning_starts is never reached
    assert "DAgger" in (tmp_path / "model.md").read_text()
    with pytest.raises(ConfigError, match="DAgger cannot be resumed"):
        train(config, tmp_path, resume=True, progress_bar=False, log=lambda m: None)
    with pytest.raises(ConfigError, match="dagger_rounds"):
        DQNConfig(dagger_rounds=1)
