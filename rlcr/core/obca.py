"""OBCA: exact, smooth collision avoidance between convex polytopes by strong duality (paper eq. (7), (10)).

dist({p : G p <= g}, {p : A p <= b}) >= d  holds iff there are lam >= 0, mu >= 0 with

    -g' lam - b' mu >= d,    G' lam + A' mu = 0,    ||A' mu|| <= 1.

The paper writes s = A' mu as an extra variable; here it is eliminated, which leaves the same feasible set
with two fewer variables and two fewer equalities per pair. The planner and the MPC share these builders, and
the warm start of the dual variables from a pair of known poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import nnls

from rlcr.core.geometry import Polytope, body_corners, body_halfspaces, polygon_distances
from rlcr.core.vehicle import VehicleSpec


@dataclass(frozen=True)
class ObcaConstraints:
    """Constraint expressions g(x) with bounds lb <= g(x) <= ub, stacked for one polytope pair."""

    expr: ca.MX | ca.SX
    lb: np.ndarray
    ub: np.ndarray


Matrix = ca.SX | ca.MX | ca.DM | np.ndarray


def body_G_g(pose: ca.SX | ca.MX, spec: VehicleSpec) -> tuple[ca.SX | ca.MX, ca.SX | ca.MX]:
    """The body polytope G(z) (4 x 2), g(z) (4 x 1) at a symbolic pose (x, y, psi, ...), unit-normal rows."""
    G, g = body_halfspaces(pose[0], pose[1], pose[2], spec, lib=ca)
    return ca.vertcat(*[ca.horzcat(*row) for row in G]), ca.vertcat(*g)


def obca_pair(G: Matrix, g: Matrix, A: Matrix, b: Matrix, lam: ca.SX | ca.MX, mu: ca.SX | ca.MX,
              d_min: float | ca.SX | ca.MX) -> ObcaConstraints:
    """Constraints for dist(body_1, body_2) >= d_min; lam >= 0 and mu >= 0 are left to the variable bounds.

    G, g describe the first polytope (usually the controlled body, symbolic in its pose); A, b the second
    (an obstacle, numeric, or another vehicle's body at its broadcast pose). Rows of G and A must be unit
    normals for ||A' mu|| <= 1 to bound the right dual norm.
    """
    separation = -ca.dot(g, lam) - ca.dot(b, mu) - d_min
    balance = ca.mtimes(G.T, lam) + ca.mtimes(A.T, mu)
    direction = ca.mtimes(A.T, mu)
    expr = ca.vertcat(separation, balance, ca.dot(direction, direction))
    lb = np.array([0.0, 0.0, 0.0, -np.inf])
    ub = np.array([np.inf, 0.0, 0.0, 1.0])
    return ObcaConstraints(expr, lb, ub)


def obca_dual_guess(G: np.ndarray, g: np.ndarray, A: np.ndarray,
                    b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dual variables (lam, mu) that certify the current distance of two separated polytopes (unit-normal
    rows).

    The optimal dual direction is the unit vector from the first polytope's closest point to the second's; lam
    and mu express it in the cones of the active face normals (non-negative least squares). For overlapping
    polytopes the direction of least penetration is used, which still gives a consistent starting point.
    """
    P, Q = _vertices(G, g), _vertices(A, b)
    direction = _separating_direction(P, Q)
    lam, _ = nnls(G.T, direction)  # G' lam: outward normals of the first polytope, towards the second
    mu, _ = nnls(A.T, -direction)
    return lam, mu


def body_dual_guesses(poses: np.ndarray, spec: VehicleSpec, A: np.ndarray,
                      b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`obca_dual_guess` for the body at many poses (n, >=3) against one polytope (unit-normal rows),
    vectorised.

    Returns lam (n, 4) in the row order of `body_halfspaces` and mu (n, len(b)). The body's normals are two
    orthonormal pairs, so its cone decomposition is the positive parts of the direction's components.
    """
    poses = np.asarray(poses, dtype=float)
    P, Q = body_corners(poses, spec), _vertices(A, b)
    G = _body_normals(poses)
    q_edges = np.roll(Q, -1, axis=0) - Q
    q_normals = np.stack([q_edges[:, 1], -q_edges[:, 0]], axis=1)
    q_normals /= np.linalg.norm(q_normals, axis=1, keepdims=True)
    Qs = np.broadcast_to(Q, (len(poses),) + Q.shape)
    direction = _dual_directions(P, Qs, -np.broadcast_to(q_normals, (len(poses),) + q_normals.shape), G)
    lam = np.maximum(np.einsum("nkj,nj->nk", G, direction), 0.0)
    mu = np.stack([nnls(A.T, -n)[0] for n in direction]) if len(poses) else np.zeros((0, len(b)))
    return lam, mu


def body_pair_dual_guesses(poses: np.ndarray, other_poses: np.ndarray,
                           spec: VehicleSpec) -> tuple[np.ndarray, np.ndarray]:
    """`obca_dual_guess` for the body at poses (n, >=3) against another vehicle's body at poses (n, >=3),
    pose by pose, vectorised: lam (n, 4) and mu (n, 4), each in the row order of `body_halfspaces`.

    Both bodies' normals are two orthonormal pairs, so both cone decompositions are the positive parts of the
    direction's components (what the non-negative least squares of `obca_dual_guess` find).
    """
    poses, other_poses = np.asarray(poses, dtype=float), np.asarray(other_poses, dtype=float)
    P, Q = body_corners(poses, spec), body_corners(other_poses, spec)
    G, A = _body_normals(poses), _body_normals(other_poses)
    direction = _dual_directions(P, Q, -A, G)
    lam = np.maximum(np.einsum("nkj,nj->nk", G, direction), 0.0)
    mu = np.maximum(np.einsum("nkj,nj->nk", A, -direction), 0.0)
    return lam, mu


def _body_normals(poses: np.ndarray) -> np.ndarray:
    """The body's outward unit normals (n, 4, 2) at poses (n, >=3), in the row order of `body_halfspaces`."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1), np.stack([-c, -s], -1),
                     np.stack([s, -c], -1)], 1)


