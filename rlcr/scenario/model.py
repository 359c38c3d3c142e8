"""The lot, the vehicles' tasks and the scenario, as frozen dataclasses.

The lot is defined once, metrically (geofence and obstacle polytopes). The discrete grid of the RL world is
derived from it: a cell is free when it lies inside the geofence and no obstacle reaches into its interior.
The metric map and the grid therefore cannot disagree."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache

import numpy as np

from rlcr.core.cells import Cell, GridLayout, Placement, angle_difference
from rlcr.core.geometry import Polytope
from rlcr.core.vehicle import VehicleSpec


@dataclass(frozen=True)
class Obstacle:
    name: str
    polytope: Polytope


@dataclass(frozen=True)
class Lot:
    """A parking lot: the drivable geofence, the static obstacles, and the grid laid over them."""

    geofence: Polytope
    obstacles: tuple[Obstacle, ...]
    grid: GridLayout = GridLayout()

    @cached_property
    def walls(self) -> np.ndarray:
        """Boolean array of shape grid.shape, indexed [x, y]: True where a cell is not drivable: a corner of
        it lies outside the geofence, or an obstacle's interior overlaps its interior (separating axes, as
        `rlcr.core.geometry.interiors_overlap`), for all cells at once."""
        nx, ny = self.grid.shape
        size = self.grid.cell_size
        xs = self.grid.origin[0] + size * np.arange(nx + 1)
        ys = self.grid.origin[1] + size * np.arange(ny + 1)
        lattice = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (nx + 1, ny + 1, 2) cell corners
        fence = self.geofence
        corner_in = np.all(lattice @ fence.A.T <= fence.b + 1e-9, axis=-1)
        inside = corner_in[:-1, :-1] & corner_in[1:, :-1] & corner_in[1:, 1:] & corner_in[:-1, 1:]
        blocked = np.zeros((nx, ny), dtype=bool)
        corners = np.stack([lattice[:-1, :-1], lattice[1:, :-1], lattice[1:, 1:], lattice[:-1, 1:]], axis=2)
        for o in self.obstacles:
            q = o.polytope.vertices
            # the cells' own axes (x and y) first: the cells overlapping the obstacle's bounding box remain
            rows = np.flatnonzero(np.maximum(q[:, 0].min() - xs[1:], xs[:-1] - q[:, 0].max()) < -1e-9)
            cols = np.flatnonzero(np.maximum(q[:, 1].min() - ys[1:], ys[:-1] - q[:, 1].max()) < -1e-9)
            if not (rows.size and cols.size):
                continue
            block = np.ix_(rows, cols)
            edges = np.roll(q, -1, axis=0) - q  # then the obstacle's edge normals
            normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            pp, qq = corners[block] @ normals.T, q @ normals.T  # (rows, cols, 4, e), (k, e)
            blocked[block] |= np.maximum(qq.min(0) - pp.max(2), pp.min(2) - qq.max(0)).max(-1) < -1e-9
        return ~inside | blocked

    @cached_property
    def free_cells(self) -> tuple[Cell, ...]:
        return tuple((int(i), int(j)) for i, j in zip(*np.nonzero(~self.walls)))

    def is_free(self, cell: Cell) -> bool:
        return self.grid.on_grid(cell) and not self.walls[cell]

    @cached_property
    def obstacle_polytopes(self) -> tuple[Polytope, ...]:
        return tuple(o.polytope for o in self.obstacles)


@lru_cache(maxsize=1)
def paper_lot() -> Lot:
    """The lot of the paper (section V): six rows of parked cars around a 7.5 m aisle (y in [13.75, 21.25]),
    2.5 m cells, geofence x in [2.5, 32.5], y in [7.5, 27.5]."""
    rows = [
        ("bottom row, spots 1-5", (2.85, 14.65), (7.5, 13.75)),
        ("bottom, spot 7", (17.85, 19.65), (7.5, 13.75)),
        ("bottom row, spots 9-12", (22.85, 32.15), (7.5, 13.75)),
        ("top row, spots 1-5", (2.85, 14.65), (21.25, 27.5)),
        ("top row, spots 7-8", (17.85, 22.15), (21.25, 27.5)),
        ("top row, spots 10-12", (25.35, 32.15), (21.25, 27.5)),
    ]
    return Lot(
        geofence=Polytope.box((2.5, 32.5), (7.5, 27.5)),
        obstacles=tuple(Obstacle(name, Polytope.box(x, y)) for name, x, y in rows),
        grid=GridLayout(cell_size=2.5, shape=(14, 14), origin=(0.0, 0.0)),
    )


# ---------------------------------------------------------------- vehicles and scenario


@dataclass(frozen=True)
class Pose:
    """Rear-axle pose; psi in radians."""

    x: float
    y: float
    psi: float

    def as_state(self) -> np.ndarray:
        """The full state (x, y, psi, v, delta) at rest."""
        return np.array([self.x, self.y, self.psi, 0.0, 0.0])


@dataclass(frozen=True)
class TargetSet:
    """Where a vehicle must end: rear axle in the box x_range x y_range, heading psi (radians)."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    psi: float

    def contains(self, state: np.ndarray, heading_tol: float = math.inf) -> bool:
        return (
            self.x_range[0] <= state[0] <= self.x_range[1]
            and self.y_range[0] <= state[1] <= self.y_range[1]
            and abs(angle_difference(float(state[2]), self.psi)) <= heading_tol
        )

    @property
    def center(self) -> np.ndarray:
        return np.array([sum(self.x_range) / 2, sum(self.y_range) / 2])


@dataclass(frozen=True)
class VehicleTask:
    """One vehicle of a scenario: where it starts and where it must go, metrically and on the grid."""

    id: str
    start: Pose
    target: TargetSet
    grid_start: Placement
    grid_goal: Placement


@dataclass(frozen=True)
class Scenario:
    name: str
    lot: Lot
    vehicles: tuple[VehicleTask, ...]
    vehicle: VehicleSpec = VehicleSpec()
    safety_distance: float = 0.05

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles)

    def task(self, vehicle_id: str) -> VehicleTask:
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(f"scenario {self.name!r} has no vehicle {vehicle_id!r}; it has "
                       f"{list(self.vehicle_ids)}")

    def subset(self, vehicle_ids: Iterable[str], name: str | None = None) -> Scenario:
        keep = list(vehicle_ids)
        return replace(self, name=name or self.name, vehicles=tuple(self.task(v) for v in keep))

    def summary(self) -> str:
        lines = [(f"scenario {self.name}: {len(self.vehicles)} vehicles, {len(self.lot.obstacles)} "
                  f"obstacles, {len(self.lot.free_cells)} free cells, d_min {self.safety_distance} m")]
        for v in self.vehicles:
            lines.append(
                f"  {v.id}: start ({v.start.x:g}, {v.start.y:g}, {math.degrees(v.start.psi):g} deg) "
                f"grid {v.grid_start.front}/{v.grid_start.back} -> target x {list(v.target.x_range)} "
                f"y {list(v.target.y_range)} {math.degrees(v.target.psi):g} deg, "
                f"grid {v.grid_goal.front}/{v.grid_goal.back}"
            )
        return "\n".join(lines)
