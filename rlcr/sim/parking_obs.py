"""Observations, goals and rewards of the MuJoCo parking environments (the same for every agent).

Goals (`achieved_goal`, `desired_goal`, 5 numbers, the convention of gymnasium-robotics and highway-env):
((x - cx) / s, (y - cy) / s, cos psi, sin psi, v / v_max) of the rear axle, with (cx, cy) the centre of the
lot's geofence and s = `position_scale`; the desired goal is the target set's centre, its heading and speed
0. The target set's half sizes are not part of the goal: every step's `info` carries them
(`goal_half_size`), so that `compute_reward` of a relabelled goal (hindsight replay) tests the same box.

Success (`goal_success`): |x - x_goal| and |y - y_goal| within the target's half sizes (the box of
`TargetSet.contains`), heading error at most `goal_heading`, |v| at most `goal_speed`: the closed loop's
`at_goal` written on goals.

`observation` (float64, every entry clipped to +-FAR / s, in this order; positions and distances divided by
s, points in the agent's frame: x ahead, y to the left of its rear axle):

- ego, 6: (x - cx) / s, (y - cy) / s, cos psi, sin psi, v / v_max, delta / delta_max;
- goal, 4 (only with `goal_in_observation`): the target centre (x, y) in the ego frame, cos and sin of the
  heading error (target heading minus psi);
- geofence, 3: the body's signed clearance to the geofence (negative: a corner outside) and the outward
  normal of the nearest side in the ego frame;
- `nearest_obstacles` slots, 3 each: exact (FCL) distance of the body to the obstacle and the obstacle's
  point nearest to the body, nearest obstacle first; slots without an obstacle hold (FAR / s, 0, 0);
- `vehicle_slots` slots, 10 each, nearest vehicle first: present (1), exact distance, that vehicle's point
  nearest to the body (2), its rear axle (2), cos and sin of its heading relative to the ego, v / v_max,
  delta / delta_max; empty slots are zeros with distance FAR / s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from rlcr.core.vehicle import VehicleSpec
from rlcr.sim.distances import Nearest
from rlcr.sim.parking_config import ParkingEnvConfig

FAR = 100.0
"""Distance (m) an empty slot reports, and the most any slot reports: larger than any lot."""
GOAL_SIZE = 5
EGO_SIZE, GOAL_OBS_SIZE, FENCE_SIZE, OBSTACLE_SIZE, VEHICLE_SIZE = 6, 4, 3, 3, 10


def observation_size(config: ParkingEnvConfig) -> int:
    return (EGO_SIZE + (GOAL_OBS_SIZE if config.goal_in_observation else 0) + FENCE_SIZE
            + OBSTACLE_SIZE * config.nearest_obstacles + VEHICLE_SIZE * config.vehicle_slots)


def bound(config: ParkingEnvConfig) -> float:
    """Every entry of an observation and a goal is clipped to [-bound, bound]: FAR / position_scale (100 m
    from the lot's centre; speeds, steering angles, cosines and sines are within 1)."""
    return max(FAR / config.position_scale, 1.0)


def observation_space(config: ParkingEnvConfig) -> spaces.Dict:
    """The Dict space of one agent's observation."""
    def box(n: int) -> spaces.Box:
        return spaces.Box(-bound(config), bound(config), (n,), dtype=np.float64)

    return spaces.Dict({"observation": box(observation_size(config)), "achieved_goal": box(GOAL_SIZE),
                        "desired_goal": box(GOAL_SIZE)})


def action_space() -> spaces.Box:
    """(a / a_max, omega / omega_max), each in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


def action_input(action: np.ndarray, spec: VehicleSpec) -> np.ndarray:
    """The input (a, omega) of an action (a / a_max, omega / omega_max), clipped to [-1, 1] first."""
    return np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * np.array([spec.a_max, spec.omega_max])


def to_ego_frame(point: Sequence[float], pose: Sequence[float]) -> tuple[float, float]:
    """A point (x, y) in the frame of rear-axle pose (x, y, psi)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = point[0] - pose[0], point[1] - pose[1]
    return c * dx + s * dy, -s * dx + c * dy


def achieved_goal(state: np.ndarray, center: np.ndarray, config: ParkingEnvConfig,
                  spec: VehicleSpec) -> np.ndarray:
    x, y, psi, v = (float(z) for z in state[:4])
    scale, limit = config.position_scale, bound(config)
    return np.clip([(x - center[0]) / scale, (y - center[1]) / scale, math.cos(psi), math.sin(psi),
                    v / spec.v_max], -limit, limit)


def desired_goal(target_center: np.ndarray, target_psi: float, center: np.ndarray,
                 config: ParkingEnvConfig) -> np.ndarray:
    scale, limit = config.position_scale, bound(config)
    return np.clip([(target_center[0] - center[0]) / scale, (target_center[1] - center[1]) / scale,
                    math.cos(target_psi), math.sin(target_psi), 0.0], -limit, limit)


def heading_error(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """|angle| (rad) between the goals' headings (columns 2, 3: cos, sin)."""
    cross = achieved[..., 2] * desired[..., 3] - achieved[..., 3] * desired[..., 2]
    dot = achieved[..., 2] * desired[..., 2] + achieved[..., 3] * desired[..., 3]
    return np.abs(np.arctan2(cross, dot))


def goal_success(achieved: np.ndarray, desired: np.ndarray, half_size: np.ndarray, config: ParkingEnvConfig,
                 spec: VehicleSpec) -> np.ndarray:
    """Whether each achieved goal is at its desired goal (module docstring); half_size (..., 2) in m."""
    s = config.position_scale
    offset = np.abs(achieved[..., :2] - desired[..., :2]) * s
    return (np.all(offset <= half_size, axis=-1) & (heading_error(achieved, desired) <= config.goal_heading)
            & (np.abs(achieved[..., 4] - desired[..., 4]) * spec.v_max <= config.goal_speed))


def _info_columns(info: Any, n: int, default_half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(collision (n,), effort (n,), goal_half_size (n, 2)) from one info dict or a sequence of n."""
    infos: Sequence[Mapping] = [info] * n if info is None or isinstance(info, Mapping) else list(info)
    if len(infos) != n:
        raise ValueError(f"compute_reward: {len(infos)} infos for {n} goals")
    infos = [i if isinstance(i, Mapping) else {} for i in infos]
    collision = np.array([bool(i.get("collision", False)) for i in infos])
    effort = np.array([float(i.get("effort", 0.0)) for i in infos])
    half = np.array([i.get("goal_half_size", default_half) for i in infos], dtype=float).reshape(n, 2)
    return collision, effort, half


def goal_reward(achieved: np.ndarray, desired: np.ndarray, info: Any, config: ParkingEnvConfig,
                spec: VehicleSpec, default_half: np.ndarray) -> np.ndarray | float:
    """The reward of `ParkingReward`, vectorised: goals (5,) with one info dict give a float, goals (B, 5)
    with B infos (or one) an array (B,)."""
    a, d = np.asarray(achieved, dtype=float), np.asarray(desired, dtype=float)
    single = a.ndim == 1
    a, d = np.atleast_2d(a), np.atleast_2d(d)
    a, d = np.broadcast_arrays(a, d)
    collision, effort, half = _info_columns(info, len(a), default_half)
    w = config.reward
    distance = (np.hypot(a[:, 0] - d[:, 0], a[:, 1] - d[:, 1])
                + w.heading_weight * heading_error(a, d) / np.pi + w.speed_weight * np.abs(a[:, 4] - d[:, 4]))
    reward = (-distance ** w.exponent + w.success_reward * goal_success(a, d, half, config, spec)
              - w.collision_penalty * collision - w.effort_weight * effort)
    return float(reward[0]) if single else reward


class Fence:
    """A convex geofence {p : A p <= b}, its sides as unit outward normals and offsets."""

    def __init__(self, A: np.ndarray, b: np.ndarray):
        norms = np.linalg.norm(A, axis=1)
        self.sides = [(float(n[0] / s), float(n[1] / s), float(c / s)) for n, c, s in zip(A, b, norms)]

    def clearance(self, corners: Sequence[tuple[float, float]]) -> tuple[float, tuple[float, float]]:
        """(signed clearance (m) of a body's corners inside the fence: negative when one is outside,
        the outward unit normal of the side it is nearest to)."""
        best, normal = math.inf, (0.0, 0.0)
        for nx, ny, offset in self.sides:
            slack = min(offset - nx * x - ny * y for x, y in corners)
            if slack < best:
                best, normal = slack, (nx, ny)
        return best, normal


def footprint_corners(state: Sequence[float], spec: VehicleSpec) -> list[tuple[float, float]]:
    """The body's corners at rear-axle pose (x, y, psi), as `rlcr.core.geometry.body_corners`."""
    x, y, psi = float(state[0]), float(state[1]), float(state[2])
    c, s = math.cos(psi), math.sin(psi)
    front, half, rear = spec.front_length, spec.width / 2, spec.rear_overhang
    return [(x + c * lx - s * ly, y + s * lx + c * ly)
            for lx, ly in ((front, -half), (front, half), (-rear, half), (-rear, -half))]


def lot_center(fence_vertices: np.ndarray) -> np.ndarray:
    """The centre (cx, cy) of the box around the lot's geofence: the origin of observations and goals."""
    vertices = np.asarray(fence_vertices, dtype=float)
    return (vertices.min(axis=0) + vertices.max(axis=0)) / 2


def ego_state(observations: np.ndarray, center: np.ndarray, config: ParkingEnvConfig,
              spec: VehicleSpec) -> np.ndarray:
    """The ego's states (..., 5) (x, y, psi, v, delta) that `observations` (..., n) were made at: the inverse
    of the ego entries leading `observe`'s vector (within its clipping)."""
    o, s = np.asarray(observations, dtype=float), config.position_scale
    return np.stack([o[..., 0] * s + center[0], o[..., 1] * s + center[1], np.arctan2(o[..., 3], o[..., 2]),
                     o[..., 4] * spec.v_max, o[..., 5] * spec.delta_max], axis=-1)


def observe(state: np.ndarray, goal: np.ndarray | None, fence: tuple[float, Sequence[float]],
            obstacles: Sequence[Nearest], vehicles: Sequence[tuple[Nearest, np.ndarray]], center: np.ndarray,
            config: ParkingEnvConfig, spec: VehicleSpec) -> np.ndarray:
    """One agent's `observation` vector (module docstring). `goal` is (x, y, psi) of its target centre, or
    None without goal_in_observation; `obstacles` the nearest static boxes; `vehicles` pairs of the nearest
    vehicles' distances and their states (5,)."""
    s = config.position_scale
    pose = [float(z) for z in state[:3]]
    psi, c, sn = pose[2], math.cos(pose[2]), math.sin(pose[2])

    def local(point: Sequence[float]) -> list[float]:
        x, y = to_ego_frame(point, pose)
        return [x / s, y / s]

    out = [(pose[0] - center[0]) / s, (pose[1] - center[1]) / s, c, sn, float(state[3]) / spec.v_max,
           float(state[4]) / spec.delta_max]
    if config.goal_in_observation:
        out += [*local(goal[:2]), math.cos(goal[2] - psi), math.sin(goal[2] - psi)]
    clearance, normal = fence
    out += [clearance / s, c * normal[0] + sn * normal[1], -sn * normal[0] + c * normal[1]]
    for k in range(config.nearest_obstacles):
        if k < len(obstacles):
            out += [min(obstacles[k].distance, FAR) / s, *local(obstacles[k].point)]
        else:
            out += [FAR / s, 0.0, 0.0]
    for k in range(config.vehicle_slots):
        if k < len(vehicles):
            near, other = vehicles[k]
            out += [1.0, min(near.distance, FAR) / s, *local(near.point), *local(other[:2]),
                    math.cos(other[2] - psi), math.sin(other[2] - psi), other[3] / spec.v_max,
                    other[4] / spec.delta_max]
        else:
            out += [0.0, FAR / s] + [0.0] * (VEHICLE_SIZE - 2)
    limit = bound(config)
    return np.clip(np.array(out, dtype=float), -limit, limit)
