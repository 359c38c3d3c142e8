"""Checks of a solved reference between its collocation nodes: the exact body distances to the obstacles and
to the earlier references, sampled every `check_dt`, and the check points added where they dip too low.

Between nodes OBCA is not enforced, so the nodes ask for d_min + `obca_margin`, and after each solve the
reference is sampled and the exact body-obstacle distance computed. Where it still falls below d_min, OBCA
constraints are added at the check times of that element (the state there is a linear combination of the
element's node values) and the problem is solved again.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from rlcr.core.geometry import body_corners, polygon_distances
from rlcr.core.trajectory import Reference
from rlcr.planning.reference_config import ReferenceConfig
from rlcr.planning.reference_problem import Earlier, Layout
from rlcr.scenario import Scenario, VehicleSpec


@dataclass(frozen=True)
class Clearance:
    """Smallest exact body-obstacle distance of a reference over sampled times."""

    distance: float
    time: float
    obstacle: str





def obstacle_clearance(reference: Reference, scenario: Scenario, dt: float) -> Clearance:
    """The smallest exact distance between the body along the reference (sampled every dt) and any
    obstacle."""
    times = check_times(reference, dt)
    corners = body_corners(reference.sample(times), scenario.vehicle)
    return _closest(times, corners, ((o.name, o.polytope.vertices) for o in scenario.lot.obstacles))


def vehicle_clearance(reference: Reference, others: tuple[Earlier, ...], spec: VehicleSpec,
                      dt: float) -> Clearance:
    """The smallest exact distance between the body along the reference and the earlier references' bodies
    at the same times (sampled every dt), until the later of the two ends (a reference that has ended holds
    its end pose)."""
    pairs = (pair_clearance(reference, other.reference, spec, dt) for other in others)
    return min(pairs, key=lambda c: c.distance, default=Clearance(math.inf, 0.0, ""))


def pair_clearance(reference: Reference, other: Reference, spec: VehicleSpec, dt: float) -> Clearance:
    """The smallest exact distance between the bodies along two references at the same times (sampled every
    dt) until the later of their ends, named after the other's vehicle."""
    times = _times_until(max(reference.duration, other.duration), dt)
    corners, theirs = body_corners(reference.sample(times), spec), body_corners(other.sample(times), spec)
    return _closest(times, corners, [(f"vehicle {other.vehicle_id}", theirs)])


def _closest(times: np.ndarray, corners: np.ndarray, hazards: Iterable[tuple[str, np.ndarray]]) -> Clearance:
    """The smallest distance from the bodies `corners` (T, 4, 2) at `times` to named hazards: one polygon's
    vertices, or one per time."""
    best = Clearance(math.inf, 0.0, "")
    for name, vertices in hazards:
        distances = polygon_distances(corners, vertices)
        k = int(np.argmin(distances))
        if distances[k] < best.distance:
            best = Clearance(float(distances[k]), float(times[k]), name)
    return best


def vehicle_dips(layout: Layout, reference: Reference,
                 config: ReferenceConfig) -> dict[str, list[tuple[int, float]]]:
    """Where the body comes closer than the nodes' d_min + vehicle_margin to an earlier reference between
    nodes: vehicle id -> (element, local time) check points. The first time an element dips, all its check
    times (one point only moves the dip), its dip times after that."""
    breaks = reference.states.breaks
    times = check_times(reference, config.check_dt)
    start = config.vehicle_margin if config.start_vehicle_margin is None else config.start_vehicle_margin
    margin = np.where(times < breaks[1], start, config.vehicle_margin)
    below = layout.d_min + margin - config.check_tolerance / 2
    corners = body_corners(reference.sample(times), layout.spec)
    out: dict[str, list[tuple[int, float]]] = {}
    for other in layout.others:
        distances = polygon_distances(corners, body_corners(other.reference.sample(times), layout.spec))
        checked = {e for e, _ in other.checks}
        points: set[tuple[int, float]] = set()
        for e, s in _dips(times, distances, breaks, below):
            candidates = _element_check_times(e, times, breaks) if e not in checked else [s]
            points.update((e, t) for t in candidates if 1e-9 < t < 1 - 1e-9)
            checked.add(e)
        if points:
            out[other.vehicle_id] = sorted(points)
    return out


