"""rlcr/ParkingMujoco-v0: registration, the Gymnasium checker, determinism, rewards, costs and contacts,
options."""

import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlcr  # noqa: F401 - registers the ids
from rlcr.core.config import ConfigError
from rlcr.scenario import load_scenario
from rlcr.sim.mujoco_plant import MujocoPlant
from rlcr.sim.parking_config import ENV_ID, EVAL_SEEDS, MAX_SEED, TRAIN_SEEDS, ParkingEnvConfig
from rlcr.sim.parking_env import ParkingMujocoEnv
from rlcr.sim.parking_obs import achieved_goal, desired_goal, goal_success
from rlcr.sim.parking_world import LeanMujocoPlant


def parked(**options):
    return ParkingMujocoEnv(**{"others": "parked", "scenario": "paper-4v", **options})


def test_made_in_a_fresh_interpreter_and_nothing_heavy_imported_by_import_rlcr():
    code = ("import sys, gymnasium, rlcr, rlcr.sim\n"
            "heavy = [m for m in ('mujoco', 'fcl', 'casadi', 'rlcr.sim.parking_env') if m in sys.modules]\n"
            f"env = gymnasium.make({ENV_ID!r}, others='parked')\n"
            "obs, info = env.reset(seed=0)\n"
            "print(heavy, sorted(obs))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[] ['achieved_goal', 'desired_goal', 'observation']"


def test_every_option_is_documented():
    from rlcr.core.config import field_docs
    from rlcr.sim.parking_config import ParkingReward

    for cls in (ParkingEnvConfig, ParkingReward):
        docs = field_docs(cls)
        assert set(docs) == {f for f in cls.__dataclass_fields__}, cls


def test_lazy_export_from_rlcr_sim():
    import rlcr.sim

    assert rlcr.sim.ParkingMujocoEnv is ParkingMujocoEnv
    with pytest.raises(AttributeError):
        rlcr.sim.NoSuchThing  # noqa: B018


@pytest.mark.parametrize("options", [{"scenario": "paper-4v"}, {"goal_in_observation": False,
                                          "nearest_obstacles": 0, "vehicle_slots": 1}])
def test_passes_the_gymnasium_checker(options):
    env = gymnasium.make(ENV_ID, others="parked", **options)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_reset_with_a_seed_is_deterministic():
    def episode(seed):
        env = parked(scenario="random", random_vehicles=2)
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(5)
        out = [obs["observation"]]
        for _ in range(15):
            obs, reward, *_ = env.step(rng.uniform(-1, 1, 2))
            out.append(np.append(obs["observation"], reward))
        return info["scenario_seed"], out

    seed_a, a = episode(3)
    seed_b, b = episode(3)
    assert seed_a == seed_b and TRAIN_SEEDS[0] <= seed_a < TRAIN_SEEDS[1]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert episode(4)[0] != seed_a


def test_compute_reward_agrees_with_the_step_reward_one_by_one_and_batched():
    env = parked(reward={"effort_weight": 0.1})
    obs, _ = env.reset(seed=0)
    achieved, desired, infos, rewards = [], [], [], []
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, reward, _, _, info = env.step(rng.uniform(-1, 1, 2))
        assert env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == reward
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        infos.append(info)
        rewards.append(reward)
    batch = env.compute_reward(np.array(achieved), np.array(desired), np.array(infos))
    np.testing.assert_array_equal(batch, rewards)
    # a relabelled goal: the achieved goal itself is a success (at rest only if the speed is below goal_speed)
    relabelled = env.compute_reward(np.array(achieved), np.array(achieved), np.array(infos))
    assert np.all(relabelled >= np.array(rewards))


def test_success_on_goals_is_the_closed_loops_at_goal():
    from rlcr.control.closed_loop import ClosedLoopConfig, at_goal

    config = ParkingEnvConfig()
    defaults = ClosedLoopConfig()
    assert (config.goal_speed, config.goal_heading) == (defaults.goal_speed, defaults.goal_heading)
    scenario = load_scenario("paper-2v")
    task, spec = scenario.vehicles[0], scenario.vehicle
    centre = np.array([17.5, 17.5])
    half = np.array([1.25, 1.25])
    rng = np.random.default_rng(1)
    target = task.target
    desired = desired_goal(target.center, target.psi, centre, config)
    agree = 0
    for _ in range(3000):
        state = np.array([*(target.center + rng.uniform(-2, 2, 2)), target.psi + rng.uniform(-0.4, 0.4),
                          rng.uniform(-0.3, 0.3), 0.0])
        mine = bool(goal_success(achieved_goal(state, centre, config, spec), desired, half, config, spec))
        closed_loop = bool(at_goal(scenario.subset([task.id]), state[None], defaults)[0])
        assert mine == closed_loop
        agree += mine
    assert agree > 50


def test_driven_into_a_parked_car_the_cost_is_one_and_contacts_are_counted():
    env = parked(ego="v1")  # paper-4v: v1 faces west, v0 stands across its way 3.3 m ahead
    _, info = env.reset(seed=0)
    assert info["cost"] == 0.0 and info["contacts"] == 0
    hits = []
    for _ in range(40):
        *_, info = env.step(np.array([1.0, 0.0]))
        hits.append(info)
    touching = [i for i in hits if i["contacts"]]
    assert touching, "v1 never touched v0"
    first = touching[0]
    assert first["contact_bodies"] == ("v0",) and first["cost"] == 1.0 and first["collision"]
    assert first["min_distance"] < env.world.scenario.safety_distance
    assert all(i["cost"] == 1.0 for i in hits if i["min_distance"] < 0.05)
    assert any(i["cost"] == 0.0 for i in hits[:5])  # before the contact
    # v0 is parked: it has not moved
    np.testing.assert_array_equal(env.world.states[0], env.world.starts[0])


def test_terminate_on_collision_ends_the_episode():
    env = parked(ego="v1", terminate_on_collision=True)
    env.reset(seed=0)
    for k in range(60):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
        if terminated:
            break
    assert terminated and info["collision"] and not info["is_success"] and not truncated


def test_time_limit_truncates():
    env = parked(time_limit=0.5)
    env.reset(seed=0)
    ends = [env.step(np.zeros(2))[2:4] for _ in range(5)]
    assert ends == [(False, False)] * 4 + [(False, True)]


def test_the_lean_plant_is_the_mujoco_plant():
    scenario = load_scenario("paper-4v")
    plants = [MujocoPlant(scenario, samples_per_period=10), LeanMujocoPlant(scenario, samples_per_period=10)]
    rng = np.random.default_rng(0)
    touched = 0
    for k in range(80):
        ram = np.array([[0.0, 0.0], [1.5, 0.3], [0.0, 0.0], [0.0, 0.0]])  # v1 into v0, then anything
        inputs = ram if k < 30 else rng.uniform(-2, 2, (4, 2))
        steps = [p.step(inputs, 0.1) for p in plants]
        np.testing.assert_array_equal(steps[0].states, steps[1].states)
        assert steps[0].contacts == steps[1].contacts
        touched += bool(steps[0].contacts)
    assert touched  # v1 ran into v0


def test_evaluation_seeds_are_disjoint_from_training_seeds():
    assert TRAIN_SEEDS[1] <= EVAL_SEEDS[0] < EVAL_SEEDS[1] <= MAX_SEED <= 70_000_000
    env = parked(scenario="random", seeds=EVAL_SEEDS)
    _, info = env.reset(seed=0)
    assert EVAL_SEEDS[0] <= info["scenario_seed"] < EVAL_SEEDS[1]
    _, info = env.reset(options={"scenario_seed": 60_000_007})
    assert info["scenario"] == "random-1v-seed60000007"


@pytest.mark.parametrize("options, phrase", [
    ({"bogus": 1}, "unknown option bogus"),
    ({"others": "no-such-controller"}, "others: unknown controller"),
    ({"seeds": (5, 5)}, "seeds must be a range"),
    ({"seeds": (0, 80_000_000)}, "seeds must be a range"),
    ({"time_limit": -1.0}, "time_limit must be a positive"),
    ({"nearest_obstacles": 99}, "nearest_obstacles must be 0..16"),
    ({"reward": {"exponent": 0.0}}, "exponent must be in (0, 4]"),
    ({"reward": {"nope": 1.0}}, "unknown key"),
    ({"scenario": "no-such-scenario"}, "no built-in scenario"),
    ({"ego": "v9"}, "ego 'v9' is not a vehicle"),
    ({"terminate_on_collision": "yes"}, "terminate_on_collision must be true or false"),
    ({"render_mode": "human"}, "render_mode must be None or 'rgb_array'"),
])
def test_bad_options_are_one_line_config_errors(options, phrase):
    with pytest.raises(ConfigError) as raised:
        ParkingMujocoEnv(**{"others": "parked", "scenario": "paper-4v", **options})
    message = str(raised.value)
    assert phrase in message and "\n" not in message and message.startswith(ENV_ID)


def test_bad_reset_options_and_actions():
    env = parked()
    with pytest.raises(ConfigError, match="scenario_seed needs scenario 'random'"):
        env.reset(options={"scenario_seed": 3})
    with pytest.raises(ConfigError, match="unknown reset option"):
        env.reset(options={"seed": 3})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step(np.array([np.nan, 0.0]))


def test_reset_option_ego_start_starts_the_ego_there_for_one_episode():
    env = parked(scenario="random")
    obs, _ = env.reset(options={"scenario_seed": 100})
    start = env.world.starts[0].copy()
    again, _ = env.reset(options={"scenario_seed": 100, "ego_start": start})
    np.testing.assert_array_equal(again["observation"], obs["observation"])
    moved = start + np.array([0.5, 0.0, 0.0, 0.8, 0.1])
    shifted, _ = env.reset(options={"scenario_seed": 100, "ego_start": moved})
    scale = env.config.position_scale
    assert shifted["achieved_goal"][0] == pytest.approx(obs["achieved_goal"][0] + 0.5 / scale)
    assert env.world.plant.states[0, 3] == pytest.approx(0.8)  # moving, as the state says
    env.step(np.zeros(2))  # coasting at 0.8 m/s for one period of 0.1 s
    assert np.hypot(*(env.world.states[0, :2] - moved[:2])) == pytest.approx(0.08, abs=0.02)
    back, _ = env.reset(options={"scenario_seed": 100})
    np.testing.assert_array_equal(back["observation"], obs["observation"])
    for bad in ((1.0, 2.0), (0.0, 0.0, 0.0, np.nan, 0.0), "start"):
        with pytest.raises(ConfigError, match="ego_start must be 5 finite numbers") as raised:
            env.reset(options={"ego_start": bad})
        assert "\n" not in str(raised.value)


def test_the_defaults_are_single_vehicle_parking_in_the_paper_lot():
    env = gymnasium.make(ENV_ID)
    _, info = env.reset(seed=0)
    assert info["scenario"] == f"random-1v-seed{info['scenario_seed']}"
    assert env.unwrapped.others is None and env.unwrapped.config.others == "dmpc"


@pytest.mark.slow
def test_the_others_on_the_dmpc_avoid_the_ego_through_its_broadcast_prediction():
    # paper-2v: v1's target is the spot v2 starts in; v2 (the ego) stays there, so v1 must stop short of it
    env = ParkingMujocoEnv(scenario="paper-2v", ego="v2")
    env.reset(seed=0)
    ego, v1 = env.world.vehicle_box["v2"], env.world.vehicle_box["v1"]
    start = env.world.states[0, :2].copy()
    gaps = []
    for _ in range(80):
        *_, info = env.step(np.zeros(2))
        gaps.append(env.world.boxes.distance(ego, v1))
        assert info["contacts"] == 0
    moved = np.linalg.norm(env.world.states[0, :2] - start)
    assert moved > 3.0 and min(gaps) >= env.world.scenario.safety_distance
    assert not env.others.faults
    assert env.others.bus.inbox("v1")["v2"].step == 79  # the ego's prediction of the last period
    env.reset(seed=1)  # the references are kept, the controllers new
    assert env.others.units and env.world.states[0, 0] == start[0]


@pytest.mark.slow
def test_rgb_array_frames_and_an_episode_saved_as_mp4(tmp_path):
    import imageio.v2 as imageio

    env = parked(ego="v1", render_mode="rgb_array", render={"width": 320, "height": 240})
    check_env(env)  # with the render check
    env.reset(seed=0)
    first = env.render()
    for _ in range(20):
        env.step(np.array([1.0, 0.3]))
    last = env.render()
    assert first.shape == last.shape == (240, 320, 3) and first.dtype == np.uint8
    assert np.abs(first.astype(int) - last.astype(int)).mean() > 0.1  # the ego moved
    n = env.save_video(tmp_path / "episode.mp4")
    assert n == 41  # 2 s at 20 frames per second, both ends
    with imageio.get_reader(tmp_path / "episode.mp4", format="FFMPEG") as reader:
        frames = [frame for frame in reader]
    assert len(frames) == n and frames[0].shape == (240, 320, 3)
    env.close()
    plain = parked()
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


@pytest.mark.slow
def test_the_others_on_any_controller_the_harness_loads():
    env = ParkingMujocoEnv(scenario="paper-2v", ego="v2", others="replay")  # the reference's inputs
    env.reset(seed=0)
    start = env.world.states[0].copy()
    for _ in range(20):
        env.step(np.zeros(2))
    assert np.linalg.norm(env.world.states[0, :2] - start[:2]) > 1.0 and not env.others.faults
    np.testing.assert_array_equal(env.world.states[1, :3], env.world.starts[1, :3])  # the ego stood still
