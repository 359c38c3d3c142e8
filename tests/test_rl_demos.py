"""Demonstrations from the exact search (DQfD): optimal replayable actions, the large-margin loss, training with them."""

import numpy as np
import pytest
import torch

from rlcr.rl.config import ConfigError, DQNConfig
from rlcr.rl.dqn import (
    ReplayBuffer,
    build_network,
    ego_goal_distance,
    expert_transitions,
    generate_demonstrations,
    gradient_step,
    large_margin_loss,
    train,
)
from rlcr.scenario import random_scenario
from rlcr.strategy.replay import joint_actions
from rlcr.strategy.search import search_strategy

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
