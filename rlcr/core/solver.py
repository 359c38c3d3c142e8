"""The NLP solver's settings, shared by the reference (problem 9) and the MPC (problem 10/3).

Both problems are solved through CasADi's `nlpsol`, by IPOPT unless `SolverOptions.method` says otherwise;
`SolverOptions.ipopt_options` and `SolverOptions.fatrop_options` turn the settings into CasADi's option
dictionaries. Each problem has its own defaults (`ReferenceConfig.solver`, `MpcConfig.solver`), documented
where they are set. FATROP, an interior point method for optimal control problems, solves the MPC's program
reordered stage by stage (rlcr.control.stages); the reference is solved by IPOPT only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rlcr.core.config import ConfigError

MAX_IPOPT_ITERATIONS = 100_000
"""Most IPOPT iterations a solve may be given: a hundred times IPOPT's default, minutes at most."""
MU_STRATEGIES = ("adaptive", "monotone")
LINEAR_SOLVERS = ("mumps", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso", "spral")
"""IPOPT's linear solvers; the casadi wheel ships MUMPS only (HSL and Pardiso need their own libraries)."""
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
"""IPOPT's return statuses of a solve whose solution may be used: converged, or stopped at an acceptable
point."""
METHODS = ("ipopt", "fatrop")
"""The NLP methods: IPOPT (with MUMPS) and FATROP (rlcr.control.stages lays the MPC's program out for it)."""
FATROP_STATUSES = ("Success", "MaxIterExceeded", "StopAtAcceptablePoint", "LocalInfeasibility",
                   "LineSearchFailed", "ErrorInStepComputation", "Unknown")
"""FATROP's return flags by number (its IpSolverReturnFlag); -1, an exception inside FATROP, is
"Exception"."""
FATROP_SUCCESS_STATUSES = ("Success", "StopAtAcceptablePoint")
"""FATROP's return statuses of a solve whose solution may be used: converged, or stopped at an acceptable
point (which FATROP accepts only within the same constraint violation as a converged one)."""


def fatrop_status(flag: int) -> str:
    """The name of FATROP's return flag `flag`."""
    return FATROP_STATUSES[flag] if 0 <= flag < len(FATROP_STATUSES) else "Exception"


@dataclass(frozen=True)
class FatropOptions:
    """FATROP's own settings (`SolverOptions.method` "fatrop"); the rest it shares with IPOPT's.

    FATROP starts from the given primal values only: it takes no multipliers, so a warm start is a barrier
    parameter and a bound push small enough not to throw the shifted plan away."""

    warm_mu_init: float = 1e-3
    """Initial barrier parameter of a warm-started solve; FATROP's default 0.1 starts every period as if
    cold. IPOPT's 1e-5 (MPC_SOLVER) relies on warm multipliers FATROP does not take."""
    warm_bound_push: float = 1e-3
    """How far a warm start's primal values are pushed off their bounds (FATROP's default 1e-2)."""

    def __post_init__(self) -> None:
        for name in ("warm_mu_init", "warm_bound_push"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ConfigError(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class SolverOptions:
    """Solver settings of one nonlinear program: IPOPT's, and FATROP's where `method` is "fatrop"."""

    method: str = "ipopt"
    """The NLP method: "ipopt" (IPOPT with MUMPS, warm started from primal and dual values) or "fatrop"
    (FATROP, the MPC only: its program laid out stage by stage, warm started from primal values). Settings
    marked "IPOPT only" do not apply to FATROP."""
    tol: float = 1e-6
    """IPOPT's convergence tolerance `tol` (scaled NLP error); IPOPT's default is 1e-8."""
    max_iter: int = 1000
    """Iteration cap; a solve that reaches it has failed."""
    warm_max_iter: int | None = None
    """Iteration cap of a warm-started solve, the lower of this and `max_iter` (None: `max_iter`). A warm
    start far from the new optimum (the others' plans changed a lot since the last period) can crawl at its
    small barrier parameter for many iterations where a cold start converges in a few tens; with a lower cap
    it fails sooner and the caller's cold retry takes over."""
    constraint_violation: float = 1e-4
    """Largest constraint violation (m, rad) of a converged solution (`constr_viol_tol`, IPOPT's default)."""
    acceptable_tol_factor: float = 1.0
    """An "acceptable" stop (`acceptable_tol`, FATROP's `tol_acceptable`) is this many times `tol`; 1 makes it
    IPOPT's default at tol 1e-6."""
    acceptable_iter: int = 15
    """Consecutive acceptable iterations after which IPOPT stops there (IPOPT's default 15)."""
    acceptable_constraint_violation: float = 1e-2
    """Largest constraint violation of an acceptable stop (`acceptable_constr_viol_tol`, IPOPT's default
    1 cm). IPOPT only: FATROP's acceptable stop keeps `constraint_violation`."""
    mu_strategy: str = "adaptive"
    """Barrier update: `adaptive` (fewer iterations on hard problems) or `monotone` (IPOPT's default). IPOPT
    only: FATROP's is monotone."""
    mu_init: float = 0.1
    """Initial barrier parameter of a warm-started solve (`mu_init`, IPOPT's default 0.1); used by
    `monotone`. IPOPT only: FATROP's is `fatrop.warm_mu_init`."""
    warm_start_push: float = 1e-3
    """How far a warm start's primal values and multipliers are pushed off their bounds (IPOPT's default).
    IPOPT only: FATROP's is `fatrop.warm_bound_push`."""
    min_refinement_steps: int = 1
    """Iterative refinement steps IPOPT takes at least after each linear solve (`min_refinement_steps`,
    IPOPT's default 1); with 0 it refines only where the solve's residual asks for it. IPOPT only."""
    linear_solver: str = "mumps"
    """IPOPT's linear solver; the casadi wheel ships MUMPS only. IPOPT only: FATROP solves its KKT systems
    by a Riccati recursion stage by stage."""
    mumps_scaling: bool = True
    """MUMPS's scaling and column permutation before each factorisation (IPOPT's default on). IPOPT only."""
    max_wall_time: float | None = None
    """Wall-time cap of one solve (s), exceeding it is a failure; None: no cap. A cap makes results depend on
    the machine's load, so runs and suites stay reproducible only without one. IPOPT only: FATROP has no
    cap, so with "fatrop" it must be None."""
    print_level: int = 0
    """The solver's output: 0 silent, 5 its usual iteration log, 12 everything (IPOPT's levels; FATROP
    logs its iterations from 1 on)."""
    expect_infeasible: bool = False
    """IPOPT's heuristics for a problem that may well be infeasible (`expect_infeasible_problem`): the
    restoration phase starts sooner, and a problem without a feasible point is declared so in fewer
    iterations. IPOPT only."""
    expand: bool = False
    """Expand the problem's expression graph into scalar operations before solving (faster evaluations, a
    slower build)."""
    fatrop: FatropOptions = FatropOptions()
    """FATROP's own settings, used when `method` is "fatrop"."""

    def __post_init__(self) -> None:
        problems = []
        if self.method not in METHODS:
            problems.append(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        elif self.method == "fatrop" and self.max_wall_time is not None:
            problems.append(f"max_wall_time must be None (no cap) with method 'fatrop', which has none; got "
                            f"{self.max_wall_time}")
        for name in ("tol", "constraint_violation", "acceptable_tol_factor",
                     "acceptable_constraint_violation", "mu_init", "warm_start_push"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                problems.append(f"{name} must be a positive number, got {value}")
        if not 1 <= self.max_iter <= MAX_IPOPT_ITERATIONS:
            problems.append(f"max_iter must be 1..{MAX_IPOPT_ITERATIONS}, got {self.max_iter}")
        warm_cap = self.warm_max_iter
        if warm_cap is not None and (isinstance(warm_cap, bool) or not isinstance(warm_cap, int)
                                     or not 1 <= warm_cap <= MAX_IPOPT_ITERATIONS):
            problems.append(f"warm_max_iter must be None or a whole number 1..{MAX_IPOPT_ITERATIONS}, "
                            f"got {warm_cap!r}")
        if not 1 <= self.acceptable_iter <= MAX_IPOPT_ITERATIONS:
            problems.append(f"acceptable_iter must be 1..{MAX_IPOPT_ITERATIONS}, got {self.acceptable_iter}")
        steps = self.min_refinement_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= 10:
            problems.append(f"min_refinement_steps must be a whole number 0..10 (IPOPT's "
                            f"max_refinement_steps is 10), got {steps!r}")
        if self.mu_strategy not in MU_STRATEGIES:
            problems.append(f"mu_strategy must be one of {', '.join(MU_STRATEGIES)}, "
                            f"got {self.mu_strategy!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            problems.append(f"linear_solver must be one of {', '.join(LINEAR_SOLVERS)}, "
                            f"got {self.linear_solver!r}")
        wall = self.max_wall_time
        if wall is not None and not (wall > 0 and math.isfinite(wall)):
            problems.append(f"max_wall_time must be > 0 s or None (no cap), got {self.max_wall_time}")
        if not 0 <= self.print_level <= 12:
            problems.append(f"print_level must be 0..12, got {self.print_level}")
        if problems:
            raise ConfigError("; ".join(problems))

    @property
    def success_statuses(self) -> tuple[str, ...]:
        """The method's return statuses of a solve whose solution may be used."""
        return FATROP_SUCCESS_STATUSES if self.method == "fatrop" else SUCCESS_STATUSES

    @property
    def warm_iteration_cap(self) -> int:
        """The iteration cap of a warm-started solve: the lower of `warm_max_iter` and `max_iter`."""
        return self.max_iter if self.warm_max_iter is None else min(self.warm_max_iter, self.max_iter)

    def ipopt_options(self, warm: bool = False) -> dict:
        """CasADi `nlpsol` options; `warm` adds IPOPT's warm start from the given primal and dual values."""
        if self.method != "ipopt":
            raise ConfigError(f"IPOPT's options asked of solver settings with method {self.method!r}: this "
                              f"problem is solved by IPOPT only")
        opts = {
            "print_time": False, "expand": self.expand,
            "ipopt.print_level": self.print_level, "ipopt.sb": "yes",
            "ipopt.linear_solver": self.linear_solver, "ipopt.tol": self.tol, "ipopt.max_iter": self.max_iter,
            "ipopt.constr_viol_tol": self.constraint_violation,
            "ipopt.acceptable_tol": self.acceptable_tol_factor * self.tol,
            "ipopt.acceptable_iter": self.acceptable_iter,
            "ipopt.acceptable_constr_viol_tol": self.acceptable_constraint_violation,
            "ipopt.mu_strategy": self.mu_strategy,
        }
        if self.min_refinement_steps != 1:  # IPOPT's default otherwise
            opts["ipopt.min_refinement_steps"] = self.min_refinement_steps
        if self.expect_infeasible:
            opts["ipopt.expect_infeasible_problem"] = "yes"
        if self.max_wall_time is not None:
            opts["ipopt.max_wall_time"] = self.max_wall_time
        if not self.mumps_scaling:
            opts.update({"ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0})
        if warm:
            opts.update({
                "ipopt.max_iter": self.warm_iteration_cap,
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": self.mu_init,
                "ipopt.warm_start_bound_push": self.warm_start_push,
                "ipopt.warm_start_mult_bound_push": self.warm_start_push,
                "ipopt.warm_start_slack_bound_push": self.warm_start_push,
            })
        return opts

    def fatrop_options(self, warm: bool = False) -> dict:
        """CasADi `nlpsol` options of FATROP, without the problem's stage structure (rlcr.control.stages adds
        it); `warm` starts from the given primal values with a small barrier parameter and bound push."""
        fatrop = {
            "print_level": self.print_level, "tolerance": self.tol, "max_iter": self.max_iter,
            "constr_viol_tol": self.constraint_violation,
            "tol_acceptable": self.acceptable_tol_factor * self.tol, "acceptable_iter": self.acceptable_iter,
        }
        if warm:
            fatrop.update({"max_iter": self.warm_iteration_cap,
                           "mu_init": self.fatrop.warm_mu_init, "bound_push": self.fatrop.warm_bound_push})
        return {"print_time": False, "expand": self.expand, "fatrop": fatrop}
