"""The DQN learner: the update reduces the loss, seeding makes runs identical, the config rejects bad
values."""

import numpy as np
import pytest
import torch

from rlcr.rl.config import ConfigError, DQNConfig, load_config, save_config
from rlcr.rl.dqn import double_dqn_loss, epsilon_greedy, gradient_step, linear_epsilon, train
from rlcr.rl.networks import build_network
from rlcr.rl.replay import Batch, NStepCollector, ReplayBuffer
from rlcr.rl.scenarios import ScenarioSampler

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

OBS_SHAPE = (10, 14, 14)


def _tiny_problem(n: int = 32, seed: int = 0) -> ReplayBuffer:
    """Random binary pictures, terminal transitions with a reward fixed by the action: a pure regression."""
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(n, OBS_SHAPE)
    obs = (rng.random((n, *OBS_SHAPE)) < 0.2).astype(np.uint8)
    actions = rng.integers(0, 7, n)
    buffer.add(obs, actions, (actions - 3) / 3.0, obs, np.zeros(n))
    return buffer


def test_gradient_steps_reduce_the_loss_on_a_tiny_problem():
    torch.manual_seed(0)
    online, target = build_network("grid-cnn", OBS_SHAPE), build_network("grid-cnn", OBS_SHAPE)
    target.load_state_dict(online.state_dict())
    optimizer = torch.optim.Adam(online.parameters(), lr=1e-3)
    buffer = _tiny_problem()
    batch = buffer.sample(32, np.random.default_rng(1))
    before = double_dqn_loss(online, target, batch).item()
    for _ in range(40):
        gradient_step(online, target, optimizer, batch, 10.0)
    after = double_dqn_loss(online, target, batch).item()
    assert after < 0.2 * before


def test_double_dqn_target_bootstraps_only_where_not_terminated():
    torch.manual_seed(0)
    online, target = build_network("grid-cnn", OBS_SHAPE), build_network("grid-cnn", OBS_SHAPE)
    obs = torch.zeros((2, *OBS_SHAPE), dtype=torch.uint8)
    batch = Batch(obs, torch.tensor([0, 0]), torch.tensor([1.0, 1.0]), obs, torch.tensor([0.0, 0.9]))
    with torch.no_grad():
        q = online(batch.obs)[:, 0]
        q_next = target(batch.next_obs)[torch.arange(2), online(batch.next_obs).argmax(1)]
    expected = torch.nn.functional.smooth_l1_loss(q, batch.returns + batch.discount * q_next)
    assert double_dqn_loss(online, target, batch).item() == pytest.approx(float(expected))


def test_replay_buffer_wraps_around_and_keeps_uint8():
    buffer = ReplayBuffer(5, (1, 2, 2))
    for k in range(3):
        obs = np.full((3, 1, 2, 2), k, dtype=np.uint8)
        buffer.add(obs, np.full(3, k), np.full(3, float(k)), obs, np.zeros(3))
    assert buffer.size == 5 and buffer.obs.dtype == np.uint8
    assert sorted(buffer.actions.tolist()) == [1, 1, 2, 2, 2]


def test_n_step_collector_sums_discounted_rewards_and_stops_at_the_goal():
    collector = NStepCollector(n_slots=2, n=2, gamma=0.5)
    obs = np.arange(2)[:, None].astype(float)  # slot s observes s
    active = np.array([True, False])
    never = np.zeros(2, dtype=bool)
    assert collector.add(obs, np.array([1, 0]), np.array([1.0, 0]), obs + 10, active, never, never) == []
    out = collector.add(obs + 10, np.array([2, 0]), np.array([2.0, 0]), obs + 20, active, never, never)
    assert len(out) == 1 and out[0][1] == 1 and out[0][2] == pytest.approx(1 + 0.5 * 2) and out[0][4] == 0.25
    reached = np.array([True, False])
    out = collector.add(obs + 20, np.array([3, 0]), np.array([4.0, 0]), obs + 30, active, reached, never)
    # the pending step of action 2 and the goal step of action 3, neither bootstraps
    assert [(a, r, d) for _, a, r, _, d in out] == [(2, pytest.approx(2 + 0.5 * 4), 0.0), (3, 4.0, 0.0)]
    assert all(nxt[0] == 30 for _, _, _, nxt, _ in out)


def test_shaping_potential_is_the_rewards_goal_distance_and_vanishes_at_the_goal():
    from rlcr.grid.env import ParkingGridEnv
    from rlcr.grid.world import goal_distance
    from rlcr.rl.rewards import ego_goal_distance, shaping_bonus

    env = ParkingGridEnv("paper-4v")
    obs, _ = env.reset()
    batch = np.stack([obs[a] for a in env.possible_agents])
    expected = [goal_distance(v.grid_start, v.grid_goal) for v in env.scenario.vehicles]
    assert ego_goal_distance(batch) == pytest.approx(expected)
    bonus = shaping_bonus(0.1, 0.9, batch, batch, np.array([True, False, False, False]))
    assert bonus[0] == pytest.approx(0.1 * expected[0])  # reaching the goal pays back the whole potential
    assert bonus[1] == pytest.approx(0.1 * expected[1] * (1 - 0.9))


