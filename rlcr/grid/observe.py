"""What an agent of the grid world observes: the compact `grid` tensor, or the paper's `rgb` picture.

Both are pictures of the whole map, ego-relative in the paper's sense: the observing vehicle ("ego") and its goal
have channels (or a colour) of their own, the other vehicles share the rest. Both are channels-first and use
image orientation: array row r is grid row y = ny - 1 - r (north up), column c is grid column x = c.

`grid` channels (float32, 0 or 1; shape (10, ny, nx)):

    0 walls                    5 other driving vehicles' fronts
    1 ego front                6 other driving vehicles' backs
    2 ego back                 7 other driving vehicles' goal fronts
    3 ego goal front           8 other driving vehicles' goal backs
    4 ego goal back            9 parked vehicles (reached their goal; both cells; they still block)

Everything is computed for a batch of worlds at once (`GridFrames`) with numpy, no per-agent Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from rlcr.grid.episode import GridFrames
from rlcr.grid.render import rgb_observations

GRID_CHANNELS = ("walls", "ego front", "ego back", "ego goal front", "ego goal back", "others' fronts",
                 "others' backs", "others' goal fronts", "others' goal backs", "parked vehicles")
OBS_MODES = ("grid", "rgb")


def grid_observations(frames: GridFrames) -> np.ndarray:
    """The `grid` observation of every slot: float32 (B, V, 10, ny, nx). Empty slots get the map without ego."""
    b, v = frames.present.shape
    h, w = frames.grid_shape
    hw = h * w
    front, back = frames.flat_index(frames.cells[..., 0:2]), frames.flat_index(frames.cells[..., 2:4])
    goal_front, goal_back = frames.flat_index(frames.goals[..., 0:2]), frames.flat_index(frames.goals[..., 2:4])
    out = np.zeros((b, v, len(GRID_CHANNELS), hw), dtype=np.float32)
    out[:, :, 0] = frames.wall_picture.reshape(hw)
    pb, pv = np.nonzero(frames.present)
    for channel, where in ((1, front), (2, back), (3, goal_front), (4, goal_back)):
        out[pb, pv, channel, where[pb, pv]] = 1.0
    # Per-world maps of all driving vehicles, then each ego's own entries taken out again.
    driving = frames.present & ~frames.parked
    db, dv = np.nonzero(driving)
    world = np.zeros((b, 5, hw), dtype=np.float32)
    for channel, where in ((0, front), (1, back), (2, goal_front), (3, goal_back)):
        world[db, channel, where[db, dv]] = 1.0
    kb, kv = np.nonzero(frames.parked)
    world[kb, 4, front[kb, kv]] = 1.0
    world[kb, 4, back[kb, kv]] = 1.0
    out[:, :, 5:10] = world[:, None]
    for channel, where in ((5, front), (6, back), (7, goal_front), (8, goal_back)):
        out[db, dv, channel, where[db, dv]] = 0.0
    return out.reshape(b, v, len(GRID_CHANNELS), h, w)


@dataclass(frozen=True)
class Observer:
    """Turns frames into observations of one mode; `pixels_per_cell` sets the size of `rgb` pictures."""

    mode: str = "grid"
    pixels_per_cell: int = 10  # the paper's 140 x 140 picture of the 14 x 14 grid

    def __post_init__(self):
        if self.mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {self.mode!r}")
        ppc = self.pixels_per_cell
        if isinstance(ppc, bool) or not isinstance(ppc, int) or ppc < 1:
            raise ValueError(f"pixels_per_cell must be a positive integer, got {ppc!r}")

    def shape(self, walls: np.ndarray) -> tuple[int, int, int]:
        nx, ny = walls.shape
        if self.mode == "grid":
            return (len(GRID_CHANNELS), ny, nx)
        return (3, ny * self.pixels_per_cell, nx * self.pixels_per_cell)

    def space(self, walls: np.ndarray) -> spaces.Box:
        if self.mode == "grid":
            return spaces.Box(0.0, 1.0, self.shape(walls), dtype=np.float32)
        return spaces.Box(0, 255, self.shape(walls), dtype=np.uint8)

    def __call__(self, frames: GridFrames) -> np.ndarray:
        """(B, V, *shape) observations of every slot of every world."""
        if self.mode == "grid":
            return grid_observations(frames)
        return rgb_observations(frames, self.pixels_per_cell)
