"""RGB pictures of the grid world in the paper's style (Fig. 2a): walls blue on black, vehicles as squares and
their goals as circles, one colour per vehicle, the front brighter than the back.

Two views of the same frames: `rgb_observations` is every agent's ego-relative observation (the ego and its goal
always in the first colour, orange; the others in the following colours, counted on from the ego), and
`render_global` the picture of a world with vehicle k in colour k (orange, cyan, white/grey, magenta, then more).
Both are drawn for a whole batch at once: a label per pixel, then one colour lookup.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from rlcr.grid.episode import GridFrames

# (front, back) colour per vehicle: the paper's four, then more of the same kind.
VEHICLE_COLOURS = (
    ((255, 128, 0), (140, 70, 0)),  # orange
    ((0, 255, 212), (0, 130, 108)),  # cyan
    ((255, 255, 255), (110, 110, 110)),  # white / grey
    ((255, 0, 148), (130, 0, 75)),  # magenta
    ((255, 235, 0), (130, 120, 0)),  # yellow
    ((60, 220, 60), (25, 105, 25)),  # green
    ((150, 90, 255), (75, 45, 130)),  # violet
    ((255, 60, 60), (130, 25, 25)),  # red
)
WALL_COLOUR = (0, 0, 255)
FREE_COLOUR = (0, 0, 0)
CAR_MARGIN = 0.1  # blank border of a car square, as a fraction of the cell, so that touching cars stay apart
GOAL_RADIUS = 0.4  # goal circle radius, as a fraction of the cell

_FREE, _WALL = 0, 1  # labels; vehicle k's front is 2 + 2 k, its back 3 + 2 k
_COLOUR_TABLE = np.array([FREE_COLOUR, WALL_COLOUR, *(c for pair in VEHICLE_COLOURS for c in pair)], dtype=np.uint8)


@lru_cache(maxsize=8)
def _pixel_layout(h: int, w: int, ppc: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For a (h, w)-cell picture at ppc pixels per cell: each pixel's cell, and the car-square and goal-disc masks."""
    offset = (np.arange(ppc) + 0.5) / ppc - 0.5  # pixel centre relative to its cell centre, in cells
    square_1d = np.abs(offset) <= 0.5 - CAR_MARGIN
    square = np.tile(square_1d[:, None] & square_1d[None, :], (h, w))
    disc = np.tile(offset[:, None] ** 2 + offset[None, :] ** 2 <= GOAL_RADIUS ** 2, (h, w))
    rows, cols = np.arange(h * ppc) // ppc, np.arange(w * ppc) // ppc
    cell = rows[:, None] * w + cols[None, :]
    for a in (square, disc, cell):
        a.flags.writeable = False
    return cell.ravel(), square.ravel(), disc.ravel()


def _draw(frames: GridFrames, world: np.ndarray, colour: np.ndarray, ppc: int) -> np.ndarray:
    """Pictures uint8 (E, 3, H, W): view e shows world[e], with vehicle j of that world in colour colour[e, j]."""
    h, w = frames.grid_shape
    n_colours = len(VEHICLE_COLOURS)
    if frames.present.shape[1] > n_colours:
        raise ValueError(f"pictures have {n_colours} vehicle colours, the frames have {frames.present.shape[1]} slots")
    e = len(world)
    hw = h * w
    front, back = frames.flat_index(frames.cells[..., 0:2]), frames.flat_index(frames.cells[..., 2:4])
    goal_front, goal_back = frames.flat_index(frames.goals[..., 0:2]), frames.flat_index(frames.goals[..., 2:4])
    background = np.where(frames.wall_picture.reshape(hw), _WALL, _FREE).astype(np.uint8)
    cars = np.zeros((e, hw), dtype=np.uint8)
    goals = np.zeros((e, hw), dtype=np.uint8)
    ve, vj = np.nonzero(frames.present[world])
    vw = world[ve]
    label = (2 + 2 * colour[ve, vj]).astype(np.uint8)
    goals[ve, goal_front[vw, vj]] = label
    goals[ve, goal_back[vw, vj]] = label + 1
    cars[ve, front[vw, vj]] = label
    cars[ve, back[vw, vj]] = label + 1
    cell, square, disc = _pixel_layout(h, w, ppc)
    car_px, goal_px = cars[:, cell], goals[:, cell]
    pixels = np.where(square & (car_px > 0), car_px, np.where(disc & (goal_px > 0), goal_px, background[cell]))
    return np.ascontiguousarray(np.moveaxis(_COLOUR_TABLE[pixels], -1, 1)).reshape(e, 3, h * ppc, w * ppc)


def ego_colours(n_slots: int) -> np.ndarray:
    """colour[ego, j]: 0 for the ego itself, then 1, 2, ... for the others counted on cyclically from the ego."""
    ego, other = np.meshgrid(np.arange(n_slots), np.arange(n_slots), indexing="ij")
    return (other - ego) % n_slots


def rgb_observations(frames: GridFrames, pixels_per_cell: int = 10) -> np.ndarray:
    """Every slot's ego-relative picture: uint8 (B, V, 3, ny * ppc, nx * ppc)."""
    b, v = frames.present.shape
    world = np.repeat(np.arange(b), v)
    colour = np.tile(ego_colours(v), (b, 1))
    pictures = _draw(frames, world, colour, pixels_per_cell)
    return pictures.reshape(b, v, *pictures.shape[1:])


def render_global(frames: GridFrames, pixels_per_cell: int = 10, world: int = 0) -> np.ndarray:
    """The picture of one world with every vehicle in its own colour: uint8 (ny * ppc, nx * ppc, 3)."""
    v = frames.present.shape[1]
    picture = _draw(frames, np.array([world]), np.arange(v)[None, :], pixels_per_cell)[0]
    return np.ascontiguousarray(picture.transpose(1, 2, 0))