def test_epsilon_schedule_and_exploration():
    config = DQNConfig(total_steps=1000, epsilon_start=1.0, epsilon_end=0.1, epsilon_fraction=0.5)
    assert linear_epsilon(config, 0) == 1.0
    assert linear_epsilon(config, 250) == pytest.approx(0.55)
    assert linear_epsilon(config, 900) == pytest.approx(0.1)
    q = np.tile(np.arange(7.0), (1000, 1))
    rng = np.random.default_rng(0)
    assert (epsilon_greedy(q, 0.0, rng) == 6).all()
    assert 0.3 < (epsilon_greedy(q, 0.5, rng) != 6).mean() < 0.6


def test_walk_starts_keep_the_goals_and_never_conflict():
    from rlcr.grid.world import in_conflict
    from rlcr.rl.scenarios import with_random_starts
    from rlcr.scenario import load_scenario

    paper = load_scenario("paper-4v")
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = with_random_starts(paper, rng, max_walk=12)
        assert [v.grid_goal for v in s.vehicles] == [v.grid_goal for v in paper.vehicles]
        starts = [v.grid_start for v in s.vehicles]
        assert not any(in_conflict(p, q) for k, p in enumerate(starts) for q in starts[k + 1:])
        assert all(v.grid_start != v.grid_goal and v.grid_start.is_adjacent for v in s.vehicles)
        assert not any(paper.lot.walls[c] for v in s.vehicles for c in v.grid_start.cells)
    one_step = with_random_starts(paper.subset(["v1"]), rng, max_walk=1).vehicles[0]
    assert max(abs(a - b) for c, g in zip(one_step.grid_start.cells, one_step.grid_goal.cells)
               for a, b in zip(c, g)) <= 2


def test_paper_mix_sampler_draws_the_paper_scenario_and_its_sub_scenarios():
    sampler = ScenarioSampler(DQNConfig(scenarios="paper-mix", random_start_fraction=0.0))
    rng = np.random.default_rng(0)
    names = {sampler(rng).name for _ in range(300)}
    assert "paper-v0-v1-v2-v3" in names and "paper-v0-v1-v2" in names and "paper-v1-v2" in names
    assert len(names) == 15


def test_random_curriculum_grows_the_vehicle_count():
    sampler = ScenarioSampler(DQNConfig(scenarios="random", curriculum_fraction=0.4,
                                        random_paper_fraction=0.0))
    rng = np.random.default_rng(0)
    sampler.progress = 0.0
    assert {len(sampler(rng).vehicles) for _ in range(5)} == {1}
    sampler.progress = 0.5
    assert max(len(sampler(rng).vehicles) for _ in range(20)) == 4


@pytest.mark.parametrize("bad, word", [({"gamma": 1.5}, "gamma"), ({"scenarios": "nowhere"}, "scenarios"),
                                       ({"network": "mlp"}, "network"), ({"n_worlds": 0}, "n_worlds"),
                                       ({"batch_size": 10, "buffer_size": 5}, "batch_size")])
def test_config_rejects_bad_values_naming_the_field(bad, word):
    with pytest.raises(ConfigError, match=word):
        DQNConfig(**bad)


def test_config_toml_round_trip_and_unknown_fields(tmp_path):
    config = DQNConfig(seed=7, scenarios="random", paper_mix_weights=(1, 0, 0, 1))
    assert load_config(save_config(config, tmp_path / "c.toml")) == config
    (tmp_path / "bad.toml").write_text("seed = 1\nlearnin_rate = 0.1\n")
    with pytest.raises(ConfigError, match="learnin_rate"):
        load_config(tmp_path / "bad.toml")


def test_same_seed_gives_the_same_weights():
    config = DQNConfig(total_steps=300, n_worlds=2, learning_starts=100, batch_size=16, eval_period=0,
                       eval_max_steps=5, seed=3)
    a = train(config, progress_bar=False, log=lambda m: None)
    b = train(config, progress_bar=False, log=lambda m: None)
    assert a.env_steps == b.env_steps and a.gradient_steps == b.gradient_steps > 0
    for (name, wa), wb in zip(a.net.state_dict().items(), b.net.state_dict().values()):
        assert torch.equal(wa, wb), name
    c = train(DQNConfig(**{**config.to_dict(), "seed": 4}), progress_bar=False, log=lambda m: None)
    assert not all(torch.equal(x, y)
                   for x, y in zip(a.net.state_dict().values(), c.net.state_dict().values()))


def test_rgb_observations_train_the_nature_cnn():
    config = DQNConfig(obs_mode="rgb", network="nature-cnn", potential_shaping=0.0, total_steps=60,
                       n_worlds=1, buffer_size=200, batch_size=8, learning_starts=40, eval_period=0,
                       eval_max_steps=3, scenarios="paper-4v")
    result = train(config, progress_bar=False, log=lambda m: None)
    assert result.gradient_steps > 0
    assert next(result.net.parameters()).shape[1] == 3  # the first convolution reads the 3 colour channels


def test_shaping_needs_the_grid_observation():
    with pytest.raises(ConfigError, match="potential_shaping"):
        DQNConfig(obs_mode="rgb", network="nature-cnn")
