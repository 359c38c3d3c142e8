"""The MuJoCo plant follows known commands like the kinematic bicycle, and reports what it should.

Tolerances: the drive servo lags the speed set-point by drive_time_constant * a (5 ms * a), the steering
servo lags by steer_time_constant * omega, and the lateral dampers allow a slip of m v psi' / kv (below
0.3 mm/s at full speed and lock). Over the seconds simulated here that is millimetres of position.
"""

import numpy as np
import pytest

from rlcr.core.geometry import Polytope
from rlcr.scenario import Lot, Placement, Pose, Scenario, TargetSet, VehicleTask
from rlcr.sim.kinematic import KinematicPlant
from rlcr.sim.mujoco_plant import MujocoPlant, prediction_error

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses


def open_field(*poses: tuple[float, float, float]) -> Scenario:
    """Vehicles on a lot without obstacles (grid placements are irrelevant to the plant)."""
    lot = Lot(geofence=Polytope.box((-80, 80), (-80, 80)), obstacles=())
    tasks = tuple(VehicleTask(f"car{k}", Pose(*p), TargetSet((0, 1), (0, 1), 0.0), Placement((1, 0), (0, 0)),
                              Placement((2, 0), (1, 0))) for k, p in enumerate(poses))
    return Scenario("open-field", lot, tasks)


def drive(plant, inputs: np.ndarray, period: float = 0.1) -> np.ndarray:
    """States at control steps (K+1, V, 5) under inputs (K, V, 2)."""
    out = [plant.states]
    for u in inputs:
        out.append(plant.step(u, period).final)
    return np.stack(out)


def test_step_reports_ten_sub_samples_and_no_contacts_in_the_open():
    plant = MujocoPlant(open_field((0, 0, 0)))
    step = plant.step(np.array([[1.0, 0.0]]), 0.1)
    np.testing.assert_allclose(step.times, np.linspace(0.01, 0.1, 10))
    assert step.states.shape == (10, 1, 5)
    assert step.contacts == {}
    assert plant.time == pytest.approx(0.1)


def test_reset_and_read_back_the_state():
    plant = MujocoPlant(open_field((0, 0, 0), (0, 10, 1.0)))
    states = np.array([[1.0, 2.0, 0.3, 1.2, -0.4], [-3.0, 12.0, 2.0, -0.8, 0.7]])
    plant.reset(states)
    np.testing.assert_allclose(plant.states, states, atol=1e-12)
    assert plant.time == 0.0


def test_straight_line_matches_the_kinematic_model():
    scenario = open_field((0, 0, 0.4))
    inputs = np.array([[[1.0, 0.0]]] * 25 + [[[0.0, 0.0]]] * 50)
    mj, kin = drive(MujocoPlant(scenario), inputs), drive(KinematicPlant(scenario), inputs)
    assert kin[-1, 0, 3] == pytest.approx(2.5)  # accelerated to the speed limit
    # 5 ms lag at 1 m/s^2: 1.3 cm of travel less
    np.testing.assert_allclose(mj[..., :2], kin[..., :2], atol=0.01)
    np.testing.assert_allclose(mj[..., 2], 0.4, atol=1e-9)  # no yaw without steering
    np.testing.assert_allclose(mj[..., 3], kin[..., 3], atol=0.006)


def test_constant_steering_drives_a_circle_of_radius_L_over_tan_delta():
    scenario = open_field((0, 0, 0))
    plant = MujocoPlant(scenario)
    delta, v = 0.6, 1.5
    plant.reset(np.array([[0.0, 0.0, 0.0, v, delta]]))
    states = drive(plant, np.zeros((120, 1, 2)))[:, 0]
    points = states[:, :2]
    A = np.column_stack([2 * points, np.ones(len(points))])
    cx, cy, c = np.linalg.lstsq(A, (points**2).sum(axis=1), rcond=None)[0]
    radius = np.sqrt(c + cx**2 + cy**2)
    assert radius == pytest.approx(scenario.vehicle.wheelbase / np.tan(delta), abs=2e-3)
    np.testing.assert_allclose(states[:, 3], v, atol=2e-3)
    np.testing.assert_allclose(states[:, 4], delta, atol=1e-3)
    wheel = plant.world.data.qpos[plant.world.qpos_steer[0]]
    # drawn wheels follow the hinge (soft equality: ~2 mrad)
    np.testing.assert_allclose(wheel, delta, atol=5e-3)


