import numpy as np
import pytest

from rlcr.core.trajectory import PiecewisePolynomial, Reference


def test_lagrange_pieces_reproduce_polynomials_and_clamp():
    nodes = np.array([0.0, 0.155, 0.645, 1.0])  # any distinct nodes: a cubic is reproduced exactly
    breaks = np.array([0.0, 1.0, 3.0])
    cubic = lambda t: np.stack([t**3 - 2 * t, np.sin(0 * t) + 1.0], -1)
    values = np.stack([cubic(breaks[k] + nodes * (breaks[k + 1] - breaks[k])) for k in range(2)])
    poly = PiecewisePolynomial(breaks, nodes, values)
    t = np.linspace(0, 3, 41)
    np.testing.assert_allclose(poly(t), cubic(t), atol=1e-12)
    np.testing.assert_allclose(poly(-1.0), cubic(np.array(0.0)), atol=1e-12)
    np.testing.assert_allclose(poly(5.0), cubic(np.array(3.0)), atol=1e-12)
    assert poly(1.5).shape == (2,)


def test_linear_interpolant_and_reference_sampling():
    times = np.array([0.0, 1.0, 2.0])
    samples = np.array([[0, 0, 0, 0, 0], [1, 0, 0, 1, 0], [2, 0, 0, 0, 0]], dtype=float)
    ref = Reference("v0", PiecewisePolynomial.linear(times, samples),
                    PiecewisePolynomial.linear(times, np.zeros((3, 2))), step_times=times)
    assert ref.duration == 2.0
    np.testing.assert_allclose(ref.sample(np.array([0.5, 1.5, 9.0]))[:, 0], [0.5, 1.5, 2.0])


@pytest.mark.parametrize("breaks, nodes, shape", [([0.0, 0.0], [0.0, 1.0], (1, 2, 1)),
                                                 ([0.0, 1.0], [0.0, 0.0], (1, 2, 1)),
                                                 ([0.0, 1.0], [0.0, 1.0], (2, 2, 1))])
def test_bad_pieces_are_rejected(breaks, nodes, shape):
    with pytest.raises(ValueError):
        PiecewisePolynomial(np.array(breaks), np.array(nodes), np.zeros(shape))
