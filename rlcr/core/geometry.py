"""Convex polygons in the plane: H-polytopes, the vehicle body at a pose, exact signed distances.

One geometry serves the planner's and the MPC's OBCA constraints, the audit, the MJCF and the pictures, so a
change of vehicle size is one edit (in `rlcr.core.vehicle.VehicleSpec`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from rlcr.core.vehicle import VehicleSpec


@dataclass(frozen=True, eq=False)
class Polytope:
    """A bounded convex polygon {p : A p <= b}; rows of A need not be normalised."""

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        b = np.asarray(self.b, dtype=float).reshape(-1)
        if A.ndim != 2 or A.shape[1] != 2 or A.shape[0] != b.shape[0] or A.shape[0] < 3:
            raise ValueError(f"a polytope needs A of shape (m, 2) and b of shape (m,), m >= 3; got "
                             f"{A.shape}, {b.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("polytope A and b must be finite")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        if len(self.vertices) < 3:
            raise ValueError("polytope is empty or unbounded")

    @classmethod
    def box(cls, x: tuple[float, float], y: tuple[float, float]) -> Polytope:
        """The axis-aligned rectangle [x0, x1] x [y0, y1]."""
        (x0, x1), (y0, y1) = x, y
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"box needs x0 < x1 and y0 < y1; got x={x}, y={y}")
        return cls(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([x1, y1, -x0, -y0]))

    @classmethod
    def from_vertices(cls, vertices: np.ndarray) -> Polytope:
        """The polytope of a counter-clockwise convex polygon."""
        v = np.asarray(vertices, dtype=float)
        edges = np.roll(v, -1, axis=0) - v
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # outward for a ccw polygon
        return cls(normals, np.einsum("ij,ij->i", normals, v))

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Polytope) and np.array_equal(self.A, other.A)
                and np.array_equal(self.b, other.b))

    def __hash__(self) -> int:
        return hash((self.A.tobytes(), self.b.tobytes()))

    @property
    def vertices(self) -> np.ndarray:
        """Vertices in counter-clockwise order, shape (k, 2)."""
        cached = self.__dict__.get("_vertices")
        if cached is None:
            cached = _halfspace_vertices(self.A, self.b)
            object.__setattr__(self, "_vertices", cached)
        return cached

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((xmin, xmax), (ymin, ymax)) of the polygon."""
        v = self.vertices
        return (float(v[:, 0].min()), float(v[:, 0].max())), (float(v[:, 1].min()), float(v[:, 1].max()))

    def contains(self, p: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(self.A @ np.asarray(p, dtype=float) <= self.b + tol))

    def normalized(self) -> Polytope:
        """The same set with unit-norm rows, as OBCA's dual norm bound ||A^T mu|| <= 1 wants."""
        norms = np.linalg.norm(self.A, axis=1)
        return Polytope(self.A / norms[:, None], self.b / norms)


