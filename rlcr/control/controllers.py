"""The controller interface: what drives a vehicle in the closed loop, and how a controller is found by name.

A *controller factory* is any callable `make(scenario, vehicle_id, reference)`: the `Scenario`, the id of the
vehicle it drives and that vehicle's reference trajectory (`rlcr.core.trajectory.Reference`, or None when the
run has no references). It returns a *controller*, an object with

- `step(state, inbox, step)`: `state` is the vehicle's measured state (5,) (x, y, psi, v, delta), `inbox`
  maps the other vehicles' ids to their latest `PredictionMessage` (rlcr.control.bus), `step` is the control
  period.
  It returns a `ControlOutput` (rlcr.control.output: the input, the planned inputs, the prediction to
  broadcast and a solve record; the last two may be None) or just the input, an array-like (a, omega). For a
  bare input the closed loop broadcasts the prediction of that input held over the horizon (the vehicle
  model), so that vehicles running the distributed MPC still avoid it;
- optionally `initial_message()`: the prediction broadcast before the first period (by default the reference
  sampled at the periods -1, 0, ..., N - 1, or the start state held when there is no reference);
- optionally `close()`, called once when the run ends.

A factory with a keyword parameter `context` (or `**kwargs`) is also given `context=ControllerContext(...)`:
the run's MPC settings (control period, horizon) and the vehicles' replanners.

*Joint controllers*: a factory whose attribute `joint` is true drives several vehicles with one controller.
It is called once, `make(scenario, vehicle_ids, references)`, with the tuple of the ids of every vehicle the
fleet gives it and a mapping of their references; its controller's `step(states, inboxes, step)` takes
mappings by vehicle id (states (5,) each, and inboxes) and returns a mapping vehicle id -> output (a
`ControlOutput` or an input), and its `initial_message()`, if any, a mapping vehicle id -> PredictionMessage.

A controller is named by

- a built-in (`BUILTIN_CONTROLLERS`: dmpc, tracking, replay, centralized), or the name of an entry point in
  the group `rlcr.controllers` (`ENTRY_POINT_GROUP`) of any installed package (the built-ins are registered
  there too, in rlcr's pyproject.toml);
- `module:attribute`, importable from the current folder or `PYTHONPATH` (`package.module:make`).

A fleet (`RunConfig.controller`, `rlcr run --controller`) is one name for every vehicle, or a per-vehicle
mapping `v0=mypkg:make,*=dmpc` (the entries separated by `,` or `;`; `*` for the vehicles not listed, dmpc
when it is left out). In `rlcr eval --controllers`, where commas separate the controllers compared, a
mapping's entries are separated by `;`.

What the closed loop does with a controller that misbehaves (faults, deadlines) is in rlcr.control.harness.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import os
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rlcr.control.bus import PredictionMessage
from rlcr.control.dmpc_program import DmpcSolvers
from rlcr.control.mpc_config import MpcConfig
from rlcr.core.config import ConfigError, show
from rlcr.planning.replan import Replanner
from rlcr.scenario import Scenario

ENTRY_POINT_GROUP = "rlcr.controllers"
"""The entry-point group in which installed packages register controller factories by name."""
DEFAULT_CONTROLLER = "dmpc"
"""The controller of a run that names none, and of the vehicles a fleet mapping leaves out: the paper's."""
BUILTIN_CONTROLLERS = {
    "dmpc": "rlcr.control.builtin:dmpc",
    "tracking": "rlcr.control.builtin:tracking",
    "replay": "rlcr.control.builtin:replay",
    "centralized": "rlcr.control.centralized:centralized",
}
"""rlcr's own controllers and their factories; registered as entry points in pyproject.toml, and found here
too when the package metadata is missing (rlcr run from a source tree that was never installed)."""
OTHERS = "*"
"""The key of a fleet mapping that stands for every vehicle not listed."""
_NAME = re.compile(r"[A-Za-z_][\w.-]*(:[A-Za-z_][\w.]*)?")


class ControllerError(ConfigError):
    """A controller that cannot be found, imported or assigned; one line, worded for the user."""


@runtime_checkable
class Controller(Protocol):
    """What drives one vehicle (see the module docstring); `initial_message` and `close` are optional."""

    def step(self, state: np.ndarray, inbox: Mapping[str, PredictionMessage], step: int) -> Any:
        """The output of period `step`: a ControlOutput or an input (a, omega)."""


