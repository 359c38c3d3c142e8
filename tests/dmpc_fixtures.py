"""Synthetic scenarios and references for the MPC tests: straight drives with a trapezoidal speed profile,
and a two-vehicle swap in the aisle where the references pass closer than the MPC's margins allow."""

from __future__ import annotations

import math

import numpy as np

from rlcr.core.trajectory import PiecewisePolynomial, Reference
from rlcr.scenario import Placement, Pose, Scenario, TargetSet, VehicleTask, paper_lot


def straight_reference(vehicle_id: str, start: tuple[float, float], end: tuple[float, float], psi: float,
                       speed: float = 1.5, accel: float = 1.0, dt: float = 0.1) -> Reference:
    """Drive from start to end (rear axle) along psi, accelerating, cruising and braking at rest at the
    end."""
    start_p, end_p = np.array(start, float), np.array(end, float)
    length = float(np.linalg.norm(end_p - start_p))
    direction = (end_p - start_p) / length if length > 0 else np.zeros(2)
    t_acc = speed / accel
    if accel * t_acc**2 > length:
        t_acc = math.sqrt(length / accel)
        speed = accel * t_acc
    d_acc = 0.5 * accel * t_acc**2
    t_cruise = (length - 2 * d_acc) / speed if speed > 0 else 0.0
    total = max(2 * t_acc + t_cruise, dt)
    t = np.append(np.arange(0.0, total, dt), total)
    braking = np.maximum(total - t, 0.0)
    s = np.where(t < t_acc, 0.5 * accel * t**2,
                 np.where(t < t_acc + t_cruise, d_acc + speed * (t - t_acc),
                          length - 0.5 * accel * braking**2))
    v = np.where(t < t_acc, accel * t, np.where(t < t_acc + t_cruise, speed, accel * braking))
    a = np.where(t < t_acc, accel, np.where(t < t_acc + t_cruise, 0.0, -accel))
    states = np.stack([start_p[0] + s * direction[0], start_p[1] + s * direction[1], np.full_like(t, psi), v,
                       np.zeros_like(t)], axis=1)
    inputs = np.stack([a, np.zeros_like(t)], axis=1)
    return Reference(vehicle_id, PiecewisePolynomial.linear(t, states), PiecewisePolynomial.linear(t, inputs),
                     np.array([0.0, total]))


def swap_scenario(lane_gap: float = 1.9, length: float = 19.0) -> tuple[Scenario, dict[str, Reference]]:
    """Vehicle a drives east, b west, on lines lane_gap apart (bodies 1.8 m wide): they pass lane_gap - 1.8 m
    apart if they follow their references, which is less than d_min plus the MPC's margin for 1.9."""
    ya, yb = 17.5 - lane_gap / 2, 17.5 + lane_gap / 2
    xa, xb = 6.0, 6.0 + length + 4.0
    a = VehicleTask("a", Pose(xa, ya, 0.0),
                    TargetSet((xa + length - 1.0, xa + length + 1.0), (ya - 0.5, ya + 0.5), 0.0),
                    Placement((3, 6), (2, 6)), Placement((10, 6), (9, 6)))
    b = VehicleTask("b", Pose(xb, yb, math.pi),
                    TargetSet((xb - length - 1.0, xb - length + 1.0), (yb - 0.5, yb + 0.5), math.pi),
                    Placement((10, 7), (11, 7)), Placement((3, 7), (4, 7)))
    scenario = Scenario("swap", paper_lot(), (a, b))
    refs = {"a": straight_reference("a", (xa, ya), (xa + length, ya), 0.0),
            "b": straight_reference("b", (xb, yb), (xb - length, yb), math.pi)}
    return scenario, refs
