"""Figures in the paper's style, drawn with matplotlib (Agg backend, files only).

- `plot_strategy_steps` (Fig. 5): the steps of a strategy on the grid map, one panel per joint step: walls
  blue on black, each vehicle's front (bright) and back (dark) cells in its colour, goals as circles.
- `plot_references` (Fig. 6): the strategy-guided sets (rear-axle squares solid, front-axle squares dashed)
  and the reference trajectories, with the bodies at the strategy step times l Ts.
- `plot_snapshots` (Fig. 7): the closed loop at a few times: bodies, heading arrows, the paths driven so far.
- `plot_profiles` (Fig. 8): speed, steering angle, acceleration and steering rate over time, limits dashed.
- `plot_tracking` (Fig. 9a): references (wide, light) against the driven rear-axle paths (thin, dashed).
- `plot_solve_times` (Fig. 9b): MPC solve times per vehicle as box plots, the control period marked.
- `write_run_figures`: all six from a run folder into its `figures/` (file names in `FIGURE_FILES`).

The metric figures draw the lot with one helper, `draw_lot`: the geofence, the obstacles as blue rectangles
and the parked cars inside them hatched (as in the paper's Fig. 1); vehicle bodies come from `geometry.py`.
Vehicle k is drawn in `vehicle_colour(k)`: the paper's orange, cyan, grey, magenta, then the grid's further
colours (on the grid's black background Fig. 5 shows the third vehicle white instead of grey).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot is imported: files only, no display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon, Rectangle

from rlcr.control.output import HELD
from rlcr.core.geometry import body_corners, front_axle
from rlcr.core.trajectory import Reference, Trajectories, interpolate_states
from rlcr.core.userfiles import RunFileError, read_user_toml
from rlcr.grid.render import FREE_COLOUR, VEHICLE_COLOURS, WALL_COLOUR
from rlcr.run.files import SolveEntry, load_references, load_run_scenario, load_solves, load_trajectories
from rlcr.scenario import Scenario, VehicleSpec
from rlcr.sim.mjcf import MjcfError, parked_car_slots, polytope_rectangle
from rlcr.strategy.core import Strategy, StrategyError
from rlcr.strategy.sets import strategy_sets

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
                ax.add_patch(Rectangle((cell[0] - 0.5 + CAR_INSET, cell[1] - 0.5 + CAR_INSET),
                                       1 - 2 * CAR_INSET, 1 - 2 * CAR_INSET, facecolor=colour,
                                       edgecolor="none"))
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


# ---------------------------------------------------------------- the metric figures: shared drawing

# The paper's vehicle colours (its LaTeX colours v0..v3), then the grid palette's further front colours.
PAPER_COLOURS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.5, 0.0),  # orange
    (0.0, 1.0, 0.83),  # cyan
    (0.25, 0.25, 0.25),  # grey
    (1.0, 0.0, 0.58),  # magenta
    *(_rgb(front) for front, _ in VEHICLE_COLOURS[4:]),
)
OBSTACLE_EDGE = (0.0, 0.0, 1.0)  # the paper's blue rectangles
OBSTACLE_FACE = (0.88, 0.91, 1.0)
PARKED_CAR_EDGE = (0.45, 0.5, 0.62)
LOT_FACE = (0.965, 0.965, 0.965)  # the drivable region, against white outside
CELL_LINE = (0.86, 0.86, 0.86)
LIMIT_COLOUR = (0.35, 0.35, 0.35)
DPI = 160
STYLE = {"font.size": 8, "axes.titlesize": 9, "axes.labelsize": 8, "legend.fontsize": 8,
         "xtick.labelsize": 7, "ytick.labelsize": 7, "axes.linewidth": 0.6, "savefig.bbox": "tight",
         "savefig.pad_inches": 0.05}


def vehicle_colour(index: int) -> tuple[float, float, float]:
    """Colour of the scenario's vehicle number `index` (cycled beyond the palette)."""
    return PAPER_COLOURS[index % len(PAPER_COLOURS)]


def _darker(colour: tuple[float, float, float], factor: float = 0.7) -> tuple[float, float, float]:
    return tuple(c * factor for c in colour)


def _centre_to_rear_axle(pose: tuple[float, float, float], spec: VehicleSpec) -> np.ndarray:
    """Rear-axle pose of a car whose body centre is at pose (x, y, yaw)."""
    x, y, yaw = pose
    ahead = spec.length / 2 - spec.rear_overhang  # body centre lies this far ahead of the rear axle
    return np.array([x - ahead * math.cos(yaw), y - ahead * math.sin(yaw), yaw])


