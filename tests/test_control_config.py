"""The control layer's settings: the MPC's sections and the IPOPT options they give, a suite's [mpc.*] tables,
the closed loop's and the faults' checks; every field documented."""

from __future__ import annotations

from dataclasses import fields, replace

import pytest

from rlcr.control.closed_loop import ClosedLoopConfig, ClosedLoopConfigError
from rlcr.control.faults import FaultConfig, FaultError
from rlcr.control.mpc_config import MPC_SOLVER, ClockConfig, MpcConfig, RecoveryConfig
from rlcr.core.config import ConfigError, config_from_table, config_to_table, field_docs
from rlcr.core.solver import SolverOptions

# The IPOPT options of the MPC's solvers (since 2026-12-18: monotone barrier, refinement only where needed;
# since 2026-12-22 a warm solve stops at 50 iterations).
COLD = {
    "print_time": False, "expand": True, "ipopt.print_level": 0, "ipopt.sb": "yes",
    "ipopt.linear_solver": "mumps", "ipopt.tol": 1e-4, "ipopt.max_iter": 150, "ipopt.acceptable_tol": 1e-3,
    "ipopt.acceptable_iter": 5,
    "ipopt.constr_viol_tol": 1e-4, "ipopt.acceptable_constr_viol_tol": 1e-4, "ipopt.mu_strategy": "monotone",
    "ipopt.min_refinement_steps": 0, "ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0,
}
WARM = COLD | {
    "ipopt.max_iter": 50, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-5,
    "ipopt.warm_start_bound_push": 1e-3,
    "ipopt.warm_start_mult_bound_push": 1e-3, "ipopt.warm_start_slack_bound_push": 1e-3,
}


def test_the_mpc_solver_defaults_give_these_ipopt_options():
    solver = MpcConfig().solver
    assert solver == MPC_SOLVER and isinstance(solver, SolverOptions)
    assert solver.ipopt_options(warm=False) == COLD
    assert solver.ipopt_options(warm=True) == WARM
    capped = replace(solver, warm_max_iter=40)
    assert capped.ipopt_options(warm=True) == WARM | {"ipopt.max_iter": 40}
    assert capped.ipopt_options(warm=False) == COLD
    # a cap above max_iter is max_iter: [mpc.solver] max_iter = 40 alone stays valid
    assert replace(solver, max_iter=40).ipopt_options(warm=True)["ipopt.max_iter"] == 40
    expecting = replace(solver, expect_infeasible=True)
    for warm, options in ((False, COLD), (True, WARM)):
        assert expecting.ipopt_options(warm=warm) == options | {"ipopt.expect_infeasible_problem": "yes"}


@pytest.mark.parametrize("make, problem", [
    (lambda: MpcConfig(horizon=0), "horizon must be 1..300"),
    (lambda: MpcConfig(tau=1e-300), r"tau in \[0.01, 1\] s"),
    (lambda: MpcConfig(obstacle_slots=65), "obstacle_slots must be 0..64"),
    (lambda: RecoveryConfig(resync_after=0.0), "resync_after must be > 0 s or None"),
    (lambda: RecoveryConfig(resync_backoff=0.5), "resync_backoff must be >= 1"),
    (lambda: RecoveryConfig(resync_after=3.0, resync_max_after=2.0), "resync_max_after >= resync_after"),
    (lambda: RecoveryConfig(retry_max_periods=0), "retry_max_periods must be >= 1"),
    (lambda: RecoveryConfig(restart_every=0), "restart_every >= 1"),
    (lambda: ClockConfig(slow_lag=0.9, stop_lag=0.8), "slow_lag must be >= 0 m and below stop_lag"),
    (lambda: MpcConfig(clock=ClockConfig(slow_lag=0.3), recovery=RecoveryConfig(resync_lag=0.9)),
     "resync_lag must be below the clock's stop_lag"),
    (lambda: replace(MPC_SOLVER, max_wall_time=0.0), "max_wall_time must be > 0 s or None"),
    (lambda: replace(MPC_SOLVER, warm_max_iter=100_001), r"warm_max_iter must be None or a whole number 1"),
    (lambda: replace(MPC_SOLVER, warm_max_iter=0), r"warm_max_iter must be None or a whole number"),
    (lambda: RecoveryConfig(cold_after_warm_failure=True), "cold_after_warm_failure must be a whole number"),
    (lambda: replace(MPC_SOLVER, min_refinement_steps=11), "min_refinement_steps must be a whole number 0"),
    (lambda: replace(MPC_SOLVER, min_refinement_steps=True), "min_refinement_steps must be a whole number"),
    (lambda: MpcConfig(slot_reach=-1.0), "slot_reach and relax_threshold must be finite and >= 0 m"),
    (lambda: MpcConfig(relax_threshold=float("nan")), "slot_reach and relax_threshold must be finite"),
    (lambda: RecoveryConfig(hold_speed=-0.1), "hold_speed and margin_slack must be finite and >= 0"),
    (lambda: RecoveryConfig(margin_slack=float("inf")), "hold_speed and margin_slack must be finite"),
    (lambda: ClockConfig(message_age=0.0), "message_age must be a positive number of seconds"),
    (lambda: ClosedLoopConfig(deadlock_time=0.0), "deadlock_time must be positive"),
    (lambda: ClosedLoopConfig(goal_speed=-0.1), "goal_speed, goal_heading and deadlock_motion must be"),
    (lambda: ClosedLoopConfig(goal_heading=float("nan")), "goal_speed, goal_heading and deadlock_motion"),
    (lambda: FaultConfig(seed=-1), "seed must be a whole number >= 0"),
    (lambda: FaultConfig(drop_probability=1.5), r"drop_probability must be in \[0, 1\]"),
])
def test_settings_that_cannot_be_used_are_config_errors(make, problem):
    with pytest.raises(ConfigError, match=problem):
        make()


def test_the_closed_loop_and_fault_errors_are_config_errors():
    assert issubclass(ClosedLoopConfigError, ConfigError) and issubclass(FaultError, ConfigError)


def test_every_setting_has_a_docstring():
    for cls in (MpcConfig, RecoveryConfig, ClockConfig, ClosedLoopConfig, FaultConfig):
        assert set(field_docs(cls)) == {f.name for f in fields(cls)}, cls.__name__


def test_a_suite_sets_the_sections_of_the_mpc_in_tables_of_their_own():
    table = {"horizon": 12, "solver": {"max_iter": 40}, "recovery": {"resync_after": 2.0, "resync_lag": 0.6},
             "clock": {"slow_lag": 0.3}}
    mpc = config_from_table(MpcConfig(), table, "suite.toml: [mpc]")
    assert mpc.horizon == 12 and mpc.solver == replace(MPC_SOLVER, max_iter=40)
    assert mpc.recovery == RecoveryConfig(resync_after=2.0, resync_lag=0.6)
    assert mpc.clock == ClockConfig(slow_lag=0.3)
    assert config_from_table(MpcConfig(), config_to_table(mpc), "config.toml: [mpc]") == mpc
    with pytest.raises(ConfigError, match="unknown key 'max_iters'"):
        config_from_table(MpcConfig(), {"solver": {"max_iters": 40}}, "suite.toml: [mpc]")
    with pytest.raises(ConfigError, match="retry_max_periods must be >= 1"):
        config_from_table(MpcConfig(), {"recovery": {"retry_max_periods": 0}}, "suite.toml: [mpc]")