def _dual_directions(P: np.ndarray, Q: np.ndarray, q_candidates: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Per pair, the unit vector from the polygon P (n, k, 2) towards Q (n, m, 2) along which they are
    farthest apart (or least overlapping): the best of P's outward normals G (n, k', 2) and Q's inward ones
    `q_candidates` (n, m', 2), or, where the closest points are two vertices, the line between them."""
    n = len(P)
    candidates = np.concatenate([G, q_candidates], axis=1)
    gaps = np.einsum("nmj,ncj->nmc", Q, candidates).min(1) - np.einsum("nkj,ncj->nkc", P, candidates).max(1)
    best = np.argmax(gaps, axis=1)
    direction = candidates[np.arange(n), best]
    best_gap = gaps[np.arange(n), best]
    diffs = Q[:, None, :, :] - P[:, :, None, :]  # (n, k, m, 2)
    flat = (diffs**2).sum(-1).reshape(n, -1)
    pair = diffs.reshape(n, -1, 2)[np.arange(n), np.argmin(flat, axis=1)]
    vertex_pair = (best_gap > 0) & (polygon_distances(P, Q) > best_gap + 1e-9)
    length = np.linalg.norm(pair, axis=1, keepdims=True)  # 0 only for touching bodies: no vertex pair there
    unit = np.divide(pair, length, out=np.zeros_like(pair), where=length > 0)
    return np.where(vertex_pair[:, None], unit, direction)


def _vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return Polytope(A, b).vertices


def _separating_direction(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Unit vector pointing from P towards Q along which they are farthest apart (or least overlapping)."""
    def normals(poly: np.ndarray) -> np.ndarray:  # outward unit edge normals (1, m, 2)
        edges = np.roll(poly, -1, axis=0) - poly
        out = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        return (out / np.linalg.norm(out, axis=1, keepdims=True))[None]

    return _dual_directions(P[None], Q[None], -normals(Q), normals(P))[0]


def geofence_rows(z: ca.SX, spec: VehicleSpec, fence: Polytope) -> ca.SX:
    """A p for the four body corners p at state z, stacked (16,): all <= b keeps the body inside
    {A p <= b}."""
    c, s = ca.cos(z[2]), ca.sin(z[2])
    half = spec.width / 2
    local = [(spec.front_length, -half), (spec.front_length, half), (-spec.rear_overhang, half),
             (-spec.rear_overhang, -half)]
    return ca.vertcat(*[ca.mtimes(fence.A, ca.vertcat(z[0] + c * lx - s * ly, z[1] + s * lx + c * ly))
                        for lx, ly in local])
