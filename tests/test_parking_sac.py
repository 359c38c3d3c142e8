"""A short SAC + hindsight replay run on rlcr/ParkingMujoco-v0 (stable-baselines3, the `sb3` extra)."""

import json
import sys

import numpy as np
import pytest
from conftest import load_eval_script

from rlcr.scenario import random_scenario

pytest.importorskip("stable_baselines3")
pytestmark = pytest.mark.slow  # seconds: a few hundred env steps and gradient steps


@pytest.fixture(scope="module")
def script():
    return load_eval_script("train_parking_sac")


def test_a_few_hundred_steps_of_sac_with_her_train_and_evaluate(script, tmp_path):
    model = script.train(300, env_options={"time_limit": 5.0}, learning_starts=100, batch_size=32,
                         buffer_size=1000, policy_kwargs={"net_arch": [32, 32]})
    assert model.num_timesteps == 300 and model.replay_buffer.size() > 0
    model.save(tmp_path / "sac.zip")
    assert (tmp_path / "sac.zip").stat().st_size > 0
    result = script.evaluate(model, 2, env_options={"time_limit": 2.0})
    assert result["episodes"] == 2 and 0.0 <= result["success_rate"] <= 1.0
    assert result["seeds"] == [61_000_000, 61_000_002] and result["mean_length"] == 20.0


def test_the_ego_goal_features_are_the_goal_in_the_egos_frame():
    import torch as th

    from rlcr.sim.parking_features import ego_goal

    achieved = th.tensor([[1.0, 2.0, 0.0, 1.0, 0.3]] * 2)  # at (1, 2), heading +y
    desired = th.tensor([[1.0, 3.0, 0.0, 1.0, 0.0], [0.0, 2.0, -1.0, 0.0, 0.0]])  # ahead; left, heading -x
    np.testing.assert_allclose(ego_goal(achieved, desired).numpy(), [[1, 0, 1, 0], [0, 1, 0, 1]], atol=1e-7)


def test_sac_with_the_ego_goal_extractor_trains_saves_and_loads(script, tmp_path):
    from stable_baselines3 import SAC

    from rlcr.sim.parking_features import EgoGoalExtractor

    model = script.train(150, env_options={"time_limit": 5.0}, learning_starts=100, batch_size=32,
                         buffer_size=1000, policy_kwargs={"net_arch": [32, 32],
                                                          "features_extractor_class": EgoGoalExtractor})
    assert model.actor.features_extractor.features_dim == sum(
        s.shape[0] for s in model.observation_space.spaces.values()) + 4
    model.save(tmp_path / "sac.zip")
    loaded = SAC.load(tmp_path / "sac.zip", env=script.make_env(), device="cpu")
    obs, _ = script.make_env().reset(seed=0)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])


def test_relabelled_rewards_are_the_envs(script):
    # what HerReplayBuffer asks for: compute_reward over a batch of stored transitions, infos copied
    env = script.make_env()
    obs, _ = env.reset(seed=0)
    goals, infos, rewards = [], [], []
    for _ in range(5):
        obs, reward, _, _, info = env.step(np.array([0.5, 0.5]))
        goals.append(obs["achieved_goal"])
        infos.append(info)
        rewards.append(reward)
    desired = np.repeat(obs["desired_goal"][None], 5, axis=0)
    np.testing.assert_array_equal(env.compute_reward(np.array(goals), desired, np.array(infos)), rewards)




@pytest.fixture(scope="module")
def demos_script(script):  # after `script`: parking_demos imports train_parking_sac by name
    return load_eval_script("parking_demos")


@pytest.fixture(scope="module")
def demo_file(script, demos_script, tmp_path_factory):
    """Two short demo episodes recorded by replaying inputs: one truncated at a 2 s time limit, one whose
    inputs run out after 10 steps."""
    env = script.make_env(time_limit=2.0)
    spec = random_scenario(1, 100).vehicle
    first = demos_script.replay(env, 100, np.tile([0.8, 0.3], (25, 1)))
    second = demos_script.replay(env, 101, np.tile([-0.75, -2.0], (10, 1)))  # omega beyond its limit: clipped
    path = tmp_path_factory.mktemp("demos") / "demos.npz"
    demos_script.save_demos([first, second], path)
    return path, spec


