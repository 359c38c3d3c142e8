"""The kinematic bicycle model of the paper, eq. (1)-(2): numpy (batched) and CasADi forms from one
definition.

State z = (x, y, psi, v, delta) at the rear axle, input u = (a, omega) with omega the steering rate.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

STATE_NAMES = ("x", "y", "psi", "v", "delta")
INPUT_NAMES = ("a", "omega")
NX, NU = 5, 2


def _bicycle_rhs(z: Any, u: Any, wheelbase: float, cos: Any, sin: Any, tan: Any, stack: Any) -> Any:
    _, _, psi, v, delta = ((z[..., k] for k in range(NX)) if isinstance(z, np.ndarray)
                           else (z[k] for k in range(NX)))
    a, omega = (u[..., k] for k in range(NU)) if isinstance(u, np.ndarray) else (u[k] for k in range(NU))
    return stack([v * cos(psi), v * sin(psi), v / wheelbase * tan(delta), a, omega])


def bicycle(z: np.ndarray, u: np.ndarray, wheelbase: float) -> np.ndarray:
    """dz/dt for states (..., 5) and inputs (..., 2)."""
    z, u = np.asarray(z, dtype=float), np.asarray(u, dtype=float)
    return _bicycle_rhs(z, u, wheelbase, np.cos, np.sin, np.tan, lambda parts: np.stack(parts, axis=-1))


def bicycle_casadi(z: Any, u: Any, wheelbase: float) -> Any:
    """dz/dt for CasADi column vectors z (5) and u (2)."""
    return _bicycle_rhs(z, u, wheelbase, ca.cos, ca.sin, ca.tan, lambda parts: ca.vertcat(*parts))


def rk4_step(f: Any, z: Any, u: Any, dt: float) -> Any:
    """One classical Runge-Kutta step of dz/dt = f(z, u) with u held constant (numpy or CasADi)."""
    k1 = f(z, u)
    k2 = f(z + dt / 2 * k1, u)
    k3 = f(z + dt / 2 * k2, u)
    k4 = f(z + dt * k3, u)
    return z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4(z: np.ndarray, u: np.ndarray, dt: float, wheelbase: float, substeps: int = 1) -> np.ndarray:
    """The state after dt under constant input u, by `substeps` RK4 steps (numpy, batched)."""
    h = dt / substeps
    for _ in range(substeps):
        z = rk4_step(lambda zz, uu: bicycle(zz, uu, wheelbase), z, u, h)
    return z


def rk4_casadi(wheelbase: float, dt: float, name: str = "f_dt") -> ca.Function:
    """The discrete-time model f_dt(z, u) of eq. (2) as a CasADi Function."""
    z, u = ca.SX.sym("z", NX), ca.SX.sym("u", NU)
    z_next = rk4_step(lambda zz, uu: bicycle_casadi(zz, uu, wheelbase), z, u, dt)
    return ca.Function(name, [z, u], [z_next], ["z", "u"], ["z_next"])
