"""From strategy cells to strategy-guided sets in metres (paper eq. (8)).

At step l, the rear-axle centre must lie in the back cell's square and the front-axle centre in the front
cell's square, each shrunk inwards by `shrink` metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlcr.scenario import GridLayout
from rlcr.strategy.core import StrategyError, VehicleStrategy


@dataclass(frozen=True, eq=False)
class StrategySets:
    """Boxes [[xmin, xmax], [ymin, ymax]] per strategy step l = 0..L for the rear and front axle centres."""

    vehicle_id: str
    back: np.ndarray  # (L+1, 2, 2)
    front: np.ndarray  # (L+1, 2, 2)

    @property
    def n_steps(self) -> int:
        return len(self.back) - 1

    @staticmethod
    def _inside(boxes: np.ndarray, points: np.ndarray, tol: float) -> np.ndarray:
        return np.all((points >= boxes[:, :, 0] - tol) & (points <= boxes[:, :, 1] + tol), axis=1)

    def satisfied(self, rear: np.ndarray, front: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """Per step, whether rear-axle points (L+1, 2) and front-axle points (L+1, 2) lie in their boxes."""
        return self._inside(self.back, rear, tol) & self._inside(self.front, front, tol)


def cell_box(grid: GridLayout, cell: tuple[int, int], shrink: float) -> np.ndarray:
    (x0, x1), (y0, y1) = grid.cell_bounds(cell)
    return np.array([[x0 + shrink, x1 - shrink], [y0 + shrink, y1 - shrink]])


def strategy_sets(strategy: VehicleStrategy, grid: GridLayout, shrink: float) -> StrategySets:
    """The strategy-guided sets of one vehicle's strategy, its cells shrunk by `shrink` metres (the references
    use `ReferenceConfig.shrink`)."""
    if not 0 <= shrink < grid.cell_size / 2:
        raise StrategyError(f"shrink must be in [0, {grid.cell_size / 2}) m, got {shrink}")
    back = np.stack([cell_box(grid, p.back, shrink) for p in strategy.placements])
    front = np.stack([cell_box(grid, p.front, shrink) for p in strategy.placements])
    return StrategySets(strategy.vehicle_id, back, front)
