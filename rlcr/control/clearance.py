"""Safety between samples: how far a body can stray from its node-to-node interpolation, and the clearances
of a closed-loop run measured with the exact polygon distance on the plant's sub-samples.

OBCA binds only at the nodes. Over one period every body point p(t) stays within
eps = tau^2 / 8 * max |p''| of the straight chord between its node positions, so the body lies within eps of
the convex combination (1 - s) B0 + s B1 of its node bodies. That combination's distance to a convex obstacle
O is the distance of the origin to (1 - s) (B0 - O) + s (B1 - O): at least the interpolated node distance
(1 - s) d0 + s d1 while one separating direction serves both nodes (a body sliding along an edge), but lower
where the separating direction turns between the nodes (a corner passing a corner). Adding eps (obstacles,
geofence) or 2 eps (vehicle pairs) to d_min at the nodes covers the first case exactly; the MPC adds an
allowance on top for the second (`MpcConfig.obstacle_allowance`, `vehicle_allowance`), and the audit measures
what is left. Against obstacles a swept constraint removes the second case; between two moving vehicles it is
bounded instead: the distance is 1-Lipschitz in the bodies' points, so between two nodes it falls at most half
the largest relative chord of a body point below the smaller node distance (`pass_margin`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.scenario import Scenario, VehicleSpec


def intersample_deviation(spec: VehicleSpec, tau: float) -> float:
    """Upper bound (m) on any body point's distance from its chord between two nodes tau apart."""
    tan_d, sec2_d = math.tan(spec.delta_max), 1.0 / math.cos(spec.delta_max) ** 2
    yaw_rate = spec.v_max * tan_d / spec.wheelbase
    yaw_accel = (spec.a_max * tan_d + spec.v_max * sec2_d * spec.omega_max) / spec.wheelbase
    axle_accel = math.hypot(spec.a_max, spec.v_max * yaw_rate)
    arm = math.hypot(max(spec.front_length, spec.rear_overhang), spec.width / 2)  # farthest body point
    body_accel = axle_accel + arm * math.hypot(yaw_accel, yaw_rate**2)
    return tau**2 / 8.0 * body_accel


def pass_margin(mine: np.ndarray, other: np.ndarray, spec: VehicleSpec) -> np.ndarray:
    """Extra node margin (m) against another vehicle for the dip between nodes, at nodes 1..N of two node
    sequences (N + 1, >=3): half the largest chord a body point travels in one interval relative to the other
    vehicle's rear axle, summed over both bodies, the larger of the node's two intervals."""
    return pass_margins(mine, np.asarray(other, dtype=float)[None], spec)[0]


def pass_margins(mine: np.ndarray, others: np.ndarray, spec: VehicleSpec) -> np.ndarray:
    """`pass_margin` against each of several vehicles' node sequences (M, N + 1, >=3) at once: (M, N)."""
    mine, others = np.asarray(mine, dtype=float), np.asarray(others, dtype=float)
    mine_steps = np.diff(body_corners(mine[:, :3], spec), axis=0)[None]  # (1, N, 4, 2)
    their_steps = np.diff(body_corners(others[..., :3], spec), axis=1)  # (M, N, 4, 2)
    axle = np.diff(others[..., :2], axis=1)[:, :, None, :]  # (M, N, 1, 2)
    chord = (np.linalg.norm(mine_steps - axle, axis=3).max(axis=2)
             + np.linalg.norm(their_steps - axle, axis=3).max(axis=2)) / 2
    return np.maximum(chord, np.concatenate([chord[:, 1:], np.zeros((len(others), 1))], axis=1))


@dataclass(frozen=True)
class Clearances:
    """Smallest distances (m) over all samples; the `_at` fields name the pair and the sample index of each
    minimum."""

    vehicle_vehicle: float
    vehicle_obstacle: float
    geofence: float  # smallest inward distance of a body corner from the geofence boundary
    vehicle_vehicle_at: tuple[str, str, int] | None
    vehicle_obstacle_at: tuple[str, str, int] | None

    @property
    def minimum(self) -> float:
        return min(self.vehicle_vehicle, self.vehicle_obstacle)


def sampled_clearances(scenario: Scenario, states: np.ndarray, exact_below: float = 1.0) -> Clearances:
    """Clearances of states (V, S, 5) (V vehicles, S samples) with the exact polygon distance.

    Pairs whose bounding circles are more than `exact_below` apart are not measured exactly: their distance
    is at least that, so every minimum below `exact_below` is exact.
    """
    states = np.asarray(states, dtype=float)
    ids, spec = scenario.vehicle_ids, scenario.vehicle
    if states.ndim != 3 or states.shape[0] != len(ids):
        raise ValueError(f"states must have shape ({len(ids)}, S, 5); got {states.shape}")
    corners = body_corners(states, spec)  # (V, S, 4, 2)
    centres = corners.mean(axis=2)
    radius = 0.5 * math.hypot(spec.length, spec.width)

    vv, vv_at = math.inf, None
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            bound = np.linalg.norm(centres[i] - centres[j], axis=1) - 2 * radius
            for s in np.flatnonzero(bound < exact_below):
                d = polygon_distance(corners[i, s], corners[j, s])
                if d < vv:
                    vv, vv_at = d, (ids[i], ids[j], int(s))
    if vv_at is None and len(ids) > 1:
        vv = exact_below  # no pair came closer than the bound

    vo, vo_at = math.inf, None
    for o in scenario.lot.obstacles:
        verts = o.polytope.vertices
        o_centre = verts.mean(axis=0)
        o_radius = float(np.linalg.norm(verts - o_centre, axis=1).max())
        for i in range(len(ids)):
            bound = np.linalg.norm(centres[i] - o_centre, axis=1) - radius - o_radius
            for s in np.flatnonzero(bound < exact_below):
                d = polygon_distance(corners[i, s], verts)
                if d < vo:
                    vo, vo_at = d, (ids[i], o.name, int(s))
    if vo_at is None:
        vo = exact_below

    fence = scenario.lot.geofence.normalized()
    inward = fence.b[None, None, None, :] - np.einsum("vsck,mk->vscm", corners, fence.A)
    return Clearances(float(vv), float(vo), float(inward.min()), vv_at, vo_at)
