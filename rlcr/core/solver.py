"""The NLP solver's settings, shared by the reference (problem 9) and the MPC (problem 10/3).

Both problems are solved by IPOPT through CasADi's `nlpsol`; `SolverOptions.ipopt_options` turns the settings
into CasADi's option dictionary. Each problem has its own defaults (`ReferenceConfig.solver`,
`MpcConfig.solver`), documented where they are set.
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


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT settings of one nonlinear program."""

    tol: float = 1e-6
    """IPOPT's convergence tolerance `tol` (scaled NLP error); IPOPT's default is 1e-8."""
    max_iter: int = 1000
    """Iteration cap; a solve that reaches it has failed."""
    constraint_violation: float = 1e-4
    """Largest constraint violation (m, rad) of a converged solution (`constr_viol_tol`, IPOPT's default)."""
    acceptable_tol_factor: float = 1.0
    """An "acceptable" stop (`acceptable_tol`) is this many times `tol`; 1 makes it IPOPT's default at tol
    1e-6."""
    acceptable_iter: int = 15
    """Consecutive acceptable iterations after which IPOPT stops there (IPOPT's default 15)."""
    acceptable_constraint_violation: float = 1e-2
    """Largest constraint violation of an acceptable stop (`acceptable_constr_viol_tol`, IPOPT's default
    1 cm)."""
    mu_strategy: str = "adaptive"
    """Barrier update: `adaptive` (fewer iterations on hard problems) or `monotone` (IPOPT's default)."""
    mu_init: float = 0.1
    """Initial barrier parameter of a warm-started solve (`mu_init`, IPOPT's default 0.1); used by
    `monotone`."""
    warm_start_push: float = 1e-3
    """How far a warm start's primal values and multipliers are pushed off their bounds (IPOPT's default)."""
    linear_solver: str = "mumps"
    """IPOPT's linear solver; the casadi wheel ships MUMPS only."""
    mumps_scaling: bool = True
    """MUMPS's scaling and column permutation before each factorisation (IPOPT's default on)."""
    max_wall_time: float | None = None
    """Wall-time cap of one solve (s), exceeding it is a failure; None: no cap. A cap makes results depend on
    the machine's load, so runs and suites stay reproducible only without one."""
    print_level: int = 0
    """IPOPT's output: 0 silent, 5 its usual iteration log, 12 everything."""
    expand: bool = False
    """Expand the problem's expression graph into scalar operations before solving (faster evaluations, a
    slower build)."""

    def __post_init__(self) -> None:
        problems = []
        for name in ("tol", "constraint_violation", "acceptable_tol_factor",
                     "acceptable_constraint_violation", "mu_init", "warm_start_push"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                problems.append(f"{name} must be a positive number, got {value}")
        if not 1 <= self.max_iter <= MAX_IPOPT_ITERATIONS:
            problems.append(f"max_iter must be 1..{MAX_IPOPT_ITERATIONS}, got {self.max_iter}")
        if not 1 <= self.acceptable_iter <= MAX_IPOPT_ITERATIONS:
            problems.append(f"acceptable_iter must be 1..{MAX_IPOPT_ITERATIONS}, got {self.acceptable_iter}")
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

    def ipopt_options(self, warm: bool = False) -> dict:
        """CasADi `nlpsol` options; `warm` adds IPOPT's warm start from the given primal and dual values."""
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
        if self.max_wall_time is not None:
            opts["ipopt.max_wall_time"] = self.max_wall_time
        if not self.mumps_scaling:
            opts.update({"ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0})
        if warm:
            opts.update({
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": self.mu_init,
                "ipopt.warm_start_bound_push": self.warm_start_push,
                "ipopt.warm_start_mult_bound_push": self.warm_start_push,
                "ipopt.warm_start_slack_bound_push": self.warm_start_push,
            })
        return opts
