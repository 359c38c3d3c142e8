"""What an agent of the grid world observes: the compact `grid` tensor, its `grid-paired` variant, or the
paper's `rgb` picture.

All are pictures of the whole map, ego-relative in the paper's sense: the observing vehicle ("ego") and its
goal have channels (or a colour) of their own. All are channels-first and use image orientation: array row r
is grid row y = ny - 1 - r (north up), column c is grid column x = c.

`grid` channels (float32, 0 or 1; shape (10, ny, nx)):

    0 walls                    5 other driving vehicles' fronts
    1 ego front                6 other driving vehicles' backs
    2 ego back                 7 other driving vehicles' goal fronts
    3 ego goal front           8 other driving vehicles' goal backs
    4 ego goal back            9 parked vehicles (reached their goal; both cells; they still block)

In `grid` the other vehicles share channels 5-8, so with two or more others the ego cannot tell whose goal is
whose. `grid-paired` (float32, shape (18, ny, nx)) gives each other driving vehicle a group of four channels
of its own, its cells drawn together with its goal's; the groups follow the scenario order, the ego and the
parked vehicles skipped, so it takes at most PAIRED_MAX_OTHERS other driving vehicles:

    0 walls, 1-4 ego front, back, goal front, goal back (as in `grid`)
    5 + 4 k .. 8 + 4 k   the k-th other driving vehicle's front, back, goal front, goal back (k = 0, 1, 2)
    17 parked vehicles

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
# `grid-paired` channel groups: the random scenarios of training have at most 4 vehicles
PAIRED_MAX_OTHERS = 3
PAIRED_GRID_CHANNELS = ("walls", "ego front", "ego back", "ego goal front", "ego goal back", *(
    f"other {k} {part}" for k in range(PAIRED_MAX_OTHERS)
    for part in ("front", "back", "goal front", "goal back")
), "parked vehicles")
OBS_MODES = ("grid", "grid-paired", "rgb")
CHANNELS = {"grid": GRID_CHANNELS, "grid-paired": PAIRED_GRID_CHANNELS}  # the channel names of the grid modes


_EGO_CHANNELS = np.array([1, 2, 3, 4])  # channels of front, back, goal front, goal back
_OTHERS_FIRST_CHANNEL = 5


def grid_observations(frames: GridFrames, paired: bool = False) -> np.ndarray:
    """The `grid` (or with `paired` the `grid-paired`) observation of every slot: float32 (B, V, C, ny, nx).
    Empty slots get the map without ego."""
    b, v = frames.present.shape
    h, w = frames.grid_shape
    channels = PAIRED_GRID_CHANNELS if paired else GRID_CHANNELS
    hw, n_channels = h * w, len(channels)
    # picture index of (front, back, goal front, goal back) of every vehicle: (B, V, 4)
    points = np.concatenate([frames.cells, frames.goals], axis=-1)
    where = (h - 1 - points[..., 1::2]) * w + points[..., 0::2]
    out = np.zeros((b, v, n_channels, hw), dtype=np.float32)
    out[:, :, 0] = frames.wall_picture.reshape(hw)
    # Every entry as an index into the flat output, three scatters in all: small batches stay cheap too.
    view = (np.arange(b * v) * (n_channels * hw)).reshape(b, v, 1, 1)  # start of each slot's observation
    ego = (view[:, :, 0] + _EGO_CHANNELS * hw + where)[frames.present]
    # others[b, i, j]: vehicle j is drawn in the observation of slot i as another driving vehicle
    others = (frames.present & ~frames.parked)[:, None, :] & ~np.eye(v, dtype=bool)
    if paired:
        group = np.cumsum(others, axis=2) - 1  # j's rank among slot i's other driving vehicles
        if np.any(group[others] >= PAIRED_MAX_OTHERS):
            raise ValueError(f"grid-paired observations take at most {PAIRED_MAX_OTHERS} other driving "
                             f"vehicles")
        first = _OTHERS_FIRST_CHANNEL + 4 * group[..., None]  # (B, V, V, 1)
    else:
        first = np.full((1, 1, 1, 1), _OTHERS_FIRST_CHANNEL)  # the others share one group of channels
    other_entries = (view + (first + np.arange(4)) * hw + where[:, None])[others]
    parked = (view + (n_channels - 1) * hw + where[:, None, :, :2])[np.broadcast_to(frames.parked[:, None, :],
                                                                                    (b, v, v))]
    flat = out.reshape(-1)
    flat[ego.ravel()] = 1.0
    flat[other_entries.ravel()] = 1.0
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
        if self.mode in CHANNELS:
            return (len(CHANNELS[self.mode]), ny, nx)
        return (3, ny * self.pixels_per_cell, nx * self.pixels_per_cell)

    def space(self, walls: np.ndarray) -> spaces.Box:
        if self.mode in CHANNELS:
            return spaces.Box(0.0, 1.0, self.shape(walls), dtype=np.float32)
        return spaces.Box(0, 255, self.shape(walls), dtype=np.uint8)

    def __call__(self, frames: GridFrames) -> np.ndarray:
        """(B, V, *shape) observations of every slot of every world."""
        if self.mode in CHANNELS:
            return grid_observations(frames, paired=self.mode == "grid-paired")
        return rgb_observations(frames, self.pixels_per_cell)
