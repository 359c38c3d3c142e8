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


_EGO_CHANNELS = np.array([1, 2, 3, 4])  # channels of front, back, goal front, goal back
_OTHER_CHANNELS = np.array([5, 6, 7, 8])
_PARKED_CHANNEL = 9


def grid_observations(frames: GridFrames) -> np.ndarray:
    """The `grid` observation of every slot: float32 (B, V, 10, ny, nx). Empty slots get the map without ego."""
    b, v = frames.present.shape
    h, w = frames.grid_shape
    hw, n_channels = h * w, len(GRID_CHANNELS)
    # picture index of (front, back, goal front, goal back) of every vehicle: (B, V, 4)
    points = np.concatenate([frames.cells, frames.goals], axis=-1)
    where = (h - 1 - points[..., 1::2]) * w + points[..., 0::2]
    out = np.zeros((b, v, n_channels, hw), dtype=np.float32)
    out[:, :, 0] = frames.wall_picture.reshape(hw)
    # Every entry as an index into the flat output, three scatters in all: small batches stay cheap too.
    view = (np.arange(b * v) * (n_channels * hw)).reshape(b, v, 1, 1)  # start of each slot's observation
    ego = (view[:, :, 0] + _EGO_CHANNELS * hw + where)[frames.present]
    others = (view + _OTHER_CHANNELS * hw + where[:, None])[(frames.present & ~frames.parked)[:, None, :]
                                                             & ~np.eye(v, dtype=bool)]
    parked = (view + _PARKED_CHANNEL * hw + where[:, None, :, :2])[np.broadcast_to(frames.parked[:, None, :], (b, v, v))]
    flat = out.reshape(-1)
    flat[ego.ravel()] = 1.0
    flat[others.ravel()] = 1.0
    flat[parked.ravel()] = 1.0
    return out.reshape(b, v, n_channels, h, w)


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
