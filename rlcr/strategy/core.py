"""Strategies: per vehicle, its (front, back) cells at every grid step from start to goal; JSON round trip.

All vehicles' strategies share one clock: entry l of every vehicle is its placement after l joint grid steps,
so a vehicle that waits repeats its placement. A vehicle's strategy ends when it reaches its goal; its
length L (number of steps) is len(placements) - 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from rlcr.scenario import Placement, Scenario
from rlcr.errors import RlcrFailure

STRATEGY_FORMAT_VERSION = 1
STRATEGY_SOURCES = ("policy", "search")  # a greedy roll-out of the shared policy, or the exact joint search


class StrategyError(ValueError, RlcrFailure):
    """A strategy that cannot be built, read or used; the message names the vehicles concerned."""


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
            problems.append(f"vehicles {sorted(self.vehicle_ids)} differ from the scenario's {sorted(scenario.vehicle_ids)}")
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
    def from_json(cls, data: dict) -> Strategy:
        try:
            if data.get("format") != STRATEGY_FORMAT_VERSION:
                raise StrategyError(f"unsupported strategy format {data.get('format')!r} (expected {STRATEGY_FORMAT_VERSION})")
            vehicles = []
            for vid, entry in data["vehicles"].items():
                cells = entry["cells"]
                if not cells:
                    raise StrategyError(f"vehicle {vid!r} has no cells")
                placements = tuple(Placement(tuple(map(int, f)), tuple(map(int, b))) for f, b in cells)
                vehicles.append(VehicleStrategy(str(vid), placements))
            return cls(scenario=str(data["scenario"]), source=str(data["source"]), vehicles=tuple(vehicles))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            if isinstance(exc, StrategyError):
                raise
            raise StrategyError(f"malformed strategy JSON: {exc!r}") from None

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Strategy:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise StrategyError(f"{path}: not valid JSON ({exc})") from None
        except OSError as exc:
            raise StrategyError(f"{path}: cannot read ({exc.strerror})") from None
        if not isinstance(data, dict):
            raise StrategyError(f"{path}: a strategy file holds a JSON object")
        return cls.from_json(data)
