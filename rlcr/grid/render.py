"""RGB pictures of the grid world in the paper's style (Fig. 2a): walls blue on black, vehicles as squares and
their goals as circles, one colour per vehicle, the front brighter than the back.

Two views of the same frames: `rgb_observations` is every agent's ego-relative observation (the ego and its
goal always in the first colour, orange; the others in the following colours, counted on from the ego), and
`render_global` the picture of a world with vehicle k in colour k (orange, cyan, white/grey, magenta, then
more). Both are drawn for a whole batch at once: a content code per cell, then one lookup of pre-drawn cell
tiles.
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
_COLOUR_TABLE = np.array([FREE_COLOUR, WALL_COLOUR, *(c for pair in VEHICLE_COLOURS for c in pair)],
                         dtype=np.uint8)


_N_LABELS = len(_COLOUR_TABLE)


@lru_cache(maxsize=8)
def _tiles(ppc: int) -> np.ndarray:
    """RGB tile uint8 (n, 3, ppc, ppc) of every cell content; index
    (car label * _N_LABELS + goal label) * 2 + wall.

    A car square (label 0: none) is drawn over a goal disc (label 0: none) over the free or wall background.
    """
    offset = (np.arange(ppc) + 0.5) / ppc - 0.5  # pixel centre relative to its cell centre, in cells
    square_1d = np.abs(offset) <= 0.5 - CAR_MARGIN
    square = square_1d[:, None] & square_1d[None, :]
    disc = offset[:, None] ** 2 + offset[None, :] ** 2 <= GOAL_RADIUS ** 2
    car, goal, wall = np.meshgrid(np.arange(_N_LABELS), np.arange(_N_LABELS), np.arange(2), indexing="ij")
    car, goal, wall = (a.reshape(-1, 1, 1) for a in (car, goal, wall))
    label = np.where(square & (car > 0), car, np.where(disc & (goal > 0), goal, np.where(wall, _WALL, _FREE)))
    tiles = np.ascontiguousarray(np.moveaxis(_COLOUR_TABLE[label], -1, 1))
    tiles.flags.writeable = False
    return tiles


def _draw(frames: GridFrames, world: np.ndarray, colour: np.ndarray, ppc: int) -> np.ndarray:
    """Pictures uint8 (E, 3, H, W): view e shows world[e], with vehicle j of that world in colour
    colour[e, j]."""
    h, w = frames.grid_shape
    n_colours = len(VEHICLE_COLOURS)
    if frames.present.shape[1] > n_colours:
        raise ValueError(f"pictures have {n_colours} vehicle colours, the frames have "
                         f"{frames.present.shape[1]} slots")
    e = len(world)
    hw = h * w
    front, back = frames.flat_index(frames.cells[..., 0:2]), frames.flat_index(frames.cells[..., 2:4])
    goal_front = frames.flat_index(frames.goals[..., 0:2])
    goal_back = frames.flat_index(frames.goals[..., 2:4])
    cars = np.zeros((e, hw), dtype=np.int64)
    goals = np.zeros((e, hw), dtype=np.int64)
    ve, vj = np.nonzero(frames.present[world])
    vw = world[ve]
    label = 2 + 2 * colour[ve, vj]
    goals[ve, goal_front[vw, vj]] = label
    goals[ve, goal_back[vw, vj]] = label + 1
    cars[ve, front[vw, vj]] = label
    cars[ve, back[vw, vj]] = label + 1
    content = (cars * _N_LABELS + goals) * 2 + frames.wall_picture.reshape(hw)
    pictures = _tiles(ppc)[content.reshape(e, h, w)]  # (E, h, w, 3, ppc, ppc)
    return pictures.transpose(0, 3, 1, 4, 2, 5).reshape(e, 3, h * ppc, w * ppc)


def ego_colours(n_slots: int) -> np.ndarray:
    """colour[ego, j]: 0 for the ego itself, then 1, 2, ... for the others counted on cyclically from the
    ego."""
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