class ControllerFactory(Protocol):
    """`make(scenario, vehicle_id, reference)`, or for a joint factory `make(scenario, vehicle_ids,
    references)` (see the module docstring)."""

    def __call__(self, scenario: Scenario, vehicle_id: Any, reference: Any, /) -> Any:
        """A controller for the vehicle (or, joint, the vehicles)."""


@dataclass(frozen=True, eq=False)
class ControllerContext:
    """The run's settings a factory may ask for with a keyword parameter `context`."""

    mpc: MpcConfig = field(default_factory=MpcConfig)
    """The run's MPC settings: the control period `tau` (s) and the horizon `horizon` (periods) every
    controller is stepped and broadcast with, and the distributed MPC's own weights and solver."""
    replanners: Mapping[str, Replanner] = field(default_factory=dict)
    """Per vehicle, what re-solves its reference when it is stuck (rlcr.planning.replan); may be empty."""
    name: str = DEFAULT_CONTROLLER
    """The name the factory was selected by."""
    dmpc_solvers: DmpcSolvers = field(default_factory=DmpcSolvers)
    """The distributed MPC's programs and solvers by size, shared by the run's vehicles in this process (they
    do not depend on the vehicle): each is built once."""


# ---------------------------------------------------------------- finding a factory by name


def find_factory(name: str) -> Callable[..., Any]:
    """The controller factory `name` names (see the module docstring); ControllerError, one line, when there
    is none or it cannot be imported."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ControllerError(f"controller {show(name)} is not a name: use a built-in "
                              f"({', '.join(BUILTIN_CONTROLLERS)}), an installed entry point or "
                              "module:attribute")
    if ":" in name:
        return _import(name, name)
    target = _entry_point(name)
    if target is None:
        installed = sorted(set(_entry_point_names()) - set(BUILTIN_CONTROLLERS))
        more = f", installed: {', '.join(installed)}" if installed else ""
        raise ControllerError(f"unknown controller {name!r}: not a built-in "
                              f"({', '.join(BUILTIN_CONTROLLERS)}) nor an entry point in "
                              f"{ENTRY_POINT_GROUP!r}{more}; a controller of your own is named "
                              "module:attribute")
    return _import(target, name)


def _entry_point_names() -> list[str]:
    try:
        return [ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)]
    except Exception:  # noqa: BLE001 - broken metadata of some installed package: no entry points
        return []


def _entry_point(name: str) -> str | None:
    """The `module:attribute` of entry point `name` (rlcr's own first), or the built-in table's."""
    try:
        values = [ep.value for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP, name=name)]
    except Exception:  # noqa: BLE001 - broken metadata of some installed package
        values = []
    builtin = BUILTIN_CONTROLLERS.get(name)
    if builtin is not None and (builtin in values or not values):  # rlcr's own, or its metadata is missing
        return builtin
    if len(set(values)) > 1:
        raise ControllerError(f"controller {name!r} is registered by several packages ({', '.join(values)}); "
                              "name the one you mean as module:attribute")
    return values[0] if values else None


def _import(target: str, name: str) -> Callable[..., Any]:
    module_name, _, attribute = target.partition(":")
    here = os.getcwd()
    if here not in sys.path:  # `rlcr` started as a script has its own folder on the path, not the current one
        sys.path.append(here)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and (module_name == exc.name or module_name.startswith(exc.name + ".")):
            raise ControllerError(f"controller {name!r}: no module named {exc.name!r} in the current folder "
                                  "or on PYTHONPATH") from None
        raise ControllerError(f"controller {name!r}: importing {module_name} failed: "
                              f"{_one_line(exc)}") from None
    except Exception as exc:  # noqa: BLE001 - any error in the user's module is reported in one line
        raise ControllerError(f"controller {name!r}: importing {module_name} failed: "
                              f"{_one_line(exc)}") from None
    factory: Any = module
    for part in attribute.split("."):
        if not hasattr(factory, part):
            raise ControllerError(f"controller {name!r}: {module_name} has no attribute {attribute!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise ControllerError(f"controller {name!r}: {target} is not callable (a factory "
                              "make(scenario, vehicle_id, reference) is)")
    return factory


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".strip()
    return " ".join(text.split())[:300]


def is_joint(factory: Callable[..., Any]) -> bool:
    """Whether the factory drives several vehicles with one controller (its attribute `joint`)."""
    return bool(getattr(factory, "joint", False))


def takes_context(factory: Callable[..., Any]) -> bool:
    """Whether the factory accepts the keyword argument `context`."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.kind is p.VAR_KEYWORD or (p.name == "context" and p.kind is not p.POSITIONAL_ONLY)
               for p in parameters)