def test_prediction_error_of_a_varied_drive_is_small():
    scenario = open_field((0, 0, 0))
    k = np.arange(150)
    inputs = np.stack([1.5 * np.sin(0.1 * k), np.sin(0.3 * k)], axis=1)[:, None, :]
    states = drive(MujocoPlant(scenario), inputs)
    one = prediction_error(states, inputs, 0.1, scenario.vehicle, 1)
    horizon = prediction_error(states, inputs, 0.1, scenario.vehicle, 30)
    assert one.position_max < 0.01 and one.heading_max < 0.005
    assert horizon.position_max < 0.1 and horizon.heading_max < 0.05
    assert horizon.position_max > one.position_max  # errors grow over the horizon


def test_inputs_are_clipped_to_the_limits():
    scenario = open_field((0, 0, 0))
    plant = MujocoPlant(scenario)
    states = drive(plant, np.array([[[10.0, 5.0]]] * 5))
    assert states[-1, 0, 3] == pytest.approx(0.5 * scenario.vehicle.a_max, abs=0.01)
    assert states[-1, 0, 4] == pytest.approx(0.5 * scenario.vehicle.omega_max, abs=0.01)


def test_duration_must_fit_the_physics_step():
    plant = MujocoPlant(open_field((0, 0, 0)))
    with pytest.raises(ValueError, match="multiple of 10 physics steps"):
        plant.step(np.zeros((1, 2)), 0.123)
    with pytest.raises(ValueError, match="inputs must have shape"):
        plant.step(np.zeros((2, 2)), 0.1)


def test_vehicles_driven_together_collide_and_are_stopped():
    scenario = open_field((0, 0, 0), (8, 0, np.pi))  # face to face, 8 m apart: 0.2 m between bumpers
    plant = MujocoPlant(scenario)
    contacts = {}
    for _ in range(10):
        step = plant.step(np.array([[1.5, 0.0], [1.5, 0.0]]), 0.1)
        for pair, n in step.contacts.items():
            contacts[pair] = contacts.get(pair, 0) + n
    assert contacts.get(("car0", "car1"), 0) > 0
    front_gap = plant.states[1, 0] - plant.states[0, 0] - 2 * scenario.vehicle.front_length
    assert -0.1 < front_gap < 0.0  # overlapping a little (soft contact), not driven through each other


def test_steering_stops_at_its_limit_like_the_kinematic_plant():
    scenario = open_field((0, 0, 0))
    inputs = np.array([[[0.5, 1.0]]] * 15)  # 1.5 s at full steering rate: would reach 1.5 rad unclipped
    mj, kin = drive(MujocoPlant(scenario), inputs), drive(KinematicPlant(scenario), inputs)
    assert kin[-1, 0, 4] == pytest.approx(scenario.vehicle.delta_max)
    assert np.abs(mj[:, 0, 4]).max() <= scenario.vehicle.delta_max + 1e-4
    np.testing.assert_allclose(mj[..., :3], kin[..., :3], atol=0.01)


def test_the_plant_config_is_the_physics_and_the_sampling_of_a_run():
    from rlcr.core.config import ConfigError
    from rlcr.run import RunConfig
    from rlcr.run.pipeline import make_plant
    from rlcr.sim.config import PlantConfig
    from rlcr.sim.mjcf import VehiclePhysics

    assert RunConfig().physics == PlantConfig() and isinstance(PlantConfig(), VehiclePhysics)
    scenario = open_field((0, 0, 0))
    config = RunConfig(physics=PlantConfig(mass=1000.0, samples_per_period=5))
    plant = make_plant(scenario, config)
    assert plant.samples_per_period == 5 and plant.world.physics.mass == 1000.0
    assert plant.step(np.array([[1.0, 0.0]]), 0.1).states.shape == (5, 1, 5)
    kinematic = make_plant(scenario, RunConfig(plant="kinematic", physics=PlantConfig(samples_per_period=4)))
    assert kinematic.samples_per_period == 4
    for bad in ({"mass": 0.0}, {"timestep": float("nan")}, {"samples_per_period": 0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            PlantConfig(**bad)
    with pytest.raises(ConfigError, match="whole multiple of samples_per_period"):
        make_plant(scenario, RunConfig(physics=PlantConfig(samples_per_period=3)))
    make_plant(scenario, RunConfig(plant="kinematic", physics=PlantConfig(samples_per_period=3)))  # no steps
