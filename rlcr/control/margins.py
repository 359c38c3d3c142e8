"""Where problem (11) keeps its margins hard and where it relaxes them to what the guess achieves.

OBCA asks for d_min plus a margin at every node (rlcr.control.clearance), and the geofence's rows keep the
body's corners a margin inside the fence. A guess that already lacks a margin (another vehicle's new
prediction came closer than the one the guess was planned against, or a braking plan left the body inside a
margin) would make the problem infeasible at its first nodes, however the vehicle moves: it cannot get out
within a period. There the margin is relaxed, per node and solve, to what the guess achieves, never below
d_min (never beyond the fence itself): the problem stays feasible, yet the vehicle never gives up margin to
track its reference better.
"""

from __future__ import annotations

import numpy as np

from rlcr.control.dmpc_program import DmpcLayout, PairSet, fence_lack
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.mpc_problem import NodeBlocks, ObstacleSlots
from rlcr.core.geometry import Polytope, body_corners, polygon_distances
from rlcr.core.vehicle import VehicleSpec


def _leading(short: np.ndarray) -> int:
    """How many nodes from the first on are all `short` (a boolean per node)."""
    return len(short) if short.all() else int(np.argmin(short))


def margin_slack(path: np.ndarray, others: list[np.ndarray], extra: np.ndarray, pairs: PairSet,
                 nodes: NodeBlocks, layout: DmpcLayout, obstacles: ObstacleSlots, spec: VehicleSpec,
                 d_min: float, config: MpcConfig, recovering: bool = False) -> np.ndarray:
    """Upper bounds of the full program's variables (flat), each node's margin slack set from the guess
    `path` (N, 5) for the `pairs` (the others' slacks stay 0).

    Against another vehicle (predictions `others`, (N + 1, 5) each) the margin includes `extra` (others, N):
    an old prediction's inflation and the pass margin, relaxed like the rest. Against a static obstacle only
    a leading run of nodes that lack the margin is relaxed. `recovering` from a failed solve, the nodes
    within RecoveryConfig.margin_slack of a margin may come that far inside it.
    """
    give = config.recovery.margin_slack if recovering else 0.0
    ubx = nodes.blocks(nodes.ubx, "x").copy()
    bodies = body_corners(path, spec)  # (N, 4, 2)
    centres = bodies.mean(axis=1)
    radius = 0.5 * np.hypot(spec.length, spec.width)
    m_obs, m_veh = config.obstacle_margin(spec), config.vehicle_margin(spec)
    # (column, margin, hazard, reach); a hazard is one polygon, or one per node
    columns: list[tuple[int, float, np.ndarray | None, float]] = []
    for s in pairs.obstacles:
        i = obstacles.slots[s]
        hazard = None if i is None else obstacles.vertices[i]
        reach = 0.0 if i is None else float(np.linalg.norm(hazard - hazard.mean(0), axis=1).max())
        columns.append((layout.obstacles[s].sigma, m_obs, hazard, reach))
    for j in pairs.vehicles:
        hazard = body_corners(others[j][1:], spec)
        columns.append((layout.vehicles[j].sigma, m_veh + extra[j], hazard, radius))
    ubx[:, [p.sigma for p in (*layout.obstacles, *layout.vehicles)]] = 0.0
    for column, margin, hazard, reach in columns:
        if hazard is None:
            continue
        margin = np.broadcast_to(margin, len(path))
        gap = np.linalg.norm(centres - hazard.mean(axis=-2), axis=1) - radius - reach
        # the others are too far apart to be inside the margin
        near = np.flatnonzero(gap <= d_min + margin + give)
        if len(near) == 0:
            continue
        hazards = hazard if hazard.ndim == 2 else hazard[near]
        lack = d_min + margin[near] - polygon_distances(bodies[near], hazards)
        if recovering:
            relax = np.where(lack > -give, np.minimum(np.maximum(lack, give), margin[near]), 0.0)
        else:
            # a guess short by no more than the solver's tolerances keeps the hard margin: relaxing it by
            # that much every period would let the distance creep down
            relax = np.where(lack > config.relax_threshold, np.minimum(lack, margin[near]), 0.0)
        if hazard.ndim == 2:
            # a static obstacle: only the leading nodes the vehicle needs to get out of a margin it is
            # already in. A guess whose tail alone runs short (the extrapolated last node) is for the
            # solver to fix; relaxed there, plans settle at d_min and dip below it between nodes.
            short = np.zeros(len(path), dtype=bool)
            short[near[relax > 0]] = True
            relax = np.where(near < _leading(short), relax, 0.0)
        ubx[near, column] = relax
    return ubx.ravel()


def fence_bounds(path: np.ndarray, fence: Polytope | None, spec: VehicleSpec, margin: float,
                 threshold: float) -> np.ndarray | None:
    """Upper bounds (N, 4 x the fence's rows) of the geofence rows at the nodes of a guess `path` (N, >=3):
    each side less `margin`, as the program asks, but in a leading run of nodes where the guess's corners lack
    that margin by more than `threshold` what the guess achieves there, never beyond the fence itself (as
    against a static obstacle). None without a fence."""
    if fence is None:
        return None
    bound = np.tile(fence.normalized().b - margin, 4)  # corner by corner, as fence_lack's columns
    lack = fence_lack(path, fence, spec, margin)
    relief = np.where(lack > threshold, np.minimum(lack, margin), 0.0)
    relief[_leading((lack > threshold).any(axis=1)):] = 0.0
    return bound + relief


def fenced_ubg(nodes: NodeBlocks, fence_rows: slice | None, bounds: np.ndarray | None) -> np.ndarray:
    """The constraints' upper bounds of a program (node blocks `nodes`, its fence rows `fence_rows` in each
    block, None if it has none) with the fence rows' bounds `bounds` (N, rows; fence_bounds)."""
    if fence_rows is None or bounds is None:
        return nodes.ubg
    ubg = nodes.blocks(nodes.ubg, "g").copy()
    ubg[:, fence_rows] = bounds
    return ubg.ravel()
