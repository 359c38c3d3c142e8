"""A strategy's path as a first guess for the reference problem: poses through the strategy cells, in time.

The guess need not be feasible; it puts IPOPT in the right homotopy class (which side of each obstacle, which
way to turn) with headings unwrapped along the cell sequence, so that a vehicle turning from pi to -pi/2 is
guessed (and its target heading chosen) as turning a quarter to the left, not three quarters to the right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from rlcr.core.cells import GridLayout, Placement, PlacementAnchor, placement_pose, wrap_angle
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario import TargetSet


def unwrapped_headings(placements: tuple[Placement, ...], start_psi: float) -> np.ndarray:
    """Cell headings per strategy step, continuous from the start heading (a grid step turns by at most
    pi/4)."""
    headings = np.empty(len(placements))
    headings[0] = start_psi + wrap_angle(placements[0].heading - start_psi)
    for l in range(1, len(placements)):
        headings[l] = headings[l - 1] + wrap_angle(placements[l].heading - placements[l - 1].heading)
    return headings


def nearest_equivalent(angle: float, near: float) -> float:
    """angle + 2 pi k for the integer k that brings it nearest to `near`."""
    return near + float(wrap_angle(angle - near))


@dataclass(frozen=True, eq=False)
class StrategyPath:
    """Rear-axle poses (L+1, 3) at the strategy step times (L+1,), headings unwrapped; start and end exact."""

    step_times: np.ndarray
    poses: np.ndarray

    def guess(self, times: np.ndarray, spec: VehicleSpec) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 5) and inputs (n, 2) at increasing `times`, within the vehicle's limits.

        Poses follow monotone cubic interpolation of the step poses (a waiting step stays put); the speed is
        the path's velocity along the heading, the steering angle the one that turns at the path's heading
        rate, and the inputs their finite differences.
        """
        times = np.asarray(times, dtype=float)
        path = PchipInterpolator(self.step_times, self.poses, axis=0)
        pose, rate = path(times), path.derivative()(times)
        heading_unit = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
        speed = np.clip(np.einsum("ij,ij->i", rate[:, :2], heading_unit), spec.v_min, spec.v_max)
        moving = np.abs(speed) > 0.1
        steer = np.where(moving, np.arctan(spec.wheelbase * rate[:, 2] / np.where(moving, speed, 1.0)), 0.0)
        steer = np.clip(steer, -spec.delta_max, spec.delta_max)
        states = np.column_stack([pose, speed, steer])
        if len(times) > 1:
            rates = np.gradient(states[:, 3:5], times, axis=0)
        else:
            rates = np.zeros((1, 2))
        inputs = np.clip(rates, spec.input_lower, spec.input_upper)
        return states, inputs


def strategy_path(placements: tuple[Placement, ...], start_state: np.ndarray, target: TargetSet,
                  step_times: np.ndarray, grid: GridLayout, spec: VehicleSpec) -> StrategyPath:
    """The guessed poses at the step times: the start pose, cell poses, and a last pose inside the target.

    A cell pose has its axles centred between the two cells' centres (`PlacementAnchor.CENTRED`): each axle as
    deep in its strategy set as the other, on diagonal steps too, and the bodies the search keeps apart
    (`SearchConfig.body_gap`) are the ones guessed here."""
    headings = unwrapped_headings(placements, float(start_state[2]))
    poses = np.stack([placement_pose(p, grid, PlacementAnchor.CENTRED, spec.wheelbase, h)
                      for p, h in zip(placements, headings)])
    poses[0] = np.asarray(start_state, dtype=float)[:3]
    end_heading = nearest_equivalent(target.psi, headings[-1])
    poses[-1, 0] = np.clip(poses[-1, 0], *target.x_range)
    poses[-1, 1] = np.clip(poses[-1, 1], *target.y_range)
    poses[-1, 2] = end_heading
    return StrategyPath(np.asarray(step_times, dtype=float), poses)