def hold_dips(layout: Layout, reference: Reference, config: ReferenceConfig) -> dict[str, list[float]]:
    """Where an earlier reference that goes on after this one ends comes closer than d_min + vehicle_margin
    to the held end pose: vehicle id -> times (local minima of the distance sampled every `check_dt`) not yet
    among its hold times."""
    end = reference.duration
    pose = body_corners(reference.sample([end]), layout.spec)
    below = layout.d_min + config.vehicle_margin - config.check_tolerance / 2
    out: dict[str, list[float]] = {}
    for other in layout.others:
        if other.reference.duration <= end:
            continue
        times = _times_until(other.reference.duration, config.check_dt)
        times = times[times > end]
        distances = polygon_distances(body_corners(other.reference.sample(times), layout.spec), pose[0])
        padded = np.concatenate([[np.inf], distances, [np.inf]])
        low = (distances < below) & (distances <= padded[:-2]) & (distances <= padded[2:])
        new = [float(t) for t in times[low] if float(t) not in other.holds]
        if new:
            out[other.vehicle_id] = new
    return out


def check_times(reference: Reference, dt: float) -> np.ndarray:
    return _times_until(reference.duration, dt)


def _times_until(end: float, dt: float) -> np.ndarray:
    return np.append(np.arange(0.0, end, dt), end)


def _dips(times: np.ndarray, distances: np.ndarray, breaks: np.ndarray,
          below: float | np.ndarray) -> list[tuple[int, float]]:
    """Local minima below `below` of distances sampled at `times`, as (element, local time in [0, 1])."""
    padded = np.concatenate([[np.inf], distances, [np.inf]])
    out = []
    for k in np.nonzero((distances < below) & (distances <= padded[:-2]) & (distances <= padded[2:]))[0]:
        e = int(np.clip(np.searchsorted(breaks, times[k], side="right") - 1, 0, len(breaks) - 2))
        out.append((e, float((times[k] - breaks[e]) / (breaks[e + 1] - breaks[e]))))
    return out


def _element_check_times(e: int, times: np.ndarray, breaks: np.ndarray) -> list[float]:
    """The local times of the check times strictly inside element e."""
    inside = times[(times > breaks[e]) & (times < breaks[e + 1])]
    return [float(s) for s in (inside - breaks[e]) / (breaks[e + 1] - breaks[e])]


def clearance_dips(layout: Layout, reference: Reference, dt: float,
                   below: float) -> dict[tuple[int, int], list[float]]:
    """Local minima below `below` of the sampled body-obstacle distance: (element, obstacle) -> local
    times."""
    breaks = reference.states.breaks
    times = check_times(reference, dt)
    corners = body_corners(reference.sample(times), layout.spec)
    dips: dict[tuple[int, int], list[float]] = {}
    for m, obstacle in enumerate(layout.obstacles):
        for e, s in _dips(times, polygon_distances(corners, obstacle.vertices), breaks, below):
            dips.setdefault((e, m), []).append(s)
    return dips


def refine_check_points(check_points: dict[int, list[tuple[float, int]]],
                        dips: dict[tuple[int, int], list[float]], reference: Reference, dt: float) -> None:
    """Add OBCA points for the dips: every check time inside the element the first time an (element,
    obstacle) pair dips (a single point only moves the dip), the dip times themselves after that."""
    breaks = reference.states.breaks
    times = check_times(reference, dt)
    for (e, m), local_times in dips.items():
        points = check_points.setdefault(e, [])
        if not any(mm == m for _, mm in points):
            local_times = _element_check_times(e, times, breaks)
        points.extend((s, m) for s in local_times if 1e-9 < s < 1.0 - 1e-9 and (s, m) not in points)