def test_replayed_demos_are_the_envs_transitions(script, demo_file):
    path, spec = demo_file
    demos = script.load_demos(path)
    assert demos["episode_lengths"].tolist() == [20, 10] and demos["seeds"].tolist() == [100, 101]
    assert demos["truncated"][19] and not demos["truncated"][:19].any() and not demos["terminated"].any()
    np.testing.assert_allclose(demos["actions"][0], [0.8 / spec.a_max, 0.3 / spec.omega_max], rtol=1e-6)
    np.testing.assert_allclose(demos["actions"][-1], [-0.75 / spec.a_max, -1.0], rtol=1e-6)
    env = script.make_env()
    env.reset(options={"scenario_seed": 101})
    infos = [{"collision": c, "effort": e, "goal_half_size": h} for c, e, h in
             zip(demos["info.collision"], demos["info.effort"], demos["info.goal_half_size"])]
    rewards = env.compute_reward(demos["next_obs.achieved_goal"], demos["next_obs.desired_goal"], infos)
    np.testing.assert_allclose(rewards, demos["rewards"])
    np.testing.assert_array_equal(demos["obs.observation"][1:20], demos["next_obs.observation"][:19])
    assert demos["obs.desired_goal"][0].tolist() != demos["obs.desired_goal"][20].tolist()  # two scenarios


def test_demos_fill_the_her_buffer_episode_by_episode(script, demo_file):
    demos = script.load_demos(demo_file[0])
    model = script.train(120, env_options={"time_limit": 5.0}, demos=demos, learning_starts=50, batch_size=32,
                         buffer_size=1000, policy_kwargs={"net_arch": [32, 32]})
    buffer = model.replay_buffer
    assert buffer.size() == 30 + 120
    np.testing.assert_array_equal(buffer.ep_start[:30, 0], [0] * 20 + [20] * 10)
    np.testing.assert_array_equal(buffer.ep_length[:30, 0], [20] * 20 + [10] * 10)
    np.testing.assert_array_equal(buffer.dones[:30, 0], np.isin(np.arange(30), [19, 29]))
    np.testing.assert_array_equal(buffer.timeouts[:30, 0], np.isin(np.arange(30), [19, 29]))  # no terminal
    np.testing.assert_array_equal(buffer.observations["observation"][:30, 0], demos["obs.observation"])
    np.testing.assert_array_equal(buffer.actions[:30, 0], demos["actions"])
    assert buffer.ep_start[30, 0] == 30  # the first env episode starts after the demos


def test_demo_paths_are_the_states_the_demos_passed(script, demo_file):
    demos = script.load_demos(demo_file[0])
    env = script.make_env()
    paths = script.demo_paths(demos, env)
    assert [seed for seed, _ in paths] == [100, 101] and [len(s) for _, s in paths] == [20, 10]
    for seed, states in paths:
        env.reset(options={"scenario_seed": seed})
        np.testing.assert_allclose(states[0], env.world.starts[0], atol=1e-9)
    env.reset(options={"scenario_seed": 100})
    for action in demos["actions"][:7]:
        env.step(action)
    np.testing.assert_allclose(paths[0][1][7], env.world.states[0], atol=1e-9)


def test_backplay_starts_a_share_of_the_episodes_on_the_demos_with_a_growing_window(script, demo_file):
    demos = script.load_demos(demo_file[0])
    env = script.backplay_env(script.make_env(), demos, share=0.5, first_window=2, growth_steps=100, seed=0)
    paths = dict(script.demo_paths(demos, env.unwrapped))
    assert env.window == 2
    on_path, back = 0, []
    for _ in range(40):
        _, info = env.reset()
        state, seed = env.unwrapped.world.states[0], info["scenario_seed"]
        if seed in paths:
            k = len(paths[seed]) - int(np.argmin(np.abs(paths[seed] - state).sum(axis=1)))
            assert np.abs(paths[seed][len(paths[seed]) - k] - state).max() < 1e-9
            on_path += 1
            back.append(k)
        else:
            np.testing.assert_array_equal(state, env.unwrapped.world.starts[0])  # the scenario's start
    assert 10 <= on_path <= 30 and set(back) == {1, 2}
    for _ in range(100):
        env.step(np.zeros(2))
    assert env.window == 20  # grown to the longest demo
    _, info = env.reset(options={"scenario_seed": 7})  # a reset with options is the env's own
    assert info["scenario_seed"] == 7
    with pytest.raises(ValueError, match="backplay 0.5 needs demos"):
        script.train(10, backplay=0.5)


class _Replay:
    """A stand-in model that acts as the nearest demo observation's action (a demo replayed from any of its
    states), or always `action`."""

    def __init__(self, demos, action=None):
        self.demos, self.action = demos, action

    def predict(self, obs, deterministic=True):
        if self.action is not None:
            return np.array(self.action, dtype=np.float32), None
        rows = np.abs(self.demos["obs.observation"] - obs["observation"]).sum(axis=1)
        return self.demos["actions"][int(np.argmin(rows))], None


