"""The metric pose of a grid placement: one function, two named anchors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlcr.core.cells import GridLayout, Placement, PlacementAnchor, placement_pose
from rlcr.core.geometry import front_axle
from rlcr.scenario import paper_lot, task_from_placements

GRID = GridLayout()
WHEELBASE = 2.5


def _axles(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return pose[:2], front_axle(pose, WHEELBASE)


def test_the_back_cell_anchor_puts_the_rear_axle_on_the_back_cell_centre():
    for placement in (Placement((4, 6), (3, 6)), Placement((4, 7), (3, 6))):
        pose = placement_pose(placement, GRID, PlacementAnchor.BACK_CELL)
        np.testing.assert_array_equal(pose[:2], GRID.cell_center(placement.back))
        assert pose[2] == placement.heading


def test_the_centred_anchor_puts_each_axle_equally_far_from_its_cell_centre():
    diagonal = Placement((4, 7), (3, 6))
    pose = placement_pose(diagonal, GRID, PlacementAnchor.CENTRED, WHEELBASE)
    rear, front = _axles(pose)
    off_back = np.linalg.norm(rear - GRID.cell_center(diagonal.back))
    off_front = np.linalg.norm(front - GRID.cell_center(diagonal.front))
    assert off_back == pytest.approx(off_front)
    assert off_back == pytest.approx((math.sqrt(2) * 2.5 - WHEELBASE) / 2)
    # an unwrapped heading (2 pi away) gives the same position
    unwrapped = placement_pose(diagonal, GRID, PlacementAnchor.CENTRED, WHEELBASE,
                               diagonal.heading + 2 * math.pi)
    np.testing.assert_allclose(unwrapped[:2], pose[:2], atol=1e-12)
    with pytest.raises(ValueError, match="wheelbase"):
        placement_pose(diagonal, GRID, PlacementAnchor.CENTRED)


def test_the_anchors_agree_on_an_axis_aligned_placement_one_wheelbase_long():
    aligned = Placement((4, 6), (3, 6))
    np.testing.assert_allclose(placement_pose(aligned, GRID, PlacementAnchor.CENTRED, WHEELBASE),
                               placement_pose(aligned, GRID, PlacementAnchor.BACK_CELL), atol=1e-12)


def test_a_generated_task_starts_at_the_back_cell_anchor():
    lot = paper_lot()
    start = Placement((4, 6), (3, 6))
    task = task_from_placements("v", lot, start, Placement((9, 6), (8, 6)))
    np.testing.assert_array_equal(task.start.as_state()[:3],
                                  placement_pose(start, lot.grid, PlacementAnchor.BACK_CELL))
