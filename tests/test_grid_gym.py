"""Gymnasium views: the registered single-agent env and the shared-parameter vector adapter's contract."""

import importlib
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from grid_scenarios import two_car_scenario
from gymnasium.utils.env_checker import check_env

import rlcr
from rlcr.grid.env import ParkingGridEnv
from rlcr.grid.gym import ENV_ID, ParkingGridEgoEnv, SharedPolicyVectorEnv, pool_sampler, random_policy
from rlcr.scenario import ScenarioError, load_scenario, random_scenario


@pytest.fixture(scope="module")
def pool():
    return [random_scenario(n, seed) for n in (1, 2, 3, 4) for seed in (0, 1)]


@pytest.mark.parametrize("kwargs", [{}, {"obs_mode": "rgb", "ego": "v2", "others_policy": random_policy}])
def test_registered_env_passes_the_gymnasium_checker(kwargs):
    env = gymnasium.make(ENV_ID, render_mode="rgb_array", **kwargs)
    check_env(env.unwrapped)
    env.close()


def test_registration_is_idempotent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(rlcr)
    assert ENV_ID in rlcr.GYMNASIUM_ENVS and ENV_ID in gymnasium.registry


def test_every_id_is_made_in_a_fresh_interpreter_after_import_rlcr():
    code = ("import gymnasium, rlcr\n"
            "for env_id in rlcr.GYMNASIUM_ENVS:\n"
            "    gymnasium.make(env_id).reset(seed=0)\n"
            "print('made', len(rlcr.GYMNASIUM_ENVS))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"made {len(rlcr.GYMNASIUM_ENVS)}"


def test_others_stop_by_default_and_the_episode_is_the_egos():
    env = ParkingGridEgoEnv("paper-2v", ego="v2")
    obs, info = env.reset(seed=0)
    assert info == {"front": (6, 5), "back": (6, 4)}
    v1_front = obs[5].copy()  # the other driving vehicle's front
    for action in (2, 2):  # v2 drives north out of its spot, v1 stays put
        obs, _, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(obs[5], v1_front)
    assert info["front"] == (6, 7) and not terminated and not truncated
    with pytest.raises(ScenarioError, match="not a vehicle"):
        ParkingGridEgoEnv("paper-2v", ego="v0")
    obs, info = env.reset(options={"scenario": "paper-3v"})  # v2 is in paper-3v too
    assert obs[1].sum() == 1 and env.world.possible_agents == ["v0", "v1", "v2"]
    with pytest.raises(ScenarioError, match="not a vehicle"):
        ParkingGridEgoEnv("paper-4v", ego="v3").reset(options={"scenario": "paper-2v"})


def test_ego_env_with_random_others_is_seeded():
    def rollout(seed):
        env = ParkingGridEgoEnv("paper-4v", others_policy=random_policy, max_steps=30)
        env.reset(seed=seed)
        trace = []
        for _ in range(30):
            env.step(0)
            trace.append(tuple(env.world.episode.placements))
        return trace

    assert rollout(4) == rollout(4) != rollout(5)


def test_vector_layout_and_shapes(pool):
    env = SharedPolicyVectorEnv(pool_sampler(pool), n_worlds=5, seed=0)
    assert env.max_vehicles == 4 and env.n_slots == 20 and env.obs_shape == (10, 14, 14)
    obs, alive = env.reset()
    assert obs.shape == (20, 10, 14, 14) and obs.dtype == np.float32 and alive.dtype == bool
    counts = [len(ep.placements) for ep in env.episodes]
    expected = np.concatenate([np.arange(4) < n for n in counts])
    np.testing.assert_array_equal(alive, expected)  # empty slots are never alive
    rgb = SharedPolicyVectorEnv("paper-2v", n_worlds=3, obs_mode="rgb")
    assert rgb.n_slots == 6 and rgb.reset()[0].shape == (6, 3, 140, 140)


def test_vector_matches_the_pettingzoo_env_and_marks_live_slots():
    scenario = load_scenario("paper-4v")
    vec = SharedPolicyVectorEnv(scenario, n_worlds=2, max_vehicles=5)
    pz = ParkingGridEnv(scenario)
    obs, alive = vec.reset()
    pz_obs, _ = pz.reset()
    np.testing.assert_array_equal(obs[5:9], np.stack([pz_obs[a] for a in pz.possible_agents]))
    rng = np.random.default_rng(0)
    for _ in range(80):
        actions = rng.integers(0, 7, size=vec.n_slots)
        actions[~alive] = 99  # actions of dead and empty slots are ignored
        step = vec.step(actions)
        np.testing.assert_array_equal(step.active, alive)
        live = [a for a in pz.possible_agents if a in pz.agents]
        o, r, term, _, _ = pz.step({a: int(actions[5 + pz.possible_agents.index(a)]) for a in live})
        for a in live:
            s = 5 + pz.possible_agents.index(a)
            assert step.active[s] and step.reward[s] == pytest.approx(r[a]) and step.terminated[s] == term[a]
            np.testing.assert_array_equal(step.next_obs[s], o[a])
        assert not step.active[[4, 9]].any() and step.reward[[4, 9]].tolist() == [0, 0]
        assert not step.active[~alive].any() and (step.reward[~step.active] == 0).all()
        alive = step.alive
        if not pz.agents:
            break


def test_terminated_slot_stays_dead_until_its_world_resets():
    env = SharedPolicyVectorEnv(two_car_scenario(), n_worlds=1, max_steps=6)
    env.reset()
    step = env.step(np.array([2, 2]))  # a reaches its goal
    assert step.terminated.tolist() == [True, False] and step.alive.tolist() == [False, True]
    assert not step.episodes  # b still drives: the world goes on
    for _ in range(5):
        step = env.step(np.array([2, 0]))
        assert step.active.tolist() == [False, True] and step.reward[0] == 0 and not step.terminated[0]
    assert step.truncated.tolist() == [False, True]  # the cap truncates only the vehicle still driving
    (stats,) = step.episodes
    assert stats.length == 6 and stats.reached.tolist() == [True, False] and not stats.success
    # the world reset: obs is the new episode's first observation, next_obs the true last one
    fresh, _ = SharedPolicyVectorEnv(two_car_scenario(), n_worlds=1).reset()
    np.testing.assert_array_equal(step.obs, fresh)
    assert not np.array_equal(step.next_obs, step.obs)
    assert step.next_obs[1, 9].sum() == 2  # in its last observation b saw a parked
    assert step.alive.tolist() == [True, True]


def test_episode_statistics_and_success(pool):
    one_vehicle = pool[0]  # random 1-vehicle scenario: drive it to its goal with a known path
    env = SharedPolicyVectorEnv(one_vehicle, n_worlds=1)
    env.reset()
    path = _path_to_goal(env)
    total = 0.0
    for k, action in enumerate(path):
        step = env.step(np.array([action]))
        total += step.reward[0]
        if k < len(path) - 1:
            assert not step.episodes and not step.terminated[0]
    assert step.terminated[0] and not step.truncated[0] and step.active[0]
    (stats,) = step.episodes
    assert stats.success and stats.reached.tolist() == [True] and stats.length == len(path)
    assert stats.returns[0] == pytest.approx(total, rel=1e-6) and stats.scenario == one_vehicle.name
    assert step.alive[0]  # the world reset, its vehicle drives again


def _path_to_goal(env):
    """Breadth-first search over single-vehicle placements for the actions that reach the goal."""
    from collections import deque

    from rlcr.grid.world import resolve

    episode = env.episodes[0]
    start, goal, walls = episode.placements[0], episode.task.goals[0], episode.task.walls
    parent = {start: None}
    todo = deque([start])
    while todo:
        p = todo.popleft()
        if p == goal:
            break
        for a in range(1, 7):
            q = resolve(walls, [p], [a], [True]).placements[0]
            if q not in parent:
                parent[q] = (p, a)
                todo.append(q)
    actions = []
    while parent[goal] is not None:
        goal, a = parent[goal]
        actions.append(a)
    return actions[::-1]


def test_sampler_redraws_at_every_world_reset_and_is_seeded(pool):
    def names(seed):
        env = SharedPolicyVectorEnv(pool_sampler(pool), n_worlds=3, max_steps=3, seed=seed)
        env.reset()
        seen = list(env.scenario_names)
        for _ in range(6):
            step = env.step(np.zeros(env.n_slots, dtype=int))
            seen += [env.scenario_names[e.world] for e in step.episodes]
        return seen

    assert names(1) == names(1) and len(names(1)) == 9 and names(1) != names(2)
    assert len(set(names(1))) > 1


def test_bad_scenarios_and_actions_are_refused(pool):
    with pytest.raises(ScenarioError, match="more than max_vehicles"):
        SharedPolicyVectorEnv(pool_sampler(pool[-2:]), n_worlds=2, max_vehicles=3)
    with pytest.raises(ScenarioError, match="not a Scenario"):
        SharedPolicyVectorEnv(lambda rng: "paper-4v", n_worlds=1)
    with pytest.raises(ScenarioError, match="more than max_vehicles"):
        SharedPolicyVectorEnv("paper-4v", n_worlds=1, max_vehicles=2)
    env = SharedPolicyVectorEnv("paper-2v", n_worlds=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=int))
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="in 0..6"):
        env.step(np.array([0, 7, 0, 0]))
    with pytest.raises(ValueError, match="n_worlds"):
        SharedPolicyVectorEnv("paper-2v", n_worlds=0)
