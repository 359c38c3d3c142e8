"""MJCF of a scenario: loads in plain MuJoCo, bodies where the scenario says, contact filtering, colours."""

import math

import mujoco
import numpy as np
import pytest

from rlcr.cli import main
from rlcr.core.geometry import Polytope, body_corners
from rlcr.scenario import Obstacle, load_scenario, wrap_angle
from rlcr.sim.mjcf import VEHICLE_COLORS, MjcfError, collision_geom_name, scenario_mjcf
from rlcr.sim.mujoco_plant import MujocoWorld


def geom_footprint(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    """The four horizontal corners of a box geom, ccw from (+x, -y) in its frame."""
    g = model.geom(name).id
    hx, hy, _ = model.geom_size[g]
    R = data.geom_xmat[g].reshape(3, 3)
    local = np.array([[hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0], [-hx, -hy, 0]])
    return (data.geom_xpos[g] + local @ R.T)[:, :2]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = tmp_path_factory.mktemp("mjcf") / "paper-4v.xml"
    assert main(["sim", "export", "paper-4v", "--out", str(path)]) == 0
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return load_scenario("paper-4v"), model, data


def test_vehicle_collision_boxes_are_the_body_at_the_start_pose(exported):
    scenario, model, data = exported
    for v in scenario.vehicles:
        expected = body_corners(v.start.as_state(), scenario.vehicle)  # ccw from front-right
        np.testing.assert_allclose(geom_footprint(model, data, collision_geom_name(v.id)), expected,
                                   atol=1e-9)
        np.testing.assert_allclose(data.body(v.id).xpos[:2], [v.start.x, v.start.y], atol=1e-12)


def test_obstacle_collision_boxes_fill_the_obstacle_rectangles(exported):
    scenario, model, data = exported
    for o in scenario.lot.obstacles:
        corners = geom_footprint(model, data, collision_geom_name(o.name))
        np.testing.assert_allclose(corners.min(axis=0), o.polytope.vertices.min(axis=0), atol=1e-9)
        np.testing.assert_allclose(corners.max(axis=0), o.polytope.vertices.max(axis=0), atol=1e-9)


def test_collision_boxes_have_one_height_and_the_start_has_no_contacts(exported):
    scenario, model, data = exported
    names = [*scenario.vehicle_ids, *(o.name for o in scenario.lot.obstacles)]
    heights = {float(model.geom(collision_geom_name(n)).size[2]) for n in names}
    assert len(heights) == 1
    assert data.ncon == 0


def test_contact_filter_vehicle_pairs_and_vehicle_obstacle_pairs_only(exported):
    scenario, model, _ = exported

    def collides(a: str, b: str) -> bool:
        ga, gb = model.geom(collision_geom_name(a)).id, model.geom(collision_geom_name(b)).id
        return bool(model.geom_contype[ga] & model.geom_conaffinity[gb]
                    or model.geom_contype[gb] & model.geom_conaffinity[ga])

    obstacles = [o.name for o in scenario.lot.obstacles]
    assert collides("v0", "v1") and collides("v2", "v3")
    assert all(collides("v1", o) for o in obstacles)
    assert not collides(obstacles[0], obstacles[1])
    collision = {model.geom(collision_geom_name(n)).id for n in [*scenario.vehicle_ids, *obstacles]}
    visual = [g for g in range(model.ngeom) if g not in collision]
    assert visual and all(model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 for g in visual)


def test_paper_colours_in_vehicle_order(exported):
    scenario, model, _ = exported
    for k, vid in enumerate(scenario.vehicle_ids):
        np.testing.assert_allclose(model.geom(f"{vid}/shell").rgba[:3], VEHICLE_COLORS[k][:3], atol=1e-6)


def test_parked_cars_are_drawn_in_every_row(exported):
    scenario, model, data = exported
    row = scenario.lot.obstacles[0]  # spots 1-5
    cars = [model.body(b).name for b in range(model.nbody)
            if model.body(b).name.startswith(f"{row.name}/car")]
    assert len(cars) == 5
    for name in cars:
        x, y = data.body(name).xpos[:2]
        assert row.polytope.contains(np.array([x, y]))


def test_front_wheels_turn_with_the_steering_angle():
    scenario = load_scenario("paper-2v")
    world = MujocoWorld(scenario)
    states = np.stack([v.start.as_state() for v in scenario.vehicles])
    states[0, 4] = 0.5
    world.set_poses(states, detect_contacts=False)
    vid = scenario.vehicles[0].id
    R = world.data.body(f"{vid}/front_left").xmat.reshape(3, 3)
    wheel_yaw = math.atan2(R[1, 0], R[0, 0])
    assert wrap_angle(wheel_yaw - scenario.vehicles[0].start.psi - 0.5) == pytest.approx(0.0, abs=1e-12)


def test_non_rectangular_obstacle_is_refused():
    scenario = load_scenario("paper-2v")
    triangle = Polytope.from_vertices(np.array([[3.0, 8.0], [6.0, 8.0], [4.0, 12.0]]))
    lot = scenario.lot.__class__(scenario.lot.geofence, (Obstacle("wedge", triangle),), scenario.lot.grid)
    with pytest.raises(MjcfError, match="wedge.*3 vertices"):
        scenario_mjcf(scenario.__class__(scenario.name, lot, scenario.vehicles))
