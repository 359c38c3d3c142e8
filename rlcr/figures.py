"""Figures in the paper's style, drawn with matplotlib (Agg backend, files only).

`plot_strategy_steps`: the steps of a strategy on the grid map like the paper's Fig. 5, one panel per joint
step: walls blue on black, each vehicle's front (bright) and back (dark) cells in its colour, goals as circles.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from rlcr.grid.render import FREE_COLOUR, VEHICLE_COLOURS, WALL_COLOUR  # noqa: E402
from rlcr.scenario import Scenario  # noqa: E402
from rlcr.strategy.core import Strategy  # noqa: E402

PANEL_COLUMNS = 4
CAR_INSET = 0.08  # blank border of a car square, in cells, so that touching cars stay apart
GOAL_RADIUS = 0.38  # in cells


def _rgb(colour: tuple[int, int, int]) -> tuple[float, float, float]:
    return tuple(c / 255 for c in colour)


def plot_strategy_steps(scenario: Scenario, strategy: Strategy, path: str | Path) -> Path:
    """Write a PNG of every joint step of `strategy` in `scenario`'s grid; returns the path.

    A vehicle whose strategy has ended stays drawn on its goal (it is parked there and still blocks it).
    """
    strategy.check_against(scenario)
    walls = scenario.lot.walls
    free = np.argwhere(~walls)
    (x0, y0), (x1, y1) = free.min(axis=0) - 1, free.max(axis=0) + 1  # the drivable part and one cell of wall
    ids = scenario.vehicle_ids
    n_panels = strategy.makespan + 1
    columns = min(PANEL_COLUMNS, n_panels)
    rows = -(-n_panels // columns)
    width = (x1 - x0 + 1) * 0.28
    height = (y1 - y0 + 1) * 0.28 + 0.35
    fig, axes = plt.subplots(rows, columns, figsize=(columns * width, rows * height + 0.6), squeeze=False)
    background = np.where(walls.T[..., None], _rgb(WALL_COLOUR), _rgb(FREE_COLOUR))
    for step, ax in enumerate(axes.flat):
        ax.set_axis_off()
        if step >= n_panels:
            continue
        ax.imshow(background, origin="lower", extent=(-0.5, walls.shape[0] - 0.5, -0.5, walls.shape[1] - 0.5),
                  interpolation="nearest")
        for k, vid in enumerate(ids):
            front_colour, back_colour = (_rgb(c) for c in VEHICLE_COLOURS[k % len(VEHICLE_COLOURS)])
            goal = scenario.task(vid).grid_goal
            for cell, colour in ((goal.front, front_colour), (goal.back, back_colour)):
                ax.add_patch(Circle(cell, GOAL_RADIUS, facecolor="none", edgecolor=colour, linewidth=1.6))
            cells = strategy.of(vid).placements
            here = cells[min(step, len(cells) - 1)]
            for cell, colour in ((here.front, front_colour), (here.back, back_colour)):
                ax.add_patch(Rectangle((cell[0] - 0.5 + CAR_INSET, cell[1] - 0.5 + CAR_INSET), 1 - 2 * CAR_INSET,
                                       1 - 2 * CAR_INSET, facecolor=colour, edgecolor="none"))
            ax.text(*here.front, str(k), ha="center", va="center", fontsize=7, color="black", weight="bold")
        ax.set_xlim(x0 - 0.5, x1 + 0.5)
        ax.set_ylim(y0 - 0.5, y1 + 0.5)
        ax.set_aspect("equal")
        ax.set_title(f"step {step}", fontsize=9)
    legend = "   ".join(f"{k}: {vid} (L = {strategy.of(vid).n_steps})" for k, vid in enumerate(ids))
    fig.suptitle(f"{scenario.name}, strategy from {strategy.source}: {legend}\n"
                 f"front bright, back dark, goals as circles", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
