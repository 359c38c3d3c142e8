"""The plan used when an MPC solve fails: stop as fast as the limits allow, steering chosen to keep the
largest clearance to obstacles and to the other vehicles' predictions, or go on with the plan the vehicle
broadcast in the period before, if that keeps a larger clearance.

The others planned against that broadcast: a vehicle that promised to move out of another's way and brakes in
place instead, because its solve failed, can be run into by a vehicle that counted on its leaving and is too
fast to stop.

Every candidate is simulated with the model itself from the measured state (RK4, inputs within limits), so it
is dynamically feasible by construction; a braking profile's speed never changes sign. Its clearance is
measured between the nodes too (`SAMPLES_PER_PERIOD`): at 2 m/s a body moves 0.2 m in a period, and a plan
whose node bodies all keep d_min can still pass a corner closer between them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rlcr.core.cells import wrap_angle
from rlcr.core.dynamics import rk4
from rlcr.core.geometry import body_corners, polygon_distances
from rlcr.scenario import VehicleSpec


@dataclass(frozen=True, eq=False)
class BrakingPlan:
    states: np.ndarray  # (N + 1, 5), states[0] is the measured state
    inputs: np.ndarray  # (N, 2)
    steering: str  # which steering profile was chosen
    clearance: float  # smallest distance (m) of the plan's bodies, at and between its nodes, to the hazards
    # (inf if none)


SAMPLES_PER_PERIOD = 10
"""Samples per period at which a candidate's clearance is measured, the last at the node: every 10 ms, as the
audit samples the plant, so a body at the top speed moves a few centimetres between samples."""
STEERING_PROFILES = ("hold", "straighten", "left", "right")
BROADCAST = "broadcast"  # the profile of the candidate that goes on with the plan broadcast before


def braking_plan(state: np.ndarray, spec: VehicleSpec, tau: float, horizon: int,
                 obstacles: Sequence[np.ndarray], others: Sequence[np.ndarray],
                 broadcast: np.ndarray | None = None) -> BrakingPlan:
    """Braking plans for each steering profile and, given the inputs `broadcast` (M, 2) still ahead in the
    plan broadcast before, that plan followed by braking with the steering held; the candidate with the
    largest clearance wins (ties: the first, braking before the broadcast plan).

    obstacles: polygon vertices (m, 2) each; others: other vehicles' predicted states (N + 1, >=3) at the
    plan's nodes.
    """
    state = np.asarray(state, dtype=float)
    if state.shape != (5,):
        raise ValueError(f"state must have shape (5,), got {state.shape}")
    candidates = [(profile, np.zeros((0, 2))) for profile in STEERING_PROFILES]
    if broadcast is not None and len(broadcast):
        candidates.append((BROADCAST, np.asarray(broadcast, dtype=float)[:horizon]))
    best = None
    moving = [_between_nodes(np.asarray(other, dtype=float)[:horizon + 1, :3]) for other in others]
    for profile, first in candidates:
        steering = "hold" if profile == BROADCAST else profile
        states, inputs = _simulate(state, spec, tau, horizon, steering, first)
        clearance = _clearance(_samples(states, inputs, spec, tau), spec, obstacles, moving)
        if best is None or clearance > best.clearance + 1e-9:
            best = BrakingPlan(states, inputs, profile, clearance)
    return best


def _simulate(state: np.ndarray, spec: VehicleSpec, tau: float, horizon: int, profile: str,
              first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`first` inputs (M, 2), then braking to rest with the steering profile."""
    states, inputs = [state], []
    z = state
    for k in range(horizon):
        v, delta = z[3], z[4]
        a = float(np.clip(-v / tau, -spec.a_max, spec.a_max))  # full braking, exactly to rest, no reversing
        target = {"hold": delta, "straighten": 0.0, "left": spec.delta_max, "right": -spec.delta_max}[profile]
        omega = float(np.clip((target - delta) / tau, -spec.omega_max, spec.omega_max))
        u = first[k].copy() if k < len(first) else np.array([a, omega])
        z = rk4(z, u, tau, spec.wheelbase)
        z[3] = 0.0 if abs(z[3]) < 1e-12 else z[3]
        z[4] = float(np.clip(z[4], -spec.delta_max, spec.delta_max))
        states.append(z)
        inputs.append(u)
    return np.array(states), np.array(inputs)


def _samples(states: np.ndarray, inputs: np.ndarray, spec: VehicleSpec, tau: float) -> np.ndarray:
    """Poses (N * SAMPLES_PER_PERIOD, 3) along a plan after its measured state: in each period, RK4 with the
    period's input from the node before, in sub-steps of tau / SAMPLES_PER_PERIOD; the last sample of a period
    is its node."""
    m = SAMPLES_PER_PERIOD
    out = np.empty((len(inputs), m, 3))
    z = states[:-1]  # every period at once, each from its node
    for j in range(m - 1):
        z = rk4(z, inputs, tau / m, spec.wheelbase)
        out[:, j] = z[:, :3]
    out[:, m - 1] = states[1:, :3]
    return out.reshape(-1, 3)


def _between_nodes(poses: np.ndarray) -> np.ndarray:
    """Another vehicle's predicted poses (N + 1, 3) at the sample times of `_samples`: each pose on the
    straight line between its nodes, the heading interpolated the short way round."""
    m = SAMPLES_PER_PERIOD
    s = (np.arange(1, m + 1) / m)[None, :, None]
    turn = wrap_angle(np.diff(poses[:, 2]))
    start, step = poses[:-1, None, :], np.column_stack([np.diff(poses[:, :2], axis=0), turn])[:, None, :]
    return (start + s * step).reshape(-1, 3)


def _clearance(poses: np.ndarray, spec: VehicleSpec, obstacles: Sequence[np.ndarray],
               others: Sequence[np.ndarray]) -> float:
    """Smallest distance (m) of the bodies at `poses` (samples after the measured state) to the obstacles
    (vertices) and to the other vehicles at the same samples (`_between_nodes`; a shorter prediction covers
    the first samples only)."""
    corners = body_corners(poses, spec)
    radius = 0.5 * math.hypot(spec.length, spec.width)
    centres = corners.mean(axis=1)
    best = math.inf
    for verts in obstacles:
        o_centre = verts.mean(axis=0)
        o_radius = float(np.linalg.norm(verts - o_centre, axis=1).max())
        near = np.flatnonzero(np.linalg.norm(centres - o_centre, axis=1) - radius - o_radius < best)
        if len(near):
            best = min(best, float(polygon_distances(corners[near], verts).min()))
    for other in others:
        n = min(len(other), len(poses))
        other_corners = body_corners(other[:n], spec)
        gaps = np.linalg.norm(centres[:n] - other_corners.mean(axis=1), axis=1) - 2 * radius
        near = np.flatnonzero(gaps < best)
        if len(near):
            best = min(best, float(polygon_distances(corners[near], other_corners[near]).min()))
    return best
