"""What a scenario may hold: the limits checked before any grid is built or anything solved, the rule for
vehicle ids and scenario names, and the error that lists every problem."""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Sequence
from typing import Any

from rlcr.core.config import ConfigError, show

# Placement headings are multiples of pi/4; a start pose may deviate from its cells' heading by less than
# this.
HEADING_TOLERANCE = math.pi / 8

# ---- limits of a scenario, checked before any grid is built or anything is solved

VEHICLE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}")
"""A vehicle id: 1-32 ASCII letters, digits, '-' and '_', starting with a letter or digit. Ids become file
names, CSV cells, JSON keys, MJCF names (`v0/steer`) and command-line arguments (`--silent v1@3`): this is
safe in all of them."""
SCENARIO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""A scenario name: 1-64 ASCII letters, digits, '-', '_' and '.', starting with a letter or digit. Names
become folder and file names (a suite's results/NAME.json and runs/NAME/): no separators, spaces or leading
dots."""
MAX_MAGNITUDE = 1e6
"""Largest magnitude of a number in a scenario (metres, degrees, seconds; the entries of a polytope's A and
b): larger ones are typing errors, and their squares overflow in the geometry."""
MAX_OBSTACLE_NAME = 64
"""Longest obstacle name; obstacle names are free text (printable, no '/', which MJCF names use for parts)."""
MAX_VEHICLES = 8
"""Most vehicles in a scenario: twice the paper's four, and the eight colours the grid pictures tell vehicles
apart by. The joint search, the shielded roll-out and the closed loop's pairs grow steeply with the count."""
MAX_OBSTACLES = 64
"""Most obstacles in a lot: each is a set of OBCA constraints in the reference and a body in the MJCF."""
MAX_POLYTOPE_ROWS = 32
"""Most half-planes of a geofence or obstacle polytope: vertex enumeration is quadratic in the rows."""
MIN_ROW_NORM = 1e-3
"""Shortest row of a polytope's A: vertex enumeration takes rows whose 2 x 2 determinant is below 1e-12 for
parallel, so rows this long keep that to angles below 1e-6 rad (scale A and b together to meet it)."""
MAX_GRID_SIDE = 64
"""Most cells along either side of the grid."""
MAX_GRID_CELLS = 4096
"""Most cells in the grid (64 x 64): the wall map, the observations and the pictures are arrays of them."""
MAX_FREE_CELLS = 100
"""Most free cells of a grid (the paper's lot has 36): the exact joint search tabulates every pair of
placements on free cells, for 100 cells some 700 placements, half a million pairs, 1 GB and ten seconds."""
MAX_CELL_INDEX = 10**6
"""Largest grid coordinate a scenario file may name; larger ones are typing errors (and not numbers a float
position can be computed from)."""
MAX_RANDOM_SEED = 10**18 - 1
"""Largest seed of a random scenario: its name random-Nv-seedS carries at most 18 digits."""
MAX_REPORTED_PROBLEMS = 20
"""Problems a ScenarioError's one-line message lists; `problems` holds them all."""


class ScenarioError(ConfigError):
    """A scenario that cannot be used; `problems` lists every problem found, each naming its vehicle and
    field."""

    def __init__(self, problems: Sequence[str] | str, source: str | None = None):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        prefix = f"{source}: " if source else ""
        shown = self.problems[:MAX_REPORTED_PROBLEMS]
        more = len(self.problems) - len(shown)
        super().__init__(prefix + "; ".join(shown) + (f"; and {more} more problems" if more else ""))


def real_number(value: Any) -> float | None:
    """`value` as a float when it is a finite real number and not a bool, else None (also for integers too
    large for a float, which float() would raise OverflowError for)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    try:
        x = float(value)
    except (OverflowError, ValueError, TypeError):
        return None
    return x if math.isfinite(x) else None


def vehicle_id_problem(vid: Any, index: int) -> str | None:
    """The problem with vehicle `index`'s id, or None if it follows VEHICLE_ID."""
    if isinstance(vid, str) and VEHICLE_ID.fullmatch(vid):
        return None
    return (f"vehicles[{index}]: id {show(vid)} must be 1-32 ASCII letters, digits, '-' or '_', starting "
            "with a letter or digit")


def scenario_name_problem(name: Any, what: str = "scenario name") -> str | None:
    """The problem with a scenario name (or one made from a file's name), or None if it is a SCENARIO_NAME."""
    if isinstance(name, str) and SCENARIO_NAME.fullmatch(name):
        return None
    return (f"{what} {show(name)} must be 1-64 ASCII letters, digits, '-', '_' or '.', starting with a "
            "letter or digit")