def make_controller(factory: Callable[..., Any], scenario: Scenario, vehicles: Any, references: Any,
                    context: ControllerContext) -> Any:
    """The factory's controller for `vehicles` (an id, or for a joint factory a tuple of ids)."""
    if takes_context(factory):
        return factory(scenario, vehicles, references, context=context)
    return factory(scenario, vehicles, references)


# ---------------------------------------------------------------- fleets


def parse_fleet(text: str) -> dict[str, str]:
    """The fleet a controller setting names: {OTHERS: name} for one name, else {vehicle id: name, ...,
    OTHERS: name} (DEFAULT_CONTROLLER for OTHERS when it is left out). Syntax only: the names are found by
    `find_factory`. ControllerError for a setting that is not a fleet."""
    if not isinstance(text, str) or not text.strip():
        raise ControllerError(f"controller must be a name or a mapping vehicle=name,...; got {show(text)}")
    if "=" not in text:
        name = text.strip()
        _check_name(name)
        return {OTHERS: name}
    fleet: dict[str, str] = {}
    for entry in re.split(r"[,;]", text):
        vehicle, sep, name = (part.strip() for part in entry.partition("="))
        if not entry.strip():
            continue
        if not sep or not vehicle or not name:
            raise ControllerError(f"controller {show(text, 80)}: {show(entry.strip())} is not vehicle=name")
        if vehicle in fleet:
            raise ControllerError(f"controller {show(text, 80)}: vehicle {vehicle!r} is given twice")
        _check_name(name)
        fleet[vehicle] = name
    fleet.setdefault(OTHERS, DEFAULT_CONTROLLER)
    return fleet


def _check_name(name: str) -> None:
    if not _NAME.fullmatch(name):
        raise ControllerError(f"controller {show(name)} is not a name: use a built-in "
                              f"({', '.join(BUILTIN_CONTROLLERS)}), an installed entry point or "
                              "module:attribute")


def fleet_text(fleet: Mapping[str, str] | str) -> str:
    """The canonical text of a fleet (a RunConfig's `controller`): the name when every vehicle has the same,
    else `v0=name,v1=name,*=name`."""
    if not isinstance(fleet, str):
        fleet = ",".join(f"{v}={n}" for v, n in fleet.items()) if fleet else DEFAULT_CONTROLLER
    fleet = parse_fleet(fleet)
    if len(set(fleet.values())) == 1:  # the same for every vehicle
        return fleet[OTHERS]
    listed = [f"{v}={n}" for v, n in fleet.items() if v != OTHERS]
    return ",".join([*listed, f"{OTHERS}={fleet.get(OTHERS, DEFAULT_CONTROLLER)}"])


def assign_controllers(text: str, vehicle_ids: tuple[str, ...], where: str = "controller") -> dict[str, str]:
    """Vehicle id -> controller name for every vehicle of a scenario; ControllerError naming `where` for a
    mapping that names a vehicle the scenario does not have."""
    fleet = parse_fleet(text)
    unknown = [v for v in fleet if v != OTHERS and v not in vehicle_ids]
    if unknown:
        raise ControllerError(f"{where}: the scenario has no vehicle {', '.join(map(repr, unknown))} "
                              f"(it has {', '.join(vehicle_ids)})")
    return {v: fleet.get(v, fleet[OTHERS]) for v in vehicle_ids}


def check_fleet(text: str) -> None:
    """ControllerError, one line, unless every controller the fleet names can be found and imported."""
    for name in dict.fromkeys(parse_fleet(text).values()):
        find_factory(name)


def split_controllers(text: str) -> tuple[str, ...]:
    """The fleets of `rlcr eval --controllers`: separated by commas, a mapping's entries by `;`."""
    fleets = tuple(part.strip() for part in text.split(",") if part.strip())
    if not fleets:
        raise ControllerError(f"--controllers must name at least one controller, got {show(text)}")
    return tuple(fleet_text(f) for f in fleets)
