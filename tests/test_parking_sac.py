"""A short SAC + hindsight replay run on rlcr/ParkingMujoco-v0 (stable-baselines3, the `sb3` extra)."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytestmark = pytest.mark.slow  # seconds: a few hundred env steps and gradient steps

SCRIPT = Path(__file__).parents[1] / "eval" / "train_parking_sac.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("train_parking_sac", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_a_few_hundred_steps_of_sac_with_her_train_and_evaluate(script, tmp_path):
    model = script.train(300, env_options={"time_limit": 5.0}, learning_starts=100, batch_size=32,
                         buffer_size=1000, policy_kwargs={"net_arch": [32, 32]})
    assert model.num_timesteps == 300 and model.replay_buffer.size() > 0
    model.save(tmp_path / "sac.zip")
    assert (tmp_path / "sac.zip").stat().st_size > 0
    result = script.evaluate(model, 2, env_options={"time_limit": 2.0})
    assert result["episodes"] == 2 and 0.0 <= result["success_rate"] <= 1.0
    assert result["seeds"] == [61_000_000, 61_000_002] and result["mean_length"] == 20.0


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
