"""Exact distances between the collision boxes of a world's bodies, with python-fcl.

The bodies are the boxes of `rlcr.sim.mjcf`, all `collision_height` tall so that the 3-D distance of two of
them is the planar distance of their footprints: *vehicles* (the footprint of `VehicleSpec`, posed by the
rear axle's (x, y, psi)) and *static boxes* (rectangles: the lot's obstacles, and any others a caller adds,
such as parked vehicles). Index `i < n_vehicles` is vehicle i, the rest are the static boxes in order.

The method is the audit's (`rlcr.audit`): `fcl.collide` on the boxes (a dedicated box-box test) decides
overlap; separated pairs get the distance between the boxes as triangle meshes (exact; FCL's GJK between
boxes is wrong when faces are parallel, fcl issue #508, the common case in a lot of axis-aligned rows);
overlapping pairs get `fcl.distance` with signed distance enabled (minus the penetration depth).

`nearest(a, k)` finds the k bodies nearest to body a without computing every exact distance: the gap between
axis-aligned bounding boxes bounds each distance from below, so candidates are measured in the order of that
bound until the k-th exact distance is no larger than the next bound.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import fcl
import numpy as np

from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario import Scenario
from rlcr.sim.mjcf import Rectangle, polytope_rectangle


@dataclass(frozen=True)
class Nearest:
    """One body near another: its index, the exact signed distance (m; negative: minus the penetration) and
    the point of that body nearest to the other (world x, y; m)."""

    index: int
    distance: float
    point: tuple[float, float]


def box_mesh(lx: float, ly: float, lz: float) -> fcl.BVHModel:
    """A centred box lx x ly x lz as a closed triangle mesh (12 triangles)."""
    corners = np.array([[sx * lx / 2, sy * ly / 2, sz * lz / 2]
                        for sz in (-1, 1) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    triangles = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    mesh = fcl.BVHModel()
    mesh.beginModel(len(corners), len(triangles))
    mesh.addSubModel(corners, triangles)
    mesh.endModel()
    return mesh


def rotation_z(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def footprint_rectangle(spec: VehicleSpec, pose: Sequence[float]) -> Rectangle:
    """The footprint of a vehicle whose rear axle is at pose (x, y, psi)."""
    x, y, psi = (float(p) for p in pose[:3])
    offset = (spec.front_length - spec.rear_overhang) / 2
    return Rectangle((x + offset * math.cos(psi), y + offset * math.sin(psi)),
                     (spec.length / 2, spec.width / 2), psi)


def rectangle_corners(rect: Rectangle) -> np.ndarray:
    """The four corners (4, 2) of a rectangle."""
    c, s = math.cos(rect.angle), math.sin(rect.angle)
    hx, hy = rect.half_size
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return np.asarray(rect.center) + local @ np.array([[c, s], [-s, c]])


class BoxDistances:
    """Exact distances between `n_vehicles` moving vehicle boxes and fixed static boxes (module docstring).

    `set_poses(poses)` places the vehicles (rear axles (V, 3)); then `distance(a, b)`, `closest(a, b)` and
    `nearest(a, k)` measure between bodies by index."""

    def __init__(self, spec: VehicleSpec, n_vehicles: int, statics: Sequence[Rectangle], height: float):
        self.spec, self.n_vehicles, self.height = spec, int(n_vehicles), float(height)
        self.statics = tuple(statics)
        self.n_bodies = self.n_vehicles + len(self.statics)
        self._offset = (spec.front_length - spec.rear_overhang) / 2
        sizes = [(spec.length, spec.width)] * self.n_vehicles
        sizes += [(2 * r.half_size[0], 2 * r.half_size[1]) for r in self.statics]
        self._boxes = [fcl.CollisionObject(fcl.Box(lx, ly, height)) for lx, ly in sizes]
        self._meshes = [fcl.CollisionObject(box_mesh(lx, ly, height)) for lx, ly in sizes]
        self._bounds = [(0.0, 0.0, 0.0, 0.0)] * self.n_bodies  # x_lo, y_lo, x_hi, y_hi of each footprint
        for k, rect in enumerate(self.statics, start=self.n_vehicles):
            pose = fcl.Transform(rotation_z(rect.angle), np.array([*rect.center, height / 2]))
            self._boxes[k].setTransform(pose)
            self._meshes[k].setTransform(pose)
            corners = rectangle_corners(rect)
            self._bounds[k] = (*map(float, corners.min(axis=0)), *map(float, corners.max(axis=0)))
        self._collide = fcl.CollisionRequest(num_max_contacts=1, enable_contact=False)
        self._signed = {True: fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True),
                        False: fcl.DistanceRequest(enable_signed_distance=True)}
        self._separated = {True: fcl.DistanceRequest(enable_nearest_points=True),
                           False: fcl.DistanceRequest()}

    @classmethod
    def of_scenario(cls, scenario: Scenario, height: float, extra: Sequence[Rectangle] = ()) -> BoxDistances:
        """The boxes of a scenario: its vehicles, then its obstacles (lot order), then `extra`."""
        statics = [polytope_rectangle(o.polytope, f"obstacle {o.name!r}") for o in scenario.lot.obstacles]
        return cls(scenario.vehicle, len(scenario.vehicles), [*statics, *extra], height)

    def set_poses(self, poses: np.ndarray) -> None:
        """Place the vehicles at rear-axle poses (V, >= 3) (x, y, psi)."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[0] != self.n_vehicles or poses.shape[1] < 3:
            raise ValueError(f"poses must have shape ({self.n_vehicles}, 3), got {poses.shape}")
        spec, h = self.spec, self.height
        for v, (x, y, psi) in enumerate(poses[:, :3].tolist()):
            c, s = math.cos(psi), math.sin(psi)
            cx, cy = x + self._offset * c, y + self._offset * s
            pose = fcl.Transform(rotation_z(psi), np.array([cx, cy, h / 2]))
            self._boxes[v].setTransform(pose)
            self._meshes[v].setTransform(pose)
            # the footprint's bounding box: rear-axle frame extents [-rear, front] x [-w/2, w/2]
            ex = spec.length / 2 * abs(c) + spec.width / 2 * abs(s)
            ey = spec.length / 2 * abs(s) + spec.width / 2 * abs(c)
            self._bounds[v] = (cx - ex, cy - ey, cx + ex, cy + ey)

    def _query(self, a: int, b: int, points: bool) -> tuple[float, tuple[float, float] | None]:
        if fcl.collide(self._boxes[a], self._boxes[b], self._collide, fcl.CollisionResult()):
            result = fcl.DistanceResult()
            d = fcl.distance(self._boxes[a], self._boxes[b], self._signed[points], result)
        else:
            result = fcl.DistanceResult()
            d = fcl.distance(self._meshes[a], self._meshes[b], self._separated[points], result)
        if not points:
            return float(d), None
        p = result.nearest_points[1]
        return float(d), (float(p[0]), float(p[1]))

    def distance(self, a: int, b: int) -> float:
        """The exact signed distance (m) between bodies a and b."""
        return self._query(a, b, points=False)[0]

    def closest(self, a: int, b: int) -> Nearest:
        """Body b's distance to body a and its point nearest to a."""
        d, p = self._query(a, b, points=True)
        return Nearest(b, d, p)

    def _gap(self, a: int, b: int) -> float:
        ax0, ay0, ax1, ay1 = self._bounds[a]
        bx0, by0, bx1, by1 = self._bounds[b]
        return math.hypot(max(0.0, bx0 - ax1, ax0 - bx1), max(0.0, by0 - ay1, ay0 - by1))

    def lower_bounds(self, a: int) -> np.ndarray:
        """(n_bodies,): the gaps between body a's bounding box and every body's, each <= the exact distance
        (0 for a itself)."""
        return np.array([self._gap(a, b) for b in range(self.n_bodies)])

    def nearest(self, a: int, candidates: Sequence[int], k: int) -> list[Nearest]:
        """The (up to) k candidates nearest to body a, nearest first, with exact distances and points."""
        if k <= 0:
            return []
        ranked = sorted((self._gap(a, int(c)), int(c)) for c in candidates if c != a)
        found: list[Nearest] = []
        for bound, c in ranked:
            if len(found) >= k and found[k - 1].distance <= bound:
                break
            found.append(self.closest(a, c))
            found.sort(key=lambda n: n.distance)
        return found[:k]