def test_demo_path_success_counts_parking_from_the_demos_own_paths(script, demos_script, tmp_path):
    inputs, states, status = demos_script.plan(100_002)  # a short planner demo: 31 steps
    demo = demos_script.replay(script.make_env(), 100_002, inputs, states)
    assert status == "success" and demo.success
    demos_script.save_demos([demo], tmp_path / "demo.npz")
    demos = script.load_demos(tmp_path / "demo.npz")
    assert script.demo_path_success(_Replay(demos), demos, 1) == {"5": 1.0, "20": 1.0, "50": 1.0,
                                                                    "100": 1.0, "start": 1.0}
    still = script.demo_path_success(_Replay(demos, action=(-1.0, 0.0)), demos, 1, backs=(None,))
    assert still == {"start": 0.0}


def test_stored_infos_are_shared_by_the_samples_that_relabel_them(script):
    import copy

    info = script.StoredInfo({"collision": True, "goal_half_size": np.array([1.0, 2.0])})
    copied = copy.deepcopy(np.array([info], dtype=object))[0]
    assert copied == info and copied is not info and copied["goal_half_size"] is info["goal_half_size"]


def test_the_warm_up_clones_the_demo_actions(script, demo_file):
    demos = script.load_demos(demo_file[0])
    untrained = script.train(0, demos=demos, batch_size=32, policy_kwargs={"net_arch": [32, 32]})
    warmed = script.train(0, demos=demos, bc_steps=300, batch_size=32, policy_kwargs={"net_arch": [32, 32]})
    before = script.behaviour_cloning_loss(untrained, demos).item()
    after = script.behaviour_cloning_loss(warmed, demos).item()
    assert after < before / 5


def test_the_script_trains_with_demos_and_evaluates_the_best_validated_model(script, demo_file, monkeypatch,
                                                                              capsys, tmp_path):
    argv = ["--steps", "40", "--eval-episodes", "1", "--demos", str(demo_file[0]), "--bc-steps", "2",
            "--demo-fraction", "0.25", "--learning-starts", "20", "--validate-every", "20",
            "--validate-episodes", "1", "--gamma", "0.98", "--bc-weight", "0.5", "--backplay", "0.5",
            "--backplay-window", "3", "--backplay-growth", "20", "--ego-goal",
            "--out", str(tmp_path / "sac.zip")]
    monkeypatch.setattr(sys, "argv", ["train_parking_sac.py", *argv])
    script.main()
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("2 demo episodes, 30 transitions") and "replay buffer 200000" in lines[0]
    assert [line.split(" steps")[0] for line in lines if ": validation success" in line] == ["0", "20", "40"]
    assert sum("success from the demos' paths" in line for line in lines) == 3
    assert (tmp_path / "sac-best.zip").exists() and any("evaluating the best" in line for line in lines)
    result = json.loads(lines[-1])
    assert result["demo_episodes"] == 2 and result["bc_steps"] == 2 and result["env_steps"] == 40
    assert result["demo_fraction"] == 0.25 and result["eval_episodes"] == 1 and result["gamma"] == 0.98
    assert result["bc_weight"] == 0.5 and result["backplay"] == 0.5 and result["backplay_window"] == 3
    assert result["ego_goal"] is True


def test_the_q_filter_clones_only_where_the_critic_prefers_the_demo_action(script, demo_file):
    import torch as th

    demos = script.load_demos(demo_file[0])
    model = script.train(0, demos=demos, batch_size=32, policy_kwargs={"net_arch": [32, 32]})
    rows = np.arange(len(demos["actions"]))
    obs = {k.removeprefix("obs."): th.as_tensor(v, dtype=th.float32) for k, v in demos.items()
           if k.startswith("obs.")}
    with th.no_grad():
        actor = model.actor(obs, deterministic=True).numpy()
    squared = np.sum((actor - demos["actions"]) ** 2, axis=1)
    model.critic = lambda _obs, actions: (actions[:, :1], actions[:, :1] + 1)  # Q = the first action entry
    prefers_demo = demos["actions"][:, 0] > actor[:, 0]
    assert 0 < prefers_demo.sum() < len(rows)  # both cases occur
    loss = script.q_filtered_cloning_loss(model, demos, rows, weight=2.0).item()
    assert loss == pytest.approx(2.0 * np.mean(squared * prefers_demo), rel=1e-5)


def test_a_demo_fraction_of_every_batch_comes_from_the_demos(script, demo_file):
    demos = script.load_demos(demo_file[0])
    model = script.train(60, env_options={"time_limit": 2.0}, demos=demos, demo_fraction=0.5,
                         learning_starts=30, batch_size=32, buffer_size=1000,
                         policy_kwargs={"net_arch": [32, 32]})
    batch = model.replay_buffer.sample(40)
    demo_actions = np.unique(demos["actions"], axis=0)
    from_demos = [any(np.array_equal(a, d) for d in demo_actions) for a in batch.actions.numpy()]
    assert all(from_demos[20:]) and not all(from_demos[:20])  # the env's random actions in the first half
    with pytest.raises(ValueError, match="buffer of at least steps"):
        script.train(60, demos=demos, demo_fraction=0.5, buffer_size=50)
