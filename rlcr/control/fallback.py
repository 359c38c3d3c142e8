"""The plan used when an MPC solve fails: stop as fast as the limits allow, steering chosen to keep the
largest clearance to obstacles and to the other vehicles' predictions, or go on with the plan the vehicle
broadcast in the period before, if that keeps a larger clearance.

The others planned against that broadcast: a vehicle that promised to move out of another's way and brakes in
place instead, because its solve failed, can be run into by a vehicle that counted on its leaving and is too
fast to stop.

Every candidate is simulated with the model itself from the measured state (RK4, inputs within limits), so it
is dynamically feasible by construction; a braking profile's speed never changes sign.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rlcr.core.dynamics import rk4
from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.scenario import VehicleSpec


@dataclass(frozen=True, eq=False)
class BrakingPlan:
    states: np.ndarray  # (N + 1, 5), states[0] is the measured state
    inputs: np.ndarray  # (N, 2)
    steering: str  # which steering profile was chosen
    clearance: float  # smallest distance (m) of the plan's node bodies to the hazards (inf if none)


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
    for profile, first in candidates:
        steering = "hold" if profile == BROADCAST else profile
        states, inputs = _simulate(state, spec, tau, horizon, steering, first)
        clearance = _clearance(states, spec, obstacles, others)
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


def _clearance(states: np.ndarray, spec: VehicleSpec, obstacles: Sequence[np.ndarray],
               others: Sequence[np.ndarray]) -> float:
    corners = body_corners(states[1:], spec)
    radius = 0.5 * math.hypot(spec.length, spec.width)
    centres = corners.mean(axis=1)
    best = math.inf
    for verts in obstacles:
        o_centre = verts.mean(axis=0)
        o_radius = float(np.linalg.norm(verts - o_centre, axis=1).max())
        bound = np.linalg.norm(centres - o_centre, axis=1) - radius - o_radius
        for k in np.flatnonzero(bound < best):
            best = min(best, polygon_distance(corners[k], verts))
    for other in others:
        other_corners = body_corners(np.asarray(other)[1:len(states)], spec)
        bound = np.linalg.norm(centres - other_corners.mean(axis=1), axis=1) - 2 * radius
        for k in np.flatnonzero(bound < best):
            best = min(best, polygon_distance(corners[k], other_corners[k]))
    return best