def draw_lot(ax: Axes, scenario: Scenario, cells: bool = False) -> None:
    """The lot in metres on `ax`: the geofence, optionally the grid's cells, the obstacles as blue rectangles
    with the parked cars inside them hatched; equal aspect, limits at the geofence."""
    lot, spec = scenario.lot, scenario.vehicle
    fence = lot.geofence.vertices
    # the axes end at the geofence's bounding box; its outline is drawn unclipped so that it is not halved
    # there
    ax.add_patch(Polygon(fence, closed=True, facecolor=LOT_FACE, edgecolor="black", linewidth=1.2, zorder=0,
                         clip_on=False))
    (x0, y0), (x1, y1) = fence.min(axis=0), fence.max(axis=0)
    if cells:
        grid = lot.grid
        xs = grid.origin[0] + grid.cell_size * np.arange(grid.shape[0] + 1)
        ys = grid.origin[1] + grid.cell_size * np.arange(grid.shape[1] + 1)
        ax.vlines(xs[(xs > x0) & (xs < x1)], y0, y1, colors=[CELL_LINE], linewidths=0.4, zorder=0.5)
        ax.hlines(ys[(ys > y0) & (ys < y1)], x0, x1, colors=[CELL_LINE], linewidths=0.4, zorder=0.5)
    for obstacle in lot.obstacles:
        ax.add_patch(Polygon(obstacle.polytope.vertices, closed=True, facecolor=OBSTACLE_FACE,
                             edgecolor=OBSTACLE_EDGE, linewidth=1.0, zorder=1))
        try:
            rect = polytope_rectangle(obstacle.polytope, obstacle.name)
        except MjcfError:  # not a rectangle, so not a row of parking spots: the polygon alone is the picture
            continue
        for slot in parked_car_slots(rect, spec, lot.grid.cell_size):
            ax.add_patch(Polygon(body_corners(_centre_to_rear_axle(slot, spec), spec), closed=True,
                                 fill=False, hatch="//////", edgecolor=PARKED_CAR_EDGE, linewidth=0.5,
                                 zorder=1.1))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_body(ax: Axes, pose: np.ndarray, spec: VehicleSpec, colour: tuple[float, float, float],
              fill_alpha: float = 0.45, linewidth: float = 1.0, arrow: bool = True,
              zorder: float = 3) -> None:
    """A vehicle body at rear-axle pose (x, y, psi, ...), with an arrow from the rear to the front axle."""
    pose = np.asarray(pose, dtype=float)
    ax.add_patch(Polygon(body_corners(pose[:3], spec), closed=True, facecolor=(*colour, fill_alpha),
                         edgecolor=colour, linewidth=linewidth, zorder=zorder))
    if arrow:
        ax.annotate("", xy=front_axle(pose[:3], spec.wheelbase), xytext=pose[:2], zorder=zorder + 0.1,
                    arrowprops={"arrowstyle": "-|>", "color": _darker(colour, 0.6), "linewidth": 0.9,
                                "mutation_scale": 7, "shrinkA": 0, "shrinkB": 0})


def draw_targets(ax: Axes, scenario: Scenario) -> None:
    """Each vehicle's target set for the rear axle, a dashed box in its colour."""
    for k, task in enumerate(scenario.vehicles):
        (xa, xb), (ya, yb) = task.target.x_range, task.target.y_range
        ax.add_patch(Rectangle((xa, ya), xb - xa, yb - ya, fill=False, edgecolor=vehicle_colour(k),
                               linestyle=(0, (3, 2)), linewidth=1.0, zorder=2))


def _vehicle_handles(scenario: Scenario) -> list[Patch]:
    return [Patch(facecolor=(*vehicle_colour(k), 0.45), edgecolor=vehicle_colour(k), label=f"{k}: {vid}")
            for k, vid in enumerate(scenario.vehicle_ids)]


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _map_size(scenario: Scenario, width: float) -> tuple[float, float]:
    """Figure size (inches) of `width` for one map of the lot with its title and legend."""
    vertices = scenario.lot.geofence.vertices
    (x0, y0), (x1, y1) = vertices.min(axis=0), vertices.max(axis=0)
    return width, width * (y1 - y0) / (x1 - x0) + 0.9


