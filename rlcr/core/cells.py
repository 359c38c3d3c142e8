"""Grid cells and placements: the discrete world's geometry and move rules, and a placement's metric pose.

A vehicle in the grid occupies two cells, front and back, 4- or 8-adjacent; its heading is a multiple of pi/4.
Seven actions move it (stop, forward turning right, straight or left, backward likewise); `apply_action` is
where a move leads in a free grid (walls and other vehicles are the grid world's business).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from rlcr.core.geometry import Polytope

Cell = tuple[int, int]

def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """The angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def angle_difference(a: float, b: float) -> float:
    """Smallest signed difference a - b of two headings, in [-pi, pi)."""
    return wrap_angle(a - b)


@dataclass(frozen=True)
class Placement:
    """A vehicle in the grid: its front and back cells, 4- or 8-adjacent."""

    front: Cell
    back: Cell

    @property
    def heading(self) -> float:
        return math.atan2(self.front[1] - self.back[1], self.front[0] - self.back[0])

    @property
    def cells(self) -> tuple[Cell, Cell]:
        return (self.front, self.back)

    @property
    def is_adjacent(self) -> bool:
        dx, dy = self.front[0] - self.back[0], self.front[1] - self.back[1]
        return max(abs(dx), abs(dy)) == 1

    @property
    def is_axis_aligned(self) -> bool:
        return self.is_adjacent and (self.front[0] == self.back[0] or self.front[1] == self.back[1])


@dataclass(frozen=True)
class GridLayout:
    """The discrete grid laid over the lot: cell (i, j) is [x0 + L i, x0 + L (i+1)] x [y0 + L j, y0 + L (j+1)]
    (L the cell size, (x0, y0) the origin)."""

    cell_size: float = 2.5
    shape: tuple[int, int] = (14, 14)
    origin: tuple[float, float] = (0.0, 0.0)

    def cell_box(self, cell: Cell) -> Polytope:
        x0 = self.origin[0] + self.cell_size * cell[0]
        y0 = self.origin[1] + self.cell_size * cell[1]
        return Polytope.box((x0, x0 + self.cell_size), (y0, y0 + self.cell_size))

    def cell_bounds(self, cell: Cell) -> tuple[tuple[float, float], tuple[float, float]]:
        x0 = self.origin[0] + self.cell_size * cell[0]
        y0 = self.origin[1] + self.cell_size * cell[1]
        return (x0, x0 + self.cell_size), (y0, y0 + self.cell_size)

    def cell_center(self, cell: Cell) -> np.ndarray:
        return np.array(self.origin) + self.cell_size * (np.asarray(cell, dtype=float) + 0.5)

    def on_grid(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.shape[0] and 0 <= cell[1] < self.shape[1]

    def cell_of(self, point: np.ndarray) -> Cell:
        i, j = np.floor((np.asarray(point, dtype=float) - np.array(self.origin)) / self.cell_size).astype(int)
        return (int(i), int(j))

    def cell_contains(self, cell: Cell, point: np.ndarray, tol: float = 1e-9) -> bool:
        (x0, x1), (y0, y1) = self.cell_bounds(cell)
        return x0 - tol <= point[0] <= x1 + tol and y0 - tol <= point[1] <= y1 + tol


N_ACTIONS = 7
ACTION_NAMES = ("stop", "forward-right", "forward", "forward-left", "backward, heading -pi/4", "backward",
                "backward, heading +pi/4")
STOP = 0
# action -> (heading change in multiples of pi/4, +1 forward / -1 backward / 0 stop)
_ACTION_TABLE = ((0, 0), (-1, 1), (0, 1), (1, 1), (-1, -1), (0, -1), (1, -1))
# heading index (multiples of pi/4, counter-clockwise from +x) -> unit grid step
_STEPS = tuple((round(math.cos(k * math.pi / 4)), round(math.sin(k * math.pi / 4))) for k in range(8))


def heading_index(placement: Placement) -> int:
    dx, dy = placement.front[0] - placement.back[0], placement.front[1] - placement.back[1]
    return _STEPS.index((dx, dy))


def apply_action(placement: Placement, action: int) -> Placement:
    """Where a vehicle would be after `action` in a free grid."""
    turn, direction = _ACTION_TABLE[action]
    if direction == 0:
        return placement
    sx, sy = _STEPS[(heading_index(placement) + turn) % 8]
    if direction > 0:
        f = placement.front
        return Placement((f[0] + sx, f[1] + sy), f)
    b = placement.back
    return Placement(b, (b[0] - sx, b[1] - sy))


class PlacementAnchor(Enum):
    """Where a vehicle in a placement has its axles, for the placement's metric pose (`placement_pose`). The
    two agree on an axis-aligned placement when the wheelbase is one cell (the paper's 2.5 m)."""

    BACK_CELL = "rear axle at the back cell's centre"
    """The rear axle at the back cell's centre, the front axle a wheelbase ahead of it."""
    CENTRED = "axles centred between the cells' centres"
    """Both axles on the line between the two cells' centres, centred on its midpoint: each axle equally far
    from its own cell's centre, on a diagonal placement (cell centres a cell's diagonal apart) too."""


def placement_pose(placement: Placement, grid: GridLayout, anchor: PlacementAnchor,
                   wheelbase: float | None = None, heading: float | None = None) -> np.ndarray:
    """Rear-axle pose (x, y, psi) of a vehicle in `placement` with its axles where `anchor` says. `wheelbase`
    (m) is needed by `CENTRED` only; `heading` is the placement's own by default, or an equivalent of it (2 pi
    k away) that keeps a sequence of headings continuous."""
    heading = placement.heading if heading is None else heading
    if anchor is PlacementAnchor.BACK_CELL:
        rear = grid.cell_center(placement.back)
    elif wheelbase is None:
        raise ValueError("placement_pose: the centred anchor needs the wheelbase")
    else:
        middle = (grid.cell_center(placement.front) + grid.cell_center(placement.back)) / 2
        rear = middle - wheelbase / 2 * np.array([math.cos(heading), math.sin(heading)])
    return np.array([rear[0], rear[1], heading])
