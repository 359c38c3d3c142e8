"""The settings of problem (9), the strategy-guided reference, and the error a failed solve raises."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise

from rlcr.core.config import ConfigError
from rlcr.core.errors import RlcrFailure
from rlcr.core.solver import SUCCESS_STATUSES, SolverOptions

__all__ = ["MAX_ELEMENTS_PER_STEP", "SUCCESS_STATUSES", "ReferenceConfig", "ReferenceSolveError"]


class ReferenceSolveError(RlcrFailure):
    """A reference that could not be computed: names the vehicle, the IPOPT status and the worst strategy
    steps."""

    def __init__(self, vehicle_id: str, status: str, detail: str):
        self.vehicle_id = vehicle_id
        self.status = status
        self.detail = detail
        super().__init__(f"vehicle {vehicle_id!r}: reference failed ({status}): {detail}")


MAX_ELEMENTS_PER_STEP = 20
"""Most finite elements per strategy step; the NLP grows with them (the paper uses 1, rlcr 3)."""


@dataclass(frozen=True)
class ReferenceConfig:
    """How problem (9) is discretised, weighted and solved.

    Timing: by default every strategy step lasts the same fixed `step_duration` (the paper's Ts = 3 s) for
    every vehicle. The strategies of all vehicles share one clock, and it is the joint timing (vehicle i
    leaves a cell at step l, vehicle j enters it at step l + 1) that keeps them apart; if each vehicle chose
    its own step durations, vehicles solved independently would drift apart in time from the strategy.
    `free_step_durations` makes each step's duration a decision variable within `step_duration_bounds`, for
    single-vehicle use or for experiments.

    Stage cost: the paper writes psi^2 + v^2 omega^2 + a^2 + 1. psi^2 penalises the absolute heading, which
    depends on where 0 rad points and charges a vehicle whose target heading is pi for its whole trajectory;
    we use delta^2 in its place (as the authors' code did): the squared steering angle, which penalises
    curvature, is frame-free and measures the same comfort. v^2 omega^2 (steering rate scaled by speed), a^2
    and the time term 1 follow the paper; with fixed durations the time term is a constant.
    """

    step_duration: float = 3.0
    """Duration of a strategy step in seconds (paper: Ts = 3 s); the initial guess when durations are free."""
    slower_step_durations: tuple[float, ...] = (3.5, 4.0, 5.0, 6.0)
    """If some vehicle's reference cannot be solved at `step_duration` (IPOPT proves it infeasible, say: a car
    that must stop, reverse and swing its wheels through a spot entrance within one step), `solve_references`
    solves every vehicle's again at each of these longer durations in turn, all vehicles on the same clock.
    Slowing a feasible trajectory down uniformly keeps it feasible, so a longer duration can only help.
    Empty: the paper's fixed Ts only. Not used with free step durations."""
    free_step_durations: bool = False
    """Let IPOPT choose each step's duration within `step_duration_bounds` (desynchronises the vehicles)."""
    step_duration_bounds: tuple[float, float] = (1.0, 6.0)
    """Bounds on a free step duration, seconds."""
    elements_per_step: int = 3
    """Finite elements per strategy step (the paper: 1; the authors' code: 5). With 1, a degree-5 polynomial
    cannot follow a 3 s manoeuvre, and the reference drifts from its own inputs integrated exactly; 3 keeps
    that drift negligible with a smaller problem than 5."""
    degree: int = 5
    """Degree of the Radau collocation polynomials (paper: 5)."""
    shrink: float = 0.25
    """Strategy cells are shrunk inwards by this many metres to give the sets of (8). The authors used 0.5 m
    (the paper gives no value), which leaves some steps undrivable within Ts (a car backing out of a spot onto
    a diagonal: its front axle cannot reach its set); 0.25 m admits them and still keeps both axles well
    inside their cells."""
    steer_weight: float = 1.0
    """Weight of delta^2 in the stage cost (in place of the paper's psi^2, see above)."""
    steer_rate_weight: float = 1.0
    """Weight of v^2 omega^2 in the stage cost (paper: 1)."""
    accel_weight: float = 1.0
    """Weight of a^2 in the stage cost (paper: 1)."""
    time_weight: float = 1.0
    """Weight of the constant 1 in the stage cost, i.e. of the duration (paper: 1)."""
    yield_to_earlier: bool = True
    """Not in the paper. `solve_references` solves the vehicles one after another, shortest strategy first,
    and each keeps its body `d_min + vehicle_margin` away from the references already solved, at its
    collocation nodes (OBCA against the other body at the same time) and, where an earlier reference goes on
    after its own has ended (after a reorder, or in a replan), with its held end pose until the other's end.
    The paper solves every reference alone: strategy cells are vehicle-sized, so independent references of
    neighbouring vehicles can overlap in space and time, and the distributed MPC must then undo the overlap,
    sometimes into a deadlock. Every vehicle can compute the earlier references itself (the strategy is known
    to all), so this stays distributed. Where the constraints make a reference infeasible, that vehicle's
    reference is solved alone instead, and its record says so."""
    yield_reorders: int = 3
    """Not in the paper. Where a reference cannot keep away from the earlier ones and is solved alone (see
    yield_to_earlier), `solve_references` moves that vehicle to the front of the order, where it yields to
    none, and solves every reference again in the new order, up to this many times at one step duration,
    then at each slower one in turn: the first set in which every reference yields is used, else the first
    with the fewest solved alone. A reference solved alone overlaps the others in space and time, and the
    closed loop must undo that; 0: keep the first set, alone or not."""
    vehicle_margin: float = 0.1
    """Extra distance (metres) on top of d_min between a reference and an earlier one, at the nodes."""
    stray_from_guess: float = 1.5
    """How far (metres) a solved body centre is taken to stray at most from the initial guess's, about a
    strategy set's width: an earlier reference is kept away from at the nodes where the guessed bodies come
    closer than two body radii, the required distance and this much."""
    start_vehicle_margin: float | None = None
    """Not in the paper. `vehicle_margin` during the first element only (None: the same). A replan starts a
    stuck vehicle where it stands, which may be closer to a neighbour than vehicle_margin; asked for that
    little all along, its reference would hug the neighbour closer than the MPC keeps."""
    start_obca_margin: float | None = None
    """Not in the paper. `obca_margin` during the first element only (None: the same), for the same reason."""
    corridor_margin: float = 1.25
    """The rear axle stays within the cells of steps l and l+1 grown by this much (metres) during step l."""
    obca_margin: float = 0.01
    """Extra distance (metres) on top of d_min required at the nodes: absorbs most of the between-node dip, so
    that refinement solves are rare. Less than the distributed MPC's own node margin (0.028 m at the paper's
    settings, `MpcConfig.obstacle_margin`), so round a corner the MPC cannot follow the reference exactly; a
    replan asks for the MPC's margin (`rlcr.planning.replan.replan_settings`)."""
    check_dt: float = 0.025
    """Sampling interval (s) at which the solved reference is checked against the obstacles between nodes."""
    check_tolerance: float = 1e-3
    """A reference may come this close (metres) below d_min between nodes before points are added."""
    max_refinements: int = 3
    """How many times constraint points may be added and the problem solved again."""
    constraint_tolerance: float = 1e-6
    """Largest constraint violation accepted in a returned solution."""
    solver: SolverOptions = field(default_factory=SolverOptions)
    """IPOPT's settings for every solve of this problem (SolverOptions' defaults: tolerance 1e-6, at most 1000
    iterations per solve, the adaptive barrier update, IPOPT's defaults otherwise)."""

    def __post_init__(self) -> None:
        problems = []
        lo, hi = self.step_duration_bounds
        if not (0 < lo <= hi and math.isfinite(hi)):
            problems.append(f"step_duration_bounds must satisfy 0 < lo <= hi < inf, "
                            f"got {self.step_duration_bounds}")
        if not (self.step_duration > 0 and math.isfinite(self.step_duration)):
            problems.append(f"step_duration must be a positive number, got {self.step_duration}")
        durations = (self.step_duration, *self.slower_step_durations)
        if not all(math.isfinite(d) for d in durations) or any(b <= a for a, b in pairwise(durations)):
            problems.append(f"slower_step_durations must be finite and increase from step_duration, got "
                            f"{self.slower_step_durations} after {self.step_duration}")
        elif self.free_step_durations and not lo <= self.step_duration <= hi:
            problems.append(f"step_duration {self.step_duration} (the guess) is outside step_duration_bounds")
        if isinstance(self.yield_reorders, bool) or not isinstance(self.yield_reorders, int) \
                or self.yield_reorders < 0:
            problems.append(f"yield_reorders must be a whole number >= 0, got {self.yield_reorders!r}")
        if not 1 <= self.elements_per_step <= MAX_ELEMENTS_PER_STEP:
            problems.append(f"elements_per_step must be 1..{MAX_ELEMENTS_PER_STEP}, "
                            f"got {self.elements_per_step}")
        if not 1 <= self.degree <= 9:
            problems.append(f"degree must be in 1..9, got {self.degree}")
        for name in ("steer_weight", "steer_rate_weight", "accel_weight", "time_weight", "corridor_margin",
                     "obca_margin", "check_tolerance", "vehicle_margin", "stray_from_guess"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("vehicle_margin", "obca_margin"):
            start = getattr(self, f"start_{name}")
            if start is not None and not 0 <= start <= getattr(self, name):
                problems.append(f"start_{name} must be in [0, {name} = {getattr(self, name)}] or None, "
                                f"got {start}")
        if not self.check_dt > 0:
            problems.append(f"check_dt must be > 0, got {self.check_dt}")
        if not 0 <= self.max_refinements <= 20:
            problems.append(f"max_refinements must be 0..20, got {self.max_refinements}")
        if not isinstance(self.solver, SolverOptions):
            problems.append(f"solver must be SolverOptions, got {type(self.solver).__name__}")
        elif self.solver.method != "ipopt":  # FATROP needs a stage-wise layout, which only the MPC's has
            problems.append(f"solver.method must be 'ipopt' for the reference, got {self.solver.method!r}")
        if problems:
            raise ConfigError("ReferenceConfig: " + "; ".join(problems))