def _vehicle_order(scenario: Scenario, ids: Sequence[str], what: str) -> list[int]:
    """Rows of `ids` in the scenario's vehicle order; an error unless they are the scenario's vehicles."""
    if sorted(ids) != sorted(scenario.vehicle_ids):
        raise ValueError(f"{what} are for vehicles {list(ids)}, the scenario {scenario.name!r} has "
                         f"{list(scenario.vehicle_ids)}")
    return [list(ids).index(vid) for vid in scenario.vehicle_ids]


def _check_references(scenario: Scenario, references: Mapping[str, Reference]) -> None:
    _vehicle_order(scenario, tuple(references), "the references")


def _reference_path(reference: Reference, dt: float = 0.05) -> np.ndarray:
    """The reference's states every `dt` s over its duration, (M, 5)."""
    return reference.sample(np.linspace(0.0, reference.duration,
                                        max(2, math.ceil(reference.duration / dt) + 1)))


# ---------------------------------------------------------------- Fig. 6


def plot_references(scenario: Scenario, strategy: Strategy, references: Mapping[str, Reference],
                    path: str | Path, shrink: float) -> Path:
    """Fig. 6: strategy-guided sets (cells shrunk by `shrink` m; rear axle solid, front axle dashed), the
    reference rear-axle paths, and the bodies at the strategy step times; returns the path."""
    strategy.check_against(scenario)
    _check_references(scenario, references)
    spec, grid = scenario.vehicle, scenario.lot.grid
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=_map_size(scenario, 7.2))
        draw_lot(ax, scenario, cells=True)
        for k, vid in enumerate(scenario.vehicle_ids):
            colour, ref = vehicle_colour(k), references[vid]
            sets = strategy_sets(strategy.of(vid), grid, shrink)
            for boxes, style in ((sets.back, "solid"), (sets.front, (0, (2.5, 1.5)))):
                for (xa, xb), (ya, yb) in boxes:
                    ax.add_patch(Rectangle((xa, ya), xb - xa, yb - ya, fill=False,
                                           edgecolor=_darker(colour, 0.9), linestyle=style, linewidth=1.1,
                                           zorder=3.5))
            for pose in ref.sample(ref.step_times):
                draw_body(ax, pose, spec, colour, fill_alpha=0.12, linewidth=0.6, zorder=3)
            xy = _reference_path(ref)[:, :2]
            ax.plot(xy[:, 0], xy[:, 1], color=_darker(colour, 0.85), linewidth=1.4, zorder=4)
        step_times = sorted({round(float(t), 6) for r in references.values() for t in np.diff(r.step_times)})
        ts = (f"Ts = {step_times[0]:g} s" if len(step_times) == 1
              else f"Ts from {step_times[0]:g} to {step_times[-1]:g} s")
        ax.set_title(f"{scenario.name}: strategy-guided sets (cells shrunk by {shrink:g} m) and reference "
                     f"trajectories (rear axle),\nbodies at the strategy step times t = l Ts, {ts}; strategy "
                     f"from {strategy.source}")
        handles = [*_vehicle_handles(scenario),
                   Line2D([], [], color="black", linewidth=1.4, label="reference"),
                   Patch(facecolor="none", edgecolor="black", linewidth=0.8, label="rear-axle set"),
                   Patch(facecolor="none", edgecolor="black", linewidth=0.8, linestyle=(0, (2.5, 1.5)),
                         label="front-axle set")]
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=len(handles),
                  frameon=False, handlelength=1.6, columnspacing=1.2)
        return _save(fig, path)


# ---------------------------------------------------------------- Fig. 7


