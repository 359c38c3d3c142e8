"""The controller interface (rlcr.control.controllers, rlcr.control.harness): names, fleets, the loader's
one-line errors, and the closed loop with controllers that work, misbehave, run late or drive several vehicles
at once (short runs on the kinematic plant)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_one_line_error, run_cli
from dmpc_fixtures import swap_scenario

from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.controllers import (
    ControllerError,
    assign_controllers,
    find_factory,
    fleet_text,
    parse_fleet,
    split_controllers,
)
from rlcr.control.fallback import braking_plan
from rlcr.control.harness import FAULT_STATUS, INPUT_STATUS, ControllerUnit, broadcast_prediction
from rlcr.control.mpc_config import MpcConfig
from rlcr.control.output import ControlOutput
from rlcr.core.config import ConfigError, config_from_table, config_to_table
from rlcr.evaluation.suite import SuiteError, suite_from_toml
from rlcr.run import RunConfig
from rlcr.run.pipeline import run_config_from_document
from rlcr.sim.kinematic import KinematicPlant

MPC = MpcConfig(horizon=8)


# ---------------------------------------------------------------- names and fleets


def test_builtins_are_found_through_their_entry_points_and_third_party_ones_by_module_and_attribute():
    from rlcr.control import builtin, centralized

    assert find_factory("dmpc") is builtin.dmpc and find_factory("tracking") is builtin.tracking
    assert find_factory("replay") is builtin.replay and find_factory("centralized") is centralized.centralized
    assert find_factory("centralized").joint
    import thirdparty_controllers

    assert find_factory("thirdparty_controllers:follower") is thirdparty_controllers.follower


@pytest.mark.parametrize(("name", "phrase"), [
    ("nosuch", "unknown controller 'nosuch'"),
    ("no_such_module:make", "no module named 'no_such_module'"),
    ("thirdparty_controllers:nosuch", "has no attribute 'nosuch'"),
    ("thirdparty_controllers:_Bad.step.__name__", "is not callable"),
    ("two words", "is not a name"),
])
def test_a_controller_that_cannot_be_found_is_a_one_line_error(name, phrase):
    with pytest.raises(ControllerError, match=phrase) as caught:
        find_factory(name)
    assert "\n" not in str(caught.value) and isinstance(caught.value, ConfigError)


def test_fleets_name_one_controller_or_one_per_vehicle():
    assert parse_fleet("tracking") == {"*": "tracking"}
    assert parse_fleet("v0=mine:make, v2=replay") == {"v0": "mine:make", "v2": "replay", "*": "dmpc"}
    assert parse_fleet("v0=mine:make;*=tracking") == {"v0": "mine:make", "*": "tracking"}
    assert fleet_text({"v1": "replay"}) == "v1=replay,*=dmpc" and fleet_text({"*": "replay"}) == "replay"
    assert assign_controllers("v1=replay", ("v1", "v2")) == {"v1": "replay", "v2": "dmpc"}
    assert split_controllers("dmpc, tracking,v1=replay;*=dmpc") == ("dmpc", "tracking", "v1=replay,*=dmpc")
    for bad, phrase in (("v0=", "is not vehicle=name"), ("v0=a,v0=b", "given twice"), ("", "a name or")):
        with pytest.raises(ControllerError, match=phrase):
            parse_fleet(bad)
    with pytest.raises(ControllerError, match="the scenario has no vehicle 'v9'"):
        assign_controllers("v9=replay", ("v1", "v2"))


def test_run_config_takes_a_name_or_a_mapping_and_writes_it_back_as_text():
    assert RunConfig().controller == "dmpc"
    config = RunConfig(controller={"v1": "replay"})
    assert config.controller == "v1=replay,*=dmpc"
    table = config_to_table(config)
    assert table["controller"] == "v1=replay,*=dmpc"
    assert config_from_table(RunConfig(), table, "config.toml") == config
    # a TOML table is read as the same fleet
    read, _ = run_config_from_document({"controller": {"v1": "replay", "*": "tracking"}}, "run.toml")
    assert read.controller == "v1=replay,*=tracking"
    with pytest.raises(ConfigError, match="run.toml: controller must map vehicle ids"):
        run_config_from_document({"controller": {"v1": 3}}, "run.toml")
    with pytest.raises(ConfigError, match="is not vehicle=name"):
        RunConfig(controller="v1=")
    assert RunConfig(controller=" v1 = replay ").controller == "v1=replay,*=dmpc"
    assert RunConfig(controller="v1=replay;*=replay").controller == "replay"


SUITE = """
name = "cmp"
[scenarios]
names = ["paper-2v", "paper-3v"]
[run]
plant = "kinematic"
"""


def test_a_suite_compares_controllers_scenario_by_scenario():
    suite = suite_from_toml(SUITE + 'controllers = ["dmpc", "replay", {v1 = "tracking"}]\n', "cmp.toml", None)
    assert suite.controllers == ("dmpc", "replay", "v1=tracking,*=dmpc")
    keys = [j.key for j in suite.jobs]
    assert keys[:3] == ["paper-2v@dmpc", "paper-2v@replay", "paper-2v@v1_tracking_dmpc"]
    assert [j.config.controller for j in suite.jobs][3:] == ["dmpc", "replay", "v1=tracking,*=dmpc"]
    plain = suite_from_toml(SUITE + 'controller = "replay"\n', "cmp.toml", None)
    assert [j.key for j in plain.jobs] == ["paper-2v", "paper-3v"]
    assert plain.jobs[0].config.controller == "replay"
    for extra, phrase in (('controllers = ["nosuch"]\n', "unknown controller 'nosuch'"),
                          ('controller = "x:y"\n', "no module named 'x'"),
                          ('controllers = []\n', "at least one controller"),
                          ('controller = "dmpc"\ncontrollers = ["dmpc"]\n', "give one of them")):
        with pytest.raises(SuiteError, match=phrase) as caught:
            suite_from_toml(SUITE + extra, "cmp.toml", None)
        assert str(caught.value).startswith("cmp.toml") and "\n" not in str(caught.value)


def test_rlcr_run_and_eval_refuse_an_unknown_controller_in_one_line_before_anything_runs(tmp_path, capsys):
    code, _, err = run_cli(["run", "paper-2v", "--controller", "nosuch", "--out", tmp_path / "run",
                            "--no-video", "--no-progress"], capsys)
    assert_one_line_error(code, err, "unknown controller 'nosuch'", exit_code=2)
    assert not (tmp_path / "run").exists()
    code, _, err = run_cli(["run", "paper-2v", "--controller", "v7=replay", "--out", tmp_path / "run",
                            "--no-video", "--no-progress"], capsys)
    assert_one_line_error(code, err, "no vehicle 'v7'", exit_code=2)
    code, _, err = run_cli(["eval", "paper", "--controllers", "dmpc,missing_module:make", "--out",
                            tmp_path / "eval", "--no-progress"], capsys)
    assert_one_line_error(code, err, "--controllers", "no module named 'missing_module'", exit_code=2)


# ---------------------------------------------------------------- the closed loop


def _run(controller, max_time=1.0, mpc=MPC):
    scenario, refs = swap_scenario(lane_gap=1.85)
    return scenario, refs, run_closed_loop(scenario, refs, mpc, ClosedLoopConfig(max_time=max_time),
                                           plant=KinematicPlant(scenario), controller=controller)


def test_a_bare_input_is_applied_and_broadcast_as_its_prediction_with_the_vehicle_model():
    scenario, _, result = _run("a=thirdparty_controllers:follower")
    assert result.controllers == {"a": "thirdparty_controllers:follower", "b": "dmpc"}
    mine = [r for r in result.records if r.vehicle_id == "a"]
    assert all(r.status == INPUT_STATUS and not r.fault and r.controller == result.controllers["a"]
               for r in mine)
    assert {r.status for r in result.records if r.vehicle_id == "b"} == {"Solve_Succeeded"}
    # the prediction broadcast at period 3: the input held from the measured state over the horizon
    k = 3
    expected = broadcast_prediction(result.states[0, k], result.inputs[0, k], scenario.vehicle, MPC.tau,
                                    MPC.horizon)
    np.testing.assert_allclose(result.predictions[0, k], expected[:, :2])
    assert sum(result.controller_faults.values()) == 0 and result.first_fault is None
    assert result.real_time_factor > 0


@pytest.mark.parametrize(("name", "phrase"), [
    ("raising", "step() raised ZeroDivisionError: the controller divided by zero"),
    ("nan", "the input is not finite"),
    ("wrong_shape", "the input has shape (3,), not (2,)"),
    ("too_strong", "outside the limits |a| <= 1.5"),
    ("broken_factory", "the factory raised RuntimeError: no licence"),
    ("odd_message", "predicted states are not finite"),
])
def test_a_misbehaving_controller_is_a_recorded_fault_and_its_vehicle_brakes(name, phrase):
    scenario, _, result = _run(f"a=thirdparty_controllers:{name}", max_time=0.5)
    mine = [r for r in result.records if r.vehicle_id == "a"]
    assert all(r.status == FAULT_STATUS and r.fallback and phrase in r.fault for r in mine), mine[0].fault
    assert result.controller_faults == {"a": len(mine), "b": 0} and len(mine) == 5
    assert result.first_fault.vehicle_id == "a" and phrase in result.first_fault.fault
    traced = name in ("raising", "broken_factory")
    assert ("Traceback" in result.first_fault.traceback) == traced
    # the braking plan: from rest at the start, it holds the vehicle where it is
    first = braking_plan(result.states[0, 0], scenario.vehicle, MPC.tau, MPC.horizon,
                         [p.vertices for p in scenario.lot.obstacle_polytopes], [])
    np.testing.assert_allclose(result.inputs[0, 0], first.inputs[0])
    assert np.all(np.abs(result.inputs[0, :, 0]) <= scenario.vehicle.a_max)


def test_a_step_longer_than_the_control_period_is_a_deadline_miss():
    _, _, result = _run("a=thirdparty_controllers:slow", max_time=0.3)
    assert result.deadline_misses["a"] == 3 and result.controller_faults["a"] == 0
    assert all(r.step_time > 0.1 for r in result.records if r.vehicle_id == "a")
    assert result.real_time_factor < 1.0  # the slowest step of each period took longer than the period


def test_joint_controllers_drive_the_vehicles_they_are_given_with_one_object():
    _, _, result = _run("thirdparty_controllers:joint_brake", max_time=0.3)
    assert result.controllers == dict.fromkeys("ab", "thirdparty_controllers:joint_brake")
    assert not sum(result.controller_faults.values()) and len(result.records) == 6
    # the centralized MPC for one vehicle, the other's DMPC beside it: both avoid each other by predictions
    _, _, mixed = _run("a=centralized,b=dmpc", max_time=0.5)
    assert {r.status for r in mixed.records} == {"Solve_Succeeded"}
    assert [r.controller for r in mixed.records[:2]] == ["centralized", "dmpc"]


def test_replay_applies_the_reference_inputs_open_loop():
    _, refs, result = _run("replay", max_time=1.0)
    expected = np.stack([refs[v].sample_inputs(result.times[:-1]) for v in ("a", "b")])
    np.testing.assert_allclose(result.inputs, expected, atol=1e-12)


def test_a_unit_closes_its_controller_once_the_run_ends():
    scenario, refs = swap_scenario(lane_gap=1.85)
    from rlcr.control.controllers import ControllerContext

    unit = ControllerUnit("thirdparty_controllers:follower", scenario, ("a",), refs, ControllerContext(MPC))
    controller = unit.controller
    [message] = unit.initial_messages()
    assert message.step == -1 and message.states.shape == (MPC.horizon + 1, 5)
    outputs, fault = unit.step({"a": scenario.task("a").start.as_state()}, {"a": {"b": message}}, 0)
    assert isinstance(outputs[0], ControlOutput) and fault is None
    unit.close()
    assert controller.closed
