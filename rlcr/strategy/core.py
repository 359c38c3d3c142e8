"""Strategies: per vehicle, its (front, back) cells at every grid step from start to goal; JSON round trip.

All vehicles' strategies share one clock: entry l of every vehicle is its placement after l joint grid steps,
so a vehicle that waits repeats its placement. A vehicle's strategy ends when it reaches its goal; its
length L (number of steps) is len(placements) - 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rlcr.core.errors import RlcrFailure
from rlcr.core.userfiles import InputFileError, read_user_text
from rlcr.scenario import MAX_CELL_INDEX, MAX_VEHICLES, Placement, Scenario, show, vehicle_id_problem

STRATEGY_FORMAT_VERSION = 1
STRATEGY_SOURCES = ("policy", "search")  # a greedy roll-out of the shared policy, or the exact joint search
MAX_STRATEGY_STEPS = 100_000
"""Most grid steps of one vehicle in a strategy file: a thousand times the longest roll-out the tools make."""


class StrategyError(ValueError, RlcrFailure):
    """A strategy that cannot be built, read or used; the message names the vehicles concerned."""


class StrategyFileError(StrategyError):
    """A strategy file that cannot be read as one: bad input, not a failure of the method."""

    exit_code = 2


@dataclass(frozen=True)
class VehicleStrategy:
    vehicle_id: str
    placements: tuple[Placement, ...]  # start, ..., goal: one entry per grid step

    @property
    def n_steps(self) -> int:
        return len(self.placements) - 1


@dataclass(frozen=True)
class Strategy:
    scenario: str
    source: str  # "policy" or "search"
    vehicles: tuple[VehicleStrategy, ...]

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(v.vehicle_id for v in self.vehicles)

    def of(self, vehicle_id: str) -> VehicleStrategy:
        for v in self.vehicles:
            if v.vehicle_id == vehicle_id:
                return v
        raise StrategyError(f"strategy has no vehicle {vehicle_id!r}; it has {list(self.vehicle_ids)}")

    @property
    def lengths(self) -> dict[str, int]:
        return {v.vehicle_id: v.n_steps for v in self.vehicles}

    @property
    def makespan(self) -> int:
        return max(v.n_steps for v in self.vehicles)

    @property
    def total_steps(self) -> int:
        return sum(v.n_steps for v in self.vehicles)

    def check_against(self, scenario: Scenario) -> None:
        """Raise StrategyError unless every vehicle starts on its grid start and ends on its grid goal."""
        problems = []
        if set(self.vehicle_ids) != set(scenario.vehicle_ids):
            problems.append(f"vehicles {sorted(self.vehicle_ids)} differ from the scenario's "
                            f"{sorted(scenario.vehicle_ids)}")
        else:
            for task in scenario.vehicles:
                v = self.of(task.id)
                if v.placements[0] != task.grid_start:
                    problems.append(f"vehicle {task.id!r} starts on {v.placements[0]}, not its grid_start")
                if v.placements[-1] != task.grid_goal:
                    problems.append(f"vehicle {task.id!r} ends on {v.placements[-1]}, not its grid_goal")
        if problems:
            raise StrategyError(f"strategy does not fit scenario {scenario.name!r}: " + "; ".join(problems))

    def to_json(self) -> dict:
        return {
            "format": STRATEGY_FORMAT_VERSION,
            "scenario": self.scenario,
            "source": self.source,
            "vehicles": {
                v.vehicle_id: {
                    "steps": v.n_steps,
                    "cells": [[list(p.front), list(p.back)] for p in v.placements],
                }
                for v in self.vehicles
            },
        }

    @classmethod
    def from_json(cls, data: Any) -> Strategy:
        """The strategy of a parsed strategy JSON document (`to_json`'s form), its shape checked throughout:
        StrategyFileError names the first entry that does not fit."""
        if not isinstance(data, dict):
            raise StrategyFileError("a strategy file holds a JSON object")
        version = data.get("format")
        if type(version) is not int or version != STRATEGY_FORMAT_VERSION:
            raise StrategyFileError(f"unsupported strategy format {show(version)} (expected "
                                    f"{STRATEGY_FORMAT_VERSION})")
        for key in ("scenario", "source"):
            if not isinstance(data.get(key), str):
                raise _malformed(f"{key!r} must be a string, got {show(data.get(key))}")
        entries = data.get("vehicles")
        if not isinstance(entries, dict) or not 1 <= len(entries) <= MAX_VEHICLES:
            raise _malformed(f"'vehicles' must map 1-{MAX_VEHICLES} vehicle ids to their cells, got "
                             f"{show(entries)}")
        vehicles = []
        for k, (vid, entry) in enumerate(entries.items()):
            problem = vehicle_id_problem(vid, k)
            if problem:
                raise _malformed(problem)
            cells = entry.get("cells") if isinstance(entry, dict) else None
            if not isinstance(cells, list):
                raise _malformed(f"vehicle {vid!r} needs 'cells', a list of [front, back] placements")
            if not cells:
                raise _malformed(f"vehicle {vid!r} has no cells")
            if len(cells) > MAX_STRATEGY_STEPS + 1:
                raise _malformed(f"vehicle {vid!r} has {len(cells) - 1} steps, more than the "
                                 f"{MAX_STRATEGY_STEPS} a strategy may have")
            placements = tuple(_placement(vid, t, c) for t, c in enumerate(cells))
            steps = entry.get("steps", len(cells) - 1)
            if type(steps) is not int or steps != len(cells) - 1:
                raise _malformed(f"vehicle {vid!r} has {len(cells)} placements, so 'steps' is "
                                 f"{len(cells) - 1}, not {show(steps)}")
            vehicles.append(VehicleStrategy(vid, placements))
        return cls(scenario=data["scenario"], source=data["source"], vehicles=tuple(vehicles))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Strategy:
        """A strategy JSON file, read within `rlcr.core.userfiles`' limits; StrategyFileError if it is not
        one."""
        try:
            text = read_user_text(path, "strategy")
        except InputFileError as exc:
            raise StrategyFileError(f"{path}: cannot read ({exc.problem})") from None
        try:
            data = json.loads(text)
        except RecursionError:
            raise StrategyFileError(f"{path}: not a strategy file (JSON nested too deep)") from None
        except ValueError as exc:  # JSONDecodeError, or an integer of more digits than Python converts
            raise StrategyFileError(f"{path}: not valid JSON ({exc})") from None
        try:
            return cls.from_json(data)
        except StrategyFileError as exc:
            raise StrategyFileError(f"{path}: {exc}") from None


def _placement(vid: str, t: int, cell_pair: Any) -> Placement:
    """Entry t of a vehicle's cells in strategy JSON: [[front x, front y], [back x, back y]]."""
    cells = cell_pair if isinstance(cell_pair, list) and len(cell_pair) == 2 else None
    if cells is None or not all(isinstance(c, list) and len(c) == 2 and all(
            type(x) is int and abs(x) <= MAX_CELL_INDEX for x in c) for c in cells):
        raise _malformed(f"vehicle {vid!r} step {t} must be [[front x, front y], [back x, back y]] of whole "
                         f"numbers, got {show(cell_pair)}")
    return Placement(tuple(cells[0]), tuple(cells[1]))


def _malformed(problem: str) -> StrategyFileError:
    return StrategyFileError(f"malformed strategy JSON: {problem}")
