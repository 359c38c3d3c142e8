"""rlcr.sim.distances: FCL's exact box distances are the planar ones, nearest-k finds the nearest."""

import numpy as np
import pytest

from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.scenario import load_scenario
from rlcr.sim.distances import BoxDistances, rectangle_corners


@pytest.fixture(scope="module")
def world():
    scenario = load_scenario("paper-4v")
    boxes = BoxDistances.of_scenario(scenario, 1.5)
    return scenario, boxes


def random_poses(scenario, rng):
    poses = np.stack([v.start.as_state()[:3] for v in scenario.vehicles])
    poses[0] = [rng.uniform(3, 32), rng.uniform(8, 27), rng.uniform(-np.pi, np.pi)]
    return poses


def test_separated_distances_are_the_planar_ones_and_nearest_k_is_exact(world):
    scenario, boxes = world
    rng = np.random.default_rng(0)
    statics = [rectangle_corners(r) for r in boxes.statics]
    checked = 0
    for _ in range(150):
        poses = random_poses(scenario, rng)
        boxes.set_poses(poses)
        corners = [*body_corners(poses, scenario.vehicle), *statics]
        exact = []
        for b in range(1, boxes.n_bodies):
            planar = polygon_distance(corners[0], corners[b])
            d = boxes.distance(0, b)
            if planar > 0:  # FCL's depth of an overlap is along z beyond the box height: not compared
                assert d == pytest.approx(planar, abs=1e-9)
                checked += 1
            assert (d < 0) == (planar < 0) or abs(planar) < 1e-9
            assert boxes.lower_bounds(0)[b] <= max(d, 0) + 1e-9
            exact.append((d, b))
        near = boxes.nearest(0, range(1, boxes.n_bodies), 3)
        assert [n.index for n in near] == [b for _, b in sorted(exact)[:3]]
        assert [n.distance for n in near] == [d for d, _ in sorted(exact)[:3]]
    assert checked > 500


def test_nearest_points_lie_on_the_other_body_at_the_distance(world):
    scenario, boxes = world
    poses = np.stack([v.start.as_state()[:3] for v in scenario.vehicles])
    boxes.set_poses(poses)
    ego = body_corners(poses[0], scenario.vehicle)
    for b in range(1, boxes.n_bodies):
        near = boxes.closest(0, b)
        assert near.distance > 0
        # the ego's body is `distance` away from the point
        assert point_to_polygon(np.array(near.point), ego) == pytest.approx(near.distance, abs=1e-6)


def point_to_polygon(p, polygon):
    a, b = polygon, np.roll(polygon, -1, axis=0)
    t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
    return float(np.min(np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1)))


def test_footprint_corners_and_fence_clearance():
    from rlcr.sim.parking_obs import Fence, footprint_corners

    scenario = load_scenario("paper-2v")
    fence = Fence(scenario.lot.geofence.A, scenario.lot.geofence.b)  # x in [2.5, 32.5], y in [7.5, 27.5]
    rng = np.random.default_rng(0)
    for _ in range(50):
        state = [rng.uniform(0, 35), rng.uniform(5, 30), rng.uniform(-4, 4)]
        corners = np.array(footprint_corners(state, scenario.vehicle))
        np.testing.assert_allclose(corners, body_corners(np.array(state), scenario.vehicle), atol=1e-12)
        clearance, normal = fence.clearance(corners.tolist())
        expected = min((corners[:, 0] - 2.5).min(), (32.5 - corners[:, 0]).min(),
                       (corners[:, 1] - 7.5).min(), (27.5 - corners[:, 1]).min())
        assert clearance == pytest.approx(expected, abs=1e-12) and np.hypot(*normal) == pytest.approx(1.0)
