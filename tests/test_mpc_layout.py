"""The MPC problems' layouts: every variable and constraint of a node block named exactly once."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from dmpc_fixtures import straight_reference, swap_scenario

from rlcr.control.centralized import CentralizedController
from rlcr.control.dmpc import VehicleController
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.mpc_problem import NodeProgram
from rlcr.scenario import load_scenario

TINY = MpcConfig(horizon=3)


def _covers_once(indices: np.ndarray, size: int) -> bool:
    return np.array_equal(np.sort(indices), np.arange(size))


def _references(scenario):
    """Standing still at the start: a layout does not depend on the references."""
    return {task.id: straight_reference(task.id, (task.start.x, task.start.y), (task.start.x, task.start.y),
                                        task.start.psi) for task in scenario.vehicles}


@pytest.mark.parametrize("config", [TINY, MpcConfig(horizon=3, obstacle_slots=2, geofence=False)])
@pytest.mark.parametrize("name", ["swap", "paper-3v"])
def test_the_distributed_layout_names_every_column_and_row_once(name, config):
    scenario, references = swap_scenario() if name == "swap" else (load_scenario(name), None)
    references = references or _references(scenario)
    vid = scenario.vehicle_ids[0]
    controller = VehicleController(scenario, vid, references[vid], config)
    layout, nodes = controller._layout, controller._nodes
    assert len(layout.obstacles) == controller._obstacles.n_slots
    assert len(layout.vehicles) == len(controller.others)
    assert _covers_once(layout.columns, nodes.x_block) and _covers_once(layout.constraint_rows, nodes.g_block)
    assert (layout.vehicle.geofence is None) == (not config.geofence)
    assert all(o.lam_prev is not None and o.swept is not None for o in layout.obstacles)  # swept lines
    assert all(v.lam_prev is None and v.swept is None for v in layout.vehicles)
    assert _covers_once(np.concatenate([layout.vehicle.columns, layout.duals]), nodes.x_block)
    # the bounds are where the layout says: the slack's upper bound is its margin, a dual's is infinite
    ubx = nodes.blocks(nodes.ubx, "x")
    assert np.allclose(ubx[:, layout.vehicles[0].sigma], config.vehicle_margin(scenario.vehicle))
    assert np.isinf(ubx[:, layout.vehicles[0].lam]).all() and np.isinf(ubx[:, layout.vehicles[0].mu]).all()


def test_the_centralized_layout_names_every_column_and_row_once():
    scenario = load_scenario("paper-3v")
    controller = CentralizedController(scenario, _references(scenario), TINY)
    layout, nodes = controller._layout, controller._nodes
    assert len(layout.cars) == 3 and len(layout.pairs) == 3 and all(len(o) == TINY.obstacle_slots
                                                                     for o in layout.obstacles)
    assert _covers_once(layout.columns, nodes.x_block) and _covers_once(layout.constraint_rows, nodes.g_block)


def test_a_node_program_refuses_node_blocks_laid_out_differently():
    prog = NodeProgram(2)
    for k, name in enumerate(("a", "b")):
        prog.var(k, name, np.zeros(2), np.ones(2))
        prog.con(k, "c", ca.SX.sym("e", 1), 0.0, 0.0)
    with pytest.raises(AssertionError, match="node block 1 is laid out unlike node block 0"):
        prog.assemble()
    with pytest.raises(AssertionError, match="'a' declared twice"):
        prog.var(0, "a", np.zeros(1), np.ones(1))