def snapshot_times(trajectories: Trajectories, count: int = 6) -> np.ndarray:
    """`count` evenly spaced times from the start to the end of the run, rounded to the control period."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    t0, t1 = float(trajectories.t[0]), float(trajectories.t[-1])
    times = np.round(np.linspace(t0, t1, count) / trajectories.control_period) * trajectories.control_period
    return np.clip(times, t0, t1)


def plot_snapshots(scenario: Scenario, trajectories: Trajectories, path: str | Path,
                   times: Sequence[float] | None = None, columns: int = 3) -> Path:
    """Fig. 7: the vehicles at `times` (default `snapshot_times`), one panel each: bodies with heading arrows,
    the rear-axle paths driven so far, target sets dashed; returns the path."""
    rows_of = _vehicle_order(scenario, trajectories.vehicles, "the trajectories")
    times = snapshot_times(trajectories) if times is None else np.asarray(times, dtype=float)
    t = np.asarray(trajectories.t, dtype=float)
    if times.ndim != 1 or times.size == 0 or times.min() < t[0] - 1e-9 or times.max() > t[-1] + 1e-9:
        raise ValueError(f"snapshot times must lie in the run's [{t[0]:g}, {t[-1]:g}] s, got {list(times)}")
    states = np.asarray(trajectories.states, dtype=float)[rows_of]
    poses = interpolate_states(t, states, times)  # (V, n, 5)
    spec = scenario.vehicle
    columns = min(columns, len(times))
    rows = -(-len(times) // columns)
    width, height = _map_size(scenario, 3.3)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(rows, columns, figsize=(columns * width, rows * (height - 0.55) + 0.5),
                                 squeeze=False)
        for n, ax in enumerate(axes.flat):
            if n >= len(times):
                ax.set_axis_off()
                continue
            draw_lot(ax, scenario)
            draw_targets(ax, scenario)
            driven = t <= times[n] + 1e-9
            for k in range(len(scenario.vehicles)):
                colour = vehicle_colour(k)
                xy = np.vstack([states[k, driven, :2], poses[k, n, :2]])
                ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=1.0, alpha=0.8, zorder=2.5)
                draw_body(ax, poses[k, n], spec, colour, fill_alpha=0.55, linewidth=1.0, zorder=3)
            ax.set_title(f"t = {times[n]:.1f} s")
            if n % columns:  # inner panels: the outer ones carry the axis labels
                ax.set_ylabel("")
                ax.tick_params(labelleft=False)
            if n < len(times) - columns:
                ax.set_xlabel("")
                ax.tick_params(labelbottom=False)
        fig.suptitle(f"{scenario.name}: snapshots of the closed loop (arrows from rear to front axle, "
                     f"paths driven so far, target sets dashed)", fontsize=9)
        fig.legend(handles=_vehicle_handles(scenario), loc="lower center", ncol=len(scenario.vehicles),
                   frameon=False, bbox_to_anchor=(0.5, -0.01))
        fig.tight_layout(rect=(0, 0.04, 1, 0.97))
        return _save(fig, path)


# ---------------------------------------------------------------- Fig. 8


def plot_profiles(scenario: Scenario, trajectories: Trajectories, path: str | Path) -> Path:
    """Fig. 8: speed, steering angle, acceleration and steering rate of every vehicle over time, the limits of
    `scenario.vehicle` dashed (inputs are held over each control period and drawn as steps); returns the
    path."""
    rows_of = _vehicle_order(scenario, trajectories.vehicles, "the trajectories")
    spec = scenario.vehicle
    t = np.asarray(trajectories.t, dtype=float)
    states = np.asarray(trajectories.states, dtype=float)[rows_of]
    inputs = np.asarray(trajectories.inputs, dtype=float)[rows_of]
    panels = (
        ("speed v [m/s]", states[..., 3], (spec.v_min, spec.v_max), "default"),
        ("steering angle δ [rad]", states[..., 4], (-spec.delta_max, spec.delta_max), "default"),
        ("acceleration a [m/s²]", inputs[..., 0], (-spec.a_max, spec.a_max), "steps-post"),
        ("steering rate ω [rad/s]", inputs[..., 1], (-spec.omega_max, spec.omega_max), "steps-post"),
    )
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(len(panels), 1, figsize=(6.4, 6.6), sharex=True)
        for ax, (label, values, (lo, hi), drawstyle) in zip(axes, panels):
            for k in range(len(scenario.vehicles)):
                ax.plot(t, values[k], color=vehicle_colour(k), linewidth=1.2, drawstyle=drawstyle)
            for limit in (lo, hi):
                ax.axhline(limit, color=LIMIT_COLOUR, linestyle=(0, (4, 3)), linewidth=0.8)
            ax.set_ylabel(label)
            span = hi - lo
            ax.set_ylim(lo - 0.12 * span, hi + 0.12 * span)
            ax.grid(True, color=(0.9, 0.9, 0.9), linewidth=0.5)
            ax.set_xlim(t[0], t[-1])
        axes[-1].set_xlabel("time t [s]")
        handles = [Line2D([], [], color=vehicle_colour(k), linewidth=1.4, label=f"{k}: {vid}")
                   for k, vid in enumerate(scenario.vehicle_ids)]
        handles.append(Line2D([], [], color=LIMIT_COLOUR, linestyle=(0, (4, 3)), linewidth=0.8,
                              label="limits"))
        axes[0].set_title(f"{scenario.name}: state and input profiles of the closed loop")
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False,
                   bbox_to_anchor=(0.5, 0.0))
        fig.tight_layout(rect=(0, 0.035, 1, 1))
        return _save(fig, path)


# ---------------------------------------------------------------- Fig. 9


def tracking_errors(references: Mapping[str, Reference], trajectories: Trajectories) -> dict[str, np.ndarray]:
    """Per vehicle, the rear-axle distance (m) between the driven path and its reference at the same times
    (T,)."""
    t = np.asarray(trajectories.t, dtype=float)
    states = np.asarray(trajectories.states)
    return {vid: np.linalg.norm(states[k, :, :2] - references[vid].sample(t)[:, :2], axis=1)
            for k, vid in enumerate(trajectories.vehicles)}


def plot_tracking(scenario: Scenario, references: Mapping[str, Reference], trajectories: Trajectories,
                  path: str | Path) -> Path:
    """Fig. 9a: reference rear-axle paths (wide, light) against the driven ones (thin, dashed), with each
    vehicle's largest distance from its reference at equal times in the legend; returns the path."""
    _check_references(scenario, references)
    rows_of = _vehicle_order(scenario, trajectories.vehicles, "the trajectories")
    errors = tracking_errors(references, trajectories)
    states = np.asarray(trajectories.states, dtype=float)[rows_of]
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=_map_size(scenario, 5.6))
        draw_lot(ax, scenario)
        draw_targets(ax, scenario)
        handles = []
        for k, vid in enumerate(scenario.vehicle_ids):
            colour = vehicle_colour(k)
            ref = _reference_path(references[vid])
            ax.plot(ref[:, 0], ref[:, 1], color=colour, linewidth=3.2, alpha=0.45, solid_capstyle="round",
                    zorder=3)
            ax.plot(states[k, :, 0], states[k, :, 1], color=_darker(colour, 0.7), linewidth=0.9,
                    linestyle=(0, (4, 1.5)), zorder=4)
            ax.plot(*states[k, 0, :2], marker="o", markersize=3.5, color=_darker(colour, 0.7), zorder=5)
            handles.append(Patch(color=colour, label=f"{k}: {vid} (max {errors[vid].max():.2f} m)"))
        handles += [Line2D([], [], color="black", linewidth=3.2, alpha=0.45, label="reference"),
                    Line2D([], [], color="black", linewidth=0.9, linestyle=(0, (4, 1.5)),
                           label="driven (start dot)")]
        ax.set_title(f"{scenario.name}: references and driven rear-axle paths\n"
                     f"(in brackets: largest distance from the reference at equal times)")
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=min(len(handles), 3),
                  frameon=False, handlelength=2.0)
        return _save(fig, path)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def plot_solve_times(scenario: Scenario, entries: Sequence[SolveEntry], control_period: float,
                     path: str | Path) -> Path:
    """Fig. 9b: per vehicle and for all together, box plots of the MPC's wall time per control period that
    tried a solve (log scale), medians labelled, the control period dashed, the fraction below it in the
    title; returns the path."""
    by_vehicle = {vid: np.array([e.wall_time_s for e in entries if e.vehicle == vid and e.status != HELD])
                  for vid in scenario.vehicle_ids}
    strangers = sorted({e.vehicle for e in entries} - set(scenario.vehicle_ids))
    if strangers or any(v.size == 0 for v in by_vehicle.values()):
        raise ValueError(f"solve entries must cover exactly the scenario's vehicles "
                         f"{list(scenario.vehicle_ids)}; "
                         f"none for {[v for v, w in by_vehicle.items() if w.size == 0]}, unknown {strangers}")
    everything = np.concatenate(list(by_vehicle.values()))
    data = [*by_vehicle.values(), everything]
    colours = [vehicle_colour(k) for k in range(len(by_vehicle))] + [(0.55, 0.55, 0.55)]
    fallbacks = {vid: sum(e.fallback for e in entries if e.vehicle == vid) for vid in scenario.vehicle_ids}
    labels = [f"{vid}\n{_count(fallbacks[vid], 'fallback')}" for vid in by_vehicle]
    labels.append(f"all\n{_count(sum(fallbacks.values()), 'fallback')}")
    below = float(np.mean(everything < control_period))
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(max(3.2, 0.75 * len(data) + 1.4), 3.6))
        boxes = ax.boxplot(data, patch_artist=True, widths=0.6, whis=(1, 99), tick_labels=labels,
                           medianprops={"color": "black", "linewidth": 1.2},
                           flierprops={"marker": ".", "markersize": 3, "markeredgecolor": "none",
                                       "markerfacecolor": (0.3, 0.3, 0.3)})
        for box, colour in zip(boxes["boxes"], colours):
            box.set_facecolor((*colour, 0.5))
            box.set_edgecolor(colour)
            box.set_linewidth(1.3)
        for n, values in enumerate(data, start=1):
            median = float(np.median(values))
            ax.annotate(f"{1e3 * median:.0f} ms", (n + 0.33, median), fontsize=6.5, va="center", ha="left")
        ax.axhline(control_period, color="black", linestyle=(0, (4, 3)), linewidth=0.9)
        ax.annotate(f"control period {control_period:g} s", (0.55, control_period), xytext=(0, 3),
                    textcoords="offset points", fontsize=7, va="bottom")
        ax.set_yscale("log")
        ax.set_ylim(0.7 * everything.min(), 1.8 * max(everything.max(), control_period))  # room for the label
        ax.set_xlim(0.4, len(data) + 0.9)
        ax.set_ylabel("MPC wall time per control period [s]")
        ax.grid(True, axis="y", which="both", color=(0.92, 0.92, 0.92), linewidth=0.5)
        ax.set_title(f"MPC solve time: {100 * below:.1f} % below {control_period:g} s; "
                     f"median {1e3 * np.median(everything):.0f} ms, "
                     f"max {1e3 * everything.max():.0f} ms\n({everything.size} solves; whiskers 1st-99th "
                     f"percentile)", fontsize=8)
        return _save(fig, path)


