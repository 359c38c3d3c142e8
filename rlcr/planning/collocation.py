"""Radau collocation on the unit element: the nodes, state basis, derivative matrix and quadrature weights
that discretise problem (9) on finite elements."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True, eq=False)
class Radau:
    """Radau collocation of a degree: nodes tau_0 = 0 < tau_1 < ... < tau_d = 1 on the unit element."""

    tau: np.ndarray  # (d+1,)
    basis: np.ndarray  # (d+1, d+1): polynomial coefficients (highest power first) of the state basis l_r
    derivative: np.ndarray  # (d+1, d+1): D[r, j] = l_r'(tau_j)
    weights: np.ndarray  # (d,): quadrature weights on tau_1..tau_d

    @classmethod
    def of_degree(cls, degree: int) -> Radau:
        tau = np.append(0.0, ca.collocation_points(degree, "radau"))
        basis = _lagrange_coefficients(tau)
        derivative = np.array([[np.polyval(np.polyder(c), t) for t in tau] for c in basis])
        weights = np.array([np.polyval(np.polyint(c), 1.0) for c in _lagrange_coefficients(tau[1:])])
        return cls(tau, basis, derivative, weights)

    def state_basis(self, s: float) -> np.ndarray:
        """Values of the state basis polynomials at local time s in [0, 1]: (d+1,)."""
        return self.basis @ s ** np.arange(len(self.tau) - 1, -1, -1)


def _lagrange_coefficients(nodes: np.ndarray) -> np.ndarray:
    """Row r: coefficients of the Lagrange polynomial that is 1 at nodes[r] and 0 at the other nodes."""
    rows = []
    for r, node in enumerate(nodes):
        others = np.delete(nodes, r)
        rows.append(np.poly(others) / np.prod(node - others))
    return np.array(rows)

