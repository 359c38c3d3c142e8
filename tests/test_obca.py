import casadi as ca
import numpy as np
import pytest

from rlcr.core.geometry import body_polytope, polytope_distance
from rlcr.core.obca import body_dual_guesses, body_G_g, body_pair_dual_guesses, obca_dual_guess, obca_pair
from rlcr.scenario import VehicleSpec, paper_lot


@pytest.mark.slow
def test_dual_guess_certifies_the_exact_distance_on_random_poses():
    spec, rng = VehicleSpec(), np.random.default_rng(0)
    obstacles = [o.polytope.normalized() for o in paper_lot().obstacles]
    checked = 0
    for _ in range(200):
        pose = np.array([rng.uniform(3, 32), rng.uniform(8, 27), rng.uniform(-np.pi, np.pi)])
        body = body_polytope(pose, spec)
        for obstacle in obstacles:
            d = polytope_distance(body, obstacle)
            if d <= 0:
                continue
            lam, mu = obca_dual_guess(body.A, body.b, obstacle.A, obstacle.b)
            assert np.all(lam >= 0) and np.all(mu >= 0)
            np.testing.assert_allclose(body.A.T @ lam + obstacle.A.T @ mu, 0, atol=1e-9)
            assert np.linalg.norm(obstacle.A.T @ mu) <= 1 + 1e-9
            assert abs(-body.b @ lam - obstacle.b @ mu - d) < 1e-9
            checked += 1
    assert checked > 500


def test_obca_constraints_are_satisfied_by_the_dual_guess_and_violated_when_too_close():
    spec = VehicleSpec()
    obstacle = paper_lot().obstacles[0].polytope.normalized()
    z, lam, mu = ca.SX.sym("z", 3), ca.SX.sym("lam", 4), ca.SX.sym("mu", 4)
    G, g = body_G_g(z, spec)
    con = obca_pair(G, g, obstacle.A, obstacle.b, lam, mu, 0.05)
    f = ca.Function("f", [z, lam, mu], [con.expr])
    for pose, ok in ((np.array([10.0, 16.25, 0.0]), True), (np.array([10.0, 14.3, 0.0]), False)):
        body = body_polytope(pose, spec)
        l, m = obca_dual_guess(body.A, body.b, obstacle.A, obstacle.b)
        value = np.array(f(pose, l, m)).ravel()
        inside = np.all(value >= con.lb - 1e-9) and np.all(value <= con.ub + 1e-9)
        assert inside == ok, (pose, value, polytope_distance(body, obstacle))


def test_batched_body_dual_guesses_equal_the_single_guess():
    spec, rng = VehicleSpec(), np.random.default_rng(5)
    poses = np.column_stack([rng.uniform(3, 32, 100), rng.uniform(8, 27, 100), rng.uniform(-4, 4, 100)])
    for obstacle in (o.polytope.normalized() for o in paper_lot().obstacles):
        lam, mu = body_dual_guesses(poses, spec, obstacle.A, obstacle.b)
        for pose, l_batch, m_batch in zip(poses, lam, mu):
            body = body_polytope(pose, spec)
            l_single, m_single = obca_dual_guess(body.A, body.b, obstacle.A, obstacle.b)
            np.testing.assert_allclose(l_batch, l_single, atol=1e-9)
            np.testing.assert_allclose(m_batch, m_single, atol=1e-9)


def test_vehicle_pair_dual_guesses_equal_the_single_guess_and_certify_the_distance():
    spec, rng = VehicleSpec(), np.random.default_rng(6)
    n = 300
    poses = np.column_stack([rng.uniform(0, 6, n), rng.uniform(0, 6, n), rng.uniform(-4, 4, n)])
    others = np.column_stack([rng.uniform(0, 6, n), rng.uniform(0, 6, n), rng.uniform(-4, 4, n)])
    others[::4, 2] = poses[::4, 2]  # parallel bodies: both bodies' normals tie
    others[1::4, 2] = poses[1::4, 2] + np.pi / 2
    lam, mu = body_pair_dual_guesses(poses, others, spec)
    separated = 0
    for pose, other, l_batch, m_batch in zip(poses, others, lam, mu):
        body, theirs = body_polytope(pose, spec), body_polytope(other, spec)
        l_single, m_single = obca_dual_guess(body.A, body.b, theirs.A, theirs.b)
        np.testing.assert_allclose(l_batch, l_single, atol=1e-9)
        np.testing.assert_allclose(m_batch, m_single, atol=1e-9)
        d = polytope_distance(body, theirs)
        if d > 0:  # the guess is a certificate of the exact distance
            np.testing.assert_allclose(body.A.T @ l_batch + theirs.A.T @ m_batch, 0, atol=1e-9)
            assert abs(-body.b @ l_batch - theirs.b @ m_batch - d) < 1e-9
            separated += 1
    assert 50 < separated < n  # both separated and overlapping pairs were drawn
