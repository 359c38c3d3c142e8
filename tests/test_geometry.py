import casadi as ca
import fcl
import numpy as np
import pytest

from rlcr.core.geometry import Polytope, body_corners, body_polytope, polygon_distance, polygon_distances
from rlcr.core.obca import body_G_g
from rlcr.scenario import VehicleSpec, paper_lot

SPEC = VehicleSpec()


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(3, 32, n), rng.uniform(8, 27, n), rng.uniform(-np.pi, np.pi, n)])


def _fcl_box(polytope: Polytope) -> fcl.CollisionObject:
    """An fcl box for a rectangle given by its vertices (any orientation)."""
    v = polytope.vertices
    centre = v.mean(axis=0)
    edge_a, edge_b = v[1] - v[0], v[2] - v[1]
    angle = np.arctan2(edge_a[1], edge_a[0])
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    box = fcl.Box(np.linalg.norm(edge_a), np.linalg.norm(edge_b), 1.0)
    return fcl.CollisionObject(box, fcl.Transform(rotation, np.array([centre[0], centre[1], 0.0])))


def test_body_polytope_halfspaces_and_corners_describe_the_same_rectangle():
    rng = np.random.default_rng(1)
    for pose in _random_poses(rng, 100):
        body = body_polytope(pose, SPEC)
        corners = body_corners(pose, SPEC)
        enumerated = Polytope(body.A, body.b).vertices  # vertex enumeration of the halfspaces
        # same set of points, whatever the starting vertex
        assert min(np.abs(np.roll(enumerated, k, axis=0) - corners).max() for k in range(4)) < 1e-9
        np.testing.assert_allclose(np.linalg.norm(body.A, axis=1), 1.0)
        edges = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
        np.testing.assert_allclose(sorted(edges), sorted([SPEC.width, SPEC.width, SPEC.length, SPEC.length]))


def test_polygon_distance_agrees_with_fcl_on_random_poses():
    rng = np.random.default_rng(2)
    obstacles = [o.polytope for o in paper_lot().obstacles]
    request = fcl.DistanceRequest(enable_signed_distance=True)
    compared = 0
    for pose in _random_poses(rng, 150):
        body = body_polytope(pose, SPEC)
        for obstacle in obstacles:
            d = polygon_distance(body.vertices, obstacle.vertices)
            if d > 0:  # fcl's penetration depth is not the 2-D one; compare separated pairs
                expected = fcl.distance(_fcl_box(body), _fcl_box(obstacle), request, fcl.DistanceResult())
                assert d == pytest.approx(expected, abs=1e-6)
                compared += 1
    assert compared > 300


def test_obca_dual_problem_gives_the_exact_distance():
    """max -g'lam - b'mu s.t. G'lam + A'mu = 0, ||A'mu|| <= 1, lam, mu >= 0 is the distance (strong
    duality)."""
    rng = np.random.default_rng(3)
    obstacle = paper_lot().obstacles[0].polytope.normalized()
    z, lam, mu = ca.SX.sym("z", 3), ca.SX.sym("lam", 4), ca.SX.sym("mu", 4)
    G, g = body_G_g(z, SPEC)
    direction = ca.mtimes(obstacle.A.T, mu)
    nlp = {"x": ca.vertcat(lam, mu), "p": z, "f": ca.dot(g, lam) + ca.dot(obstacle.b, mu),
           "g": ca.vertcat(ca.mtimes(G.T, lam) + direction, ca.dot(direction, direction))}
    solver = ca.nlpsol("dist", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    checked = 0
    while checked < 15:
        pose = np.array([rng.uniform(2, 18), rng.uniform(14, 19), rng.uniform(-np.pi, np.pi)])
        d = polygon_distance(body_polytope(pose, SPEC).vertices, obstacle.vertices)
        if not 0.05 < d < 4:
            continue
        sol = solver(x0=np.full(8, 0.1), p=pose, lbx=0, ubx=np.inf, lbg=[0, 0, -np.inf], ubg=[0, 0, 1])
        assert solver.stats()["success"]
        assert -float(sol["f"]) == pytest.approx(d, abs=1e-5)
        checked += 1


def test_vectorised_distances_match_the_scalar_one_including_overlaps():
    rng = np.random.default_rng(4)
    corners = body_corners(_random_poses(rng, 400), SPEC)
    for obstacle in paper_lot().obstacles:
        q = obstacle.polytope.vertices
        batched = polygon_distances(corners, q)
        single = np.array([polygon_distance(p, q) for p in corners])
        np.testing.assert_allclose(batched, single, atol=1e-12)
        assert (single < 0).any() and (single > 0).any()


def test_pairwise_vectorised_distances_match_the_scalar_one():
    rng = np.random.default_rng(5)
    P = body_corners(_random_poses(rng, 300), SPEC)
    Q = body_corners(_random_poses(rng, 300), SPEC)
    batched = polygon_distances(P, Q)
    single = np.array([polygon_distance(p, q) for p, q in zip(P, Q)])
    np.testing.assert_allclose(batched, single, atol=1e-12)
    assert (single < 0).any() and (single > 0).any()
    with pytest.raises(ValueError, match="paired"):
        polygon_distances(P, Q[:3])
