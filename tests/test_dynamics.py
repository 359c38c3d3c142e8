import numpy as np
from scipy.integrate import solve_ivp

from rlcr.core.dynamics import bicycle, bicycle_casadi, rk4, rk4_casadi
from rlcr.scenario import VehicleSpec

SPEC = VehicleSpec()


def _random_state_input(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    z = np.array([rng.uniform(0, 30), rng.uniform(0, 30), rng.uniform(-np.pi, np.pi),
                  rng.uniform(SPEC.v_min, SPEC.v_max), rng.uniform(-0.8, 0.8)])
    u = rng.uniform(SPEC.input_lower, SPEC.input_upper)
    return z, u


def _fine(z: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    sol = solve_ivp(lambda t, x: bicycle(x, u, SPEC.wheelbase), (0.0, dt), z, rtol=1e-12, atol=1e-12,
                    method="DOP853")
    return sol.y[:, -1]


def test_rk4_matches_a_fine_integration_with_fourth_order_convergence():
    rng = np.random.default_rng(0)
    for _ in range(20):
        z, u = _random_state_input(rng)
        u[1] = np.clip(u[1], -0.05, 0.05)  # keep delta away from its limit over the interval
        exact = _fine(z, u, 0.5)
        coarse = np.abs(rk4(z, u, 0.5, SPEC.wheelbase, substeps=5) - exact).max()
        fine = np.abs(rk4(z, u, 0.5, SPEC.wheelbase, substeps=10) - exact).max()
        assert coarse < 1e-5
        assert fine < coarse / 8 or fine < 1e-11  # halving the step cuts the error about 16 times


def test_one_mpc_step_of_rk4_is_accurate():
    rng = np.random.default_rng(1)
    for _ in range(50):
        z, u = _random_state_input(rng)
        assert np.abs(rk4(z, u, 0.1, SPEC.wheelbase) - _fine(z, u, 0.1)).max() < 1e-6


def test_casadi_and_numpy_models_agree():
    rng = np.random.default_rng(2)
    step = rk4_casadi(SPEC.wheelbase, 0.1)
    for _ in range(20):
        z, u = _random_state_input(rng)
        np.testing.assert_allclose(np.array(bicycle_casadi(z, u, SPEC.wheelbase)).ravel(),
                                   bicycle(z, u, SPEC.wheelbase), atol=1e-12)
        np.testing.assert_allclose(np.array(step(z, u)).ravel(), rk4(z, u, 0.1, SPEC.wheelbase), atol=1e-12)
