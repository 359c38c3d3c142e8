"""Scenarios: the parking lot, the vehicle, and the vehicles' tasks; TOML load and save; validation; random
scenarios; the built-ins.

    scenario = load_scenario("paper-4v")          # a built-in, `random-3v-seed42`, or a TOML file
    save_scenario(random_scenario(3, seed=42), "s.toml")

Modules, lowest first: `limits` (what a scenario may hold, ScenarioError), `model` (the dataclasses),
`validate`, `generate` (random scenarios), `files` (TOML and the built-ins in `builtin/`). The vehicle and
the grid's cells come from `rlcr.core` and are re-exported here, as a scenario is made of them.
"""

from rlcr.core.cells import Cell, GridLayout, Placement, angle_difference, wrap_angle
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario.files import (
    BUILTIN_SCENARIOS,
    RANDOM_SCENARIO_NAME,
    check_scenario_file,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from rlcr.scenario.generate import (
    axis_aligned_placements,
    drivable_placements,
    random_scenario,
    task_from_placements,
)
from rlcr.scenario.limits import (
    HEADING_TOLERANCE,
    MAX_CELL_INDEX,
    MAX_FREE_CELLS,
    MAX_GRID_CELLS,
    MAX_GRID_SIDE,
    MAX_MAGNITUDE,
    MAX_OBSTACLES,
    MAX_POLYTOPE_ROWS,
    MAX_RANDOM_SEED,
    MAX_VEHICLES,
    SCENARIO_NAME,
    VEHICLE_ID,
    ScenarioError,
    scenario_name_problem,
    show,
    vehicle_id_problem,
)
from rlcr.scenario.model import Lot, Obstacle, Pose, Scenario, TargetSet, VehicleTask, paper_lot
from rlcr.scenario.validate import polytope_problems, scenario_problems, validate_scenario

__all__ = [
    "BUILTIN_SCENARIOS", "HEADING_TOLERANCE", "MAX_CELL_INDEX", "MAX_FREE_CELLS", "MAX_GRID_CELLS",
    "MAX_GRID_SIDE", "MAX_MAGNITUDE", "MAX_OBSTACLES", "MAX_POLYTOPE_ROWS", "MAX_RANDOM_SEED", "MAX_VEHICLES",
    "RANDOM_SCENARIO_NAME", "SCENARIO_NAME", "VEHICLE_ID", "Cell", "GridLayout", "Lot", "Obstacle",
    "Placement", "Pose", "Scenario", "ScenarioError", "TargetSet", "VehicleSpec", "VehicleTask",
    "angle_difference", "axis_aligned_placements", "check_scenario_file", "drivable_placements",
    "load_scenario", "paper_lot", "polytope_problems", "random_scenario", "save_scenario",
    "scenario_from_dict", "scenario_name_problem", "scenario_problems", "scenario_to_dict", "show",
    "task_from_placements", "validate_scenario", "vehicle_id_problem", "wrap_angle",
]
