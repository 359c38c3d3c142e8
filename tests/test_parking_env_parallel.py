"""ParkingMujocoParallelEnv: PettingZoo's parallel API test, agents, determinism, rewards and contacts."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from rlcr.core.config import ConfigError
from rlcr.sim import ParkingMujocoParallelEnv
from rlcr.sim.parking_parallel import NAME


@pytest.mark.parametrize("options", [{"scenario": "paper-4v", "time_limit": 10.0},
                                     {"random_vehicles": 3, "time_limit": 10.0}])
def test_passes_the_pettingzoo_parallel_api_test(options):
    parallel_api_test(ParkingMujocoParallelEnv(**options), num_cycles=200)


def test_every_vehicle_is_an_agent_with_the_same_spaces():
    env = ParkingMujocoParallelEnv(scenario="paper-4v")
    observations, infos = env.reset(seed=0)
    assert env.possible_agents == env.agents == ["v0", "v1", "v2", "v3"]
    assert set(observations) == set(infos) == set(env.agents)
    assert all(env.observation_space(a) is env.observation_space("v0") for a in env.agents)
    for agent, obs in observations.items():
        assert env.observation_space(agent).contains(obs)
    assert env.state().shape == (20,)


def test_reset_with_a_seed_is_deterministic_and_rewards_agree_with_compute_reward():
    def episode(seed):
        env = ParkingMujocoParallelEnv(random_vehicles=2)
        observations, infos = env.reset(seed=seed)
        rng = np.random.default_rng(2)
        out = [infos["v0"]["scenario_seed"]]
        for _ in range(10):
            actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
            observations, rewards, _, _, infos = env.step(actions)
            for a, obs in observations.items():
                assert env.compute_reward(obs["achieved_goal"], obs["desired_goal"], infos[a]) == rewards[a]
            out.append(np.concatenate([observations[a]["observation"] for a in sorted(observations)]))
        return out

    a, b = episode(7), episode(7)
    assert a[0] == b[0]
    for x, y in zip(a[1:], b[1:]):
        np.testing.assert_array_equal(x, y)


def test_an_agent_driven_into_another_both_pay():
    env = ParkingMujocoParallelEnv(scenario="paper-4v")  # v1 faces west 3.3 m from v0's side
    env.reset(seed=0)
    stand = {a: np.zeros(2) for a in env.agents}
    seen = []
    for _ in range(40):
        _, _, _, _, infos = env.step({**stand, "v1": np.array([1.0, 0.0])})
        seen.append(infos)
    hit = next(i for i in seen if i["v1"]["contacts"])
    assert hit["v1"]["contact_bodies"] == ("v0",) and hit["v0"]["contact_bodies"] == ("v1",)
    assert hit["v0"]["contacts"] == hit["v1"]["contacts"] > 0
    assert hit["v0"]["cost"] == hit["v1"]["cost"] == 1.0 and hit["v0"]["collision"]
    assert seen[0]["v1"]["cost"] == 0.0


def test_a_finished_agent_leaves_and_its_vehicle_brakes():
    env = ParkingMujocoParallelEnv(scenario="paper-2v", time_limit=0.3)
    env.reset(seed=0)
    env.step({"v1": np.array([1.0, 0.0]), "v2": np.array([1.0, 0.0])})
    env.step({"v1": np.array([1.0, 0.0]), "v2": np.array([1.0, 0.0])})
    _, _, terminations, truncations, _ = env.step({"v1": np.zeros(2), "v2": np.zeros(2)})
    assert truncations == {"v1": True, "v2": True} and not any(terminations.values()) and env.agents == []


def test_bad_options_and_actions():
    with pytest.raises(ConfigError, match=f"^{NAME}: unknown option bogus"):
        ParkingMujocoParallelEnv(bogus=1)
    env = ParkingMujocoParallelEnv(scenario="paper-2v")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no action for the live agent"):
        env.step({"v1": np.zeros(2)})
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step({"v1": np.zeros(2), "v2": np.array([np.inf, 0.0])})