# ---------------------------------------------------------------- a run folder

FIGURES_DIR = "figures"
FIGURE_FILES = {
    "fig5": "fig5_strategy.png",  # strategy steps on the grid
    "fig6": "fig6_references.png",  # strategy-guided sets and references
    "fig7": "fig7_snapshots.png",  # closed-loop snapshots
    "fig8": "fig8_profiles.png",  # state and input profiles with limits
    "fig9a": "fig9_tracking.png",  # references against driven paths
    "fig9b": "fig9_solve_times.png",  # MPC solve-time statistics
}
STRATEGY_FILE = "strategy.json"
CONFIG_FILE = "config.toml"


def run_set_shrink(run_dir: str | Path) -> float:
    """The strategy-set shrink the run's references used: `[reference] shrink` of the run's config.toml."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise RunFileError(f"{path}: no such file; it gives the strategy-set shrink of Fig. 6 "
                           f"(or pass shrink to write_run_figures)")
    try:
        shrink = read_user_toml(path, "run config")["reference"]["shrink"]
    except (KeyError, TypeError) as exc:
        raise RunFileError(f"{path}: cannot read [reference] shrink ({exc!r})") from None
    if not isinstance(shrink, int | float) or isinstance(shrink, bool) or not math.isfinite(shrink):
        raise RunFileError(f"{path}: [reference] shrink must be a finite number, got {shrink!r}")
    return float(shrink)


def write_run_figures(run_dir: str | Path, shrink: float | None = None,
                      snapshots: Sequence[float] | None = None) -> dict[str, Path]:
    """Draw every figure of a run folder into `run_dir/figures/` (names in FIGURE_FILES); returns their paths.

    Reads scenario.toml, strategy.json, references.npz, trajectories.npz and solves.csv. The strategy-set
    shrink of Fig. 6 is `shrink`, or else the run's config.toml's; `snapshots` are Fig. 7's times.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFileError(f"{run_dir}: not a run folder")
    scenario = load_run_scenario(run_dir)
    strategy_path = run_dir / STRATEGY_FILE
    if not strategy_path.exists():
        raise RunFileError(f"{strategy_path}: no such file")
    try:
        strategy = Strategy.load(strategy_path)
    except StrategyError as exc:
        raise RunFileError(str(exc)) from None
    references = load_references(run_dir)
    trajectories = load_trajectories(run_dir)
    entries = load_solves(run_dir)
    shrink = run_set_shrink(run_dir) if shrink is None else shrink
    out = run_dir / FIGURES_DIR
    out.mkdir(exist_ok=True)
    paths = {name: out / file for name, file in FIGURE_FILES.items()}
    plot_strategy_steps(scenario, strategy, paths["fig5"])
    plot_references(scenario, strategy, references, paths["fig6"], shrink)
    plot_snapshots(scenario, trajectories, paths["fig7"], snapshots)
    plot_profiles(scenario, trajectories, paths["fig8"])
    plot_tracking(scenario, references, trajectories, paths["fig9a"])
    plot_solve_times(scenario, entries, trajectories.control_period, paths["fig9b"])
    return paths