def _halfspace_vertices(A: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    points = []
    m = A.shape[0]
    for i in range(m):
        for j in range(i + 1, m):
            M = A[[i, j]]
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            p = np.linalg.solve(M, b[[i, j]])
            if np.all(A @ p <= b + tol * (1.0 + np.abs(b))):
                points.append(p)
    if not points:
        return np.zeros((0, 2))
    pts = np.unique(np.round(np.array(points), 12), axis=0)
    centre = pts.mean(axis=0)
    order = np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    return pts[order]


# ---------------------------------------------------------------- vehicle body


def body_halfspaces(x: Any, y: Any, psi: Any, spec: VehicleSpec, lib: Any = np) -> tuple[list, list]:
    """G(z), g(z) of the body polytope {p : G p <= g} at rear-axle pose (x, y, psi), as nested lists.

    `lib` is numpy for numbers or casadi for symbols; the rows are front, left, rear, right.
    """
    c, s = lib.cos(psi), lib.sin(psi)
    G = [[c, s], [-s, c], [-c, -s], [s, -c]]
    extents = spec.body_extents
    g = [G[k][0] * x + G[k][1] * y + extents[k] for k in range(4)]
    return G, g


def body_polytope(pose: np.ndarray, spec: VehicleSpec) -> Polytope:
    """The body as a Polytope at pose (x, y, psi) (further state entries are ignored)."""
    G, g = body_halfspaces(float(pose[0]), float(pose[1]), float(pose[2]), spec)
    body = Polytope.__new__(Polytope)  # the corners are known: skip the vertex enumeration of __post_init__
    object.__setattr__(body, "A", np.array(G, dtype=float))
    object.__setattr__(body, "b", np.array(g, dtype=float))
    object.__setattr__(body, "_vertices", body_corners(np.asarray(pose, dtype=float)[:3], spec))
    return body


def body_corners(poses: np.ndarray, spec: VehicleSpec) -> np.ndarray:
    """Body corners, counter-clockwise from front-right, for poses of shape (..., >=3): shape (..., 4, 2)."""
    poses = np.asarray(poses, dtype=float)
    front, half, rear = spec.front_length, spec.width / 2.0, spec.rear_overhang
    local = np.array([[front, -half], [front, half], [-rear, half], [-rear, -half]])
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (..., 2, 2)
    return poses[..., None, :2] + np.einsum("...ij,kj->...ki", R, local)


def front_axle(poses: np.ndarray, wheelbase: float) -> np.ndarray:
    """Front-axle centres of rear-axle poses (..., >=3): shape (..., 2)."""
    poses = np.asarray(poses, dtype=float)
    return poses[..., :2] + wheelbase * np.stack([np.cos(poses[..., 2]), np.sin(poses[..., 2])], -1)


# ---------------------------------------------------------------- exact distance


def _points_to_segments(points: np.ndarray, polygon: np.ndarray) -> float:
    """Smallest distance from any of `points` (k, 2) to the boundary of `polygon` (m, 2)."""
    a = polygon
    ab = np.roll(polygon, -1, axis=0) - a  # (m, 2)
    ap = points[:, None, :] - a[None, :, :]  # (k, m, 2)
    t = np.clip(np.einsum("kmj,mj->km", ap, ab) / np.einsum("mj,mj->m", ab, ab), 0.0, 1.0)
    return float(np.sqrt((((ap - t[..., None] * ab) ** 2).sum(-1)).min()))


def _max_separation(P: np.ndarray, Q: np.ndarray) -> float:
    """Largest gap between the projections of P and Q over the edge normals of both (SAT)."""
    best = -np.inf
    for poly in (P, Q):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        pp, qq = P @ normals.T, Q @ normals.T
        best = max(best, float(np.maximum(qq.min(0) - pp.max(0), pp.min(0) - qq.max(0)).max()))
    return best


def polygon_distance(P: np.ndarray, Q: np.ndarray) -> float:
    """Exact signed distance between two convex polygons given by ccw vertices.

    Positive: the Euclidean distance between the sets. Negative: minus the penetration depth (the smallest
    translation that separates them), which for convex polygons is the smallest overlap over both polygons'
    edge normals (separating-axis theorem).
    """
    P, Q = np.asarray(P, dtype=float), np.asarray(Q, dtype=float)
    separation = _max_separation(P, Q)
    if separation <= 0:
        return separation
    return min(_points_to_segments(P, Q), _points_to_segments(Q, P))


def polygon_distances(Ps: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """`polygon_distance` of each of many polygons Ps (n, k, 2) to one polygon Q (m, 2), or pairwise to as
    many polygons Q (n, m, 2), vectorised: shape (n,)."""
    Ps, Q = np.asarray(Ps, dtype=float), np.asarray(Q, dtype=float)
    Qs = Q if Q.ndim == 3 else np.broadcast_to(Q, (len(Ps),) + Q.shape)
    if Qs.shape[0] != Ps.shape[0]:
        raise ValueError(f"polygon_distances: {Ps.shape[0]} polygons paired with {Qs.shape[0]}")
    q_edges, p_edges = _edges(Qs), _edges(Ps)
    # SAT over the edge normals of both polygons at once (n, m + k, 2)
    edges = np.concatenate([q_edges, p_edges], axis=1)
    normals = np.stack([edges[..., 1], -edges[..., 0]], axis=-1)
    normals /= np.sqrt(np.einsum("nej,nej->ne", normals, normals))[..., None]
    pp = np.einsum("nkj,nej->nke", Ps, normals)
    qq = np.einsum("nmj,nej->nme", Qs, normals)
    separation = np.maximum(qq.min(1) - pp.max(1), pp.min(1) - qq.max(1)).max(1)
    gaps = np.minimum(_points_to_segments_batched(Ps, Qs, q_edges),
                      _points_to_segments_batched(Qs, Ps, p_edges))
    return np.where(separation <= 0, separation, gaps)


def _edges(polygons: np.ndarray) -> np.ndarray:
    """Edge vectors (n, m, 2) of polygons (n, m, 2), vertex i to vertex i + 1 (the last back to the first)."""
    return np.concatenate([polygons[:, 1:], polygons[:, :1]], axis=1) - polygons


def _points_to_segments_batched(points: np.ndarray, polygons: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """Per batch entry, the smallest distance from points (n, k, 2) to the boundary of polygons (n, m, 2),
    whose edges are `ab` (n, m, 2)."""
    ap = points[:, :, None, :] - polygons[:, None, :, :]  # (n, k, m, 2)
    t = np.clip(np.einsum("nkmj,nmj->nkm", ap, ab) / np.einsum("nmj,nmj->nm", ab, ab)[:, None, :], 0.0, 1.0)
    return np.sqrt((((ap - t[..., None] * ab[:, None]) ** 2).sum(-1)).min(axis=(1, 2)))


def polytope_distance(P: Polytope, Q: Polytope) -> float:
    """Exact signed distance between two polytopes."""
    return polygon_distance(P.vertices, Q.vertices)


def interiors_overlap(P: Polytope, Q: Polytope) -> bool:
    """True when the interiors of two convex polygons overlap (touching edges do not count)."""
    return _max_separation(P.vertices, Q.vertices) < -1e-9
