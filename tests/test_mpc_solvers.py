"""The MPC's NLP methods: IPOPT and FATROP (its program laid out stage by stage), their settings, their
agreement on a fixed problem, a failed FATROP solve's fallback, and a closed loop on FATROP."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import casadi as ca
import numpy as np
import pytest
from dmpc_fixtures import swap_scenario

from rlcr.control.clearance import sampled_clearances
from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.dmpc import VehicleController
from rlcr.control.mpc_config import MPC_SOLVER, MpcConfig
from rlcr.control.stages import StagedSolver, stage_program
from rlcr.core.config import ConfigError, config_from_table, config_to_table, field_docs
from rlcr.core.solver import FATROP_STATUSES, FatropOptions, SolverOptions, fatrop_status
from rlcr.planning.reference import solve_references
from rlcr.run import RunConfig, compute_strategy
from rlcr.scenario import load_scenario
from rlcr.sim.kinematic import KinematicPlant

SHORT = MpcConfig(horizon=8)
FATROP = replace(MPC_SOLVER, method="fatrop")


def _fatrop(config: MpcConfig = SHORT, **solver) -> MpcConfig:
    return replace(config, solver=replace(FATROP, **solver))


# ---------------------------------------------------------------- settings


@pytest.mark.parametrize("make, problem", [
    (lambda: SolverOptions(method="snopt"), "method must be one of ipopt, fatrop, got 'snopt'"),
    (lambda: SolverOptions(method="fatrop", max_wall_time=1.0), "max_wall_time must be None"),
    (lambda: FatropOptions(warm_mu_init=0.0), "warm_mu_init must be a positive number"),
    (lambda: FatropOptions(warm_bound_push=math.nan), "warm_bound_push must be a positive number"),
    (lambda: FATROP.ipopt_options(), "solved by IPOPT only"),
])
def test_solver_settings_that_cannot_be_used_are_config_errors(make, problem):
    with pytest.raises(ConfigError, match=problem):
        make()


def test_the_method_and_fatrop_settings_have_docstrings_and_read_from_a_table():
    for cls in (SolverOptions, FatropOptions):
        assert set(field_docs(cls)) == {f.name for f in fields(cls)}, cls.__name__
    assert MpcConfig().solver.method == "ipopt"
    table = {"solver": {"method": "fatrop", "fatrop": {"warm_mu_init": 1e-2}}}
    mpc = config_from_table(MpcConfig(), table, "suite.toml: [mpc]")
    assert mpc.solver == replace(MPC_SOLVER, method="fatrop", fatrop=FatropOptions(warm_mu_init=1e-2))
    assert config_from_table(MpcConfig(), config_to_table(mpc), "config.toml: [mpc]") == mpc
    with pytest.raises(ConfigError, match=r"\[mpc.solver\].*method must be one of"):
        config_from_table(MpcConfig(), {"solver": {"method": "sqp"}}, "suite.toml: [mpc]")


def test_fatrop_options_carry_the_shared_settings_and_a_warm_start_of_its_own():
    cold, warm = FATROP.fatrop_options(warm=False), FATROP.fatrop_options(warm=True)
    assert cold["fatrop"] == {"print_level": 0, "tolerance": 1e-4, "max_iter": 150, "constr_viol_tol": 1e-4,
                              "tol_acceptable": 1e-3, "acceptable_iter": 5}
    assert warm["fatrop"] == {**cold["fatrop"], "max_iter": 50, "mu_init": 1e-3, "bound_push": 1e-3}
    assert replace(FATROP, warm_max_iter=30).fatrop_options(warm=True)["fatrop"]["max_iter"] == 30
    assert FATROP.success_statuses == ("Success", "StopAtAcceptablePoint")
    assert MPC_SOLVER.success_statuses == ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert fatrop_status(0) == "Success" and fatrop_status(1) == "MaxIterExceeded"
    assert fatrop_status(-1) == "Exception" and fatrop_status(len(FATROP_STATUSES)) == "Exception"


# ---------------------------------------------------------------- the staged program


def _controller(config: MpcConfig, vehicle: str = "a") -> VehicleController:
    scenario, refs = swap_scenario(lane_gap=1.85)
    return VehicleController(scenario, vehicle, refs[vehicle], config)


@pytest.mark.slow
def test_the_staged_program_holds_the_same_program_in_stage_order():
    controller = _controller(SHORT)
    _, program = controller._program(controller._obstacles.n_slots, len(controller.others))
    nlp, nodes = program.nlp, program.nodes
    staged = stage_program(nlp, nodes)
    n_x, n_g = nodes.n_nodes * nodes.x_block, nodes.n_nodes * nodes.g_block
    assert sorted(staged.columns) == sorted(set(staged.columns)) and len(staged.columns) == n_x
    assert len(staged.rows) == n_g == len(set(staged.rows))
    assert sum(staged.nx) + sum(staged.nu) == staged.nlp["x"].shape[0]
    # one stage for u_0, then per node one per OBCA pair and the node's own
    pairs = controller._obstacles.n_slots + len(controller.others)
    assert len(staged.nx) == 1 + nodes.n_nodes * (pairs + 1) and staged.nx[0] == 0
    # dynamics rows and copy rows lead from each stage to the next: as many as the next stage's states
    assert sum(staged.ng) + sum(staged.nx[1:]) == staged.nlp["g"].shape[0]
    # the same program: at any node-block point (copies at the values they copy) f and g are the same
    rng = np.random.default_rng(3)
    x = rng.normal(size=n_x)
    p = rng.normal(size=nlp["p"].shape[0])
    f0, g0 = ca.Function("f", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])(x, p)
    f1, g1 = ca.Function("s", [staged.nlp["x"], staged.nlp["p"]], [staged.nlp["f"], staged.nlp["g"]])(
        staged.primal(x), p)
    g1 = g1.full().ravel()
    assert float(f1) == pytest.approx(float(f0), rel=1e-12)
    np.testing.assert_allclose(g1[staged.rows], g0.full().ravel(), atol=1e-9)
    copies = np.setdiff1d(np.arange(len(g1)), staged.rows)
    dynamics = [b * nodes.g_block + r for b in range(nodes.n_nodes) for r in nodes.dynamics]
    assert np.abs(g1[copies]).max() < 1e-12 and len(copies) + len(dynamics) == sum(staged.nx[1:])
    # each margin slack has a twin in its stage, so fixing slacks (hard margins) or freeing them keeps every
    # stage's counts of equal and of finite bounds, which CasADi's FATROP interface needs unchanged
    sigmas = [b * nodes.x_block + pair.sigma for b in range(nodes.n_nodes)
              for pair in (*controller._layout.obstacles, *controller._layout.vehicles)]
    assert sorted(staged.twinned) == sorted(sigmas)

    def counts(ubx):
        lb, ub = staged.x_bounds(nodes.lbx, ubx)
        stage = np.repeat(np.arange(len(staged.nx)), np.add(staged.nx, staged.nu))
        return [(np.sum((lb == ub) & (stage == k)), np.sum(np.isfinite(lb) & np.isfinite(ub) & (stage == k)))
                for k in range(len(staged.nx))]

    hard = nodes.ubx.copy()
    hard[sigmas] = 0.0
    some = hard.copy()
    some[sigmas[::3]] = 0.01
    assert counts(nodes.ubx) == counts(hard) == counts(some)


# ---------------------------------------------------------------- solves


@pytest.mark.slow
def test_a_fatrop_solve_reaches_fatrop_and_agrees_with_ipopt_on_the_first_plan():
    scenario, refs = swap_scenario(lane_gap=1.85)
    plans = {}
    for name, config in (("ipopt", SHORT), ("fatrop", _fatrop())):
        config = replace(config, pair_reach=None)  # the full program, every pair
        controllers = {v: VehicleController(scenario, v, refs[v], config) for v in scenario.vehicle_ids}
        inbox = {v: c.initial_message() for v, c in controllers.items()}
        a = controllers["a"]
        out = a.step(refs["a"].sample([0.0])[0], {"b": inbox["b"]}, 0)
        assert out.record.success and not out.record.fallback and out.record.pairs == len(a._all_pairs)
        solver = a.solvers.solver(a._maps[a._all_pairs][0], warm=False)
        if name == "fatrop":
            assert isinstance(solver, StagedSolver) and out.record.status in FATROP.success_statuses
            assert "fatrop" in solver.stats() and solver.stats()["iter_count"] == out.record.iterations
        else:
            assert out.record.status == "Solve_Succeeded"
        plans[name] = out
    ipopt, fatrop = plans["ipopt"], plans["fatrop"]
    np.testing.assert_allclose(fatrop.input, ipopt.input, atol=1e-2)
    np.testing.assert_allclose(fatrop.message.states, ipopt.message.states, atol=1e-2)


@pytest.mark.slow
def test_a_failed_fatrop_solve_falls_back_to_braking():
    scenario, refs = swap_scenario(lane_gap=1.85)
    config = _fatrop(max_iter=1)
    controllers = {v: VehicleController(scenario, v, refs[v], config) for v in scenario.vehicle_ids}
    inbox = {v: c.initial_message() for v, c in controllers.items()}
    out = controllers["a"].step(refs["a"].sample([0.0])[0], {"b": inbox["b"]}, 0)
    assert out.record.status == "MaxIterExceeded" and not out.record.success and out.record.fallback


@pytest.mark.slow
def test_the_swap_closed_loop_on_fatrop_reaches_both_targets_and_keeps_d_min():
    scenario, refs = swap_scenario(lane_gap=1.85)
    result = run_closed_loop(scenario, refs, _fatrop(MpcConfig(horizon=12)), ClosedLoopConfig(max_time=30.0),
                             plant=KinematicPlant(scenario))
    assert result.status == "success" and all(result.reached.values())
    assert {r.status for r in result.records} <= set(FATROP.success_statuses)
    clear = sampled_clearances(scenario, result.sub_states)
    assert clear.minimum >= scenario.safety_distance - 1e-3


@pytest.mark.slow
def test_paper_2v_closed_loop_on_fatrop_succeeds_and_keeps_d_min():
    scenario = load_scenario("paper-2v")
    strategy, _ = compute_strategy(scenario, RunConfig(scenario="paper-2v", strategy="policy"))
    refs = {v: s.reference for v, s in solve_references(scenario, strategy, RunConfig().reference).items()}
    result = run_closed_loop(scenario, refs, _fatrop(MpcConfig()), ClosedLoopConfig(),
                             plant=KinematicPlant(scenario))
    assert result.status == "success" and all(result.reached.values())
    assert sum(result.fallbacks.values()) == 0
    assert sampled_clearances(scenario, result.sub_states).minimum >= scenario.safety_distance
