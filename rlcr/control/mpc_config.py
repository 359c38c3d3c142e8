"""Settings of the distributed (and centralized) MPC: horizon, costs and margins on `MpcConfig`, with the
solver's (`SolverOptions`), the recovery from failures and stuck vehicles (`RecoveryConfig`) and the shared
clock (`ClockConfig`) in sections of their own (TOML `[mpc.solver]`, `[mpc.recovery]`, `[mpc.clock]`).

Defaults are the paper's unless a docstring says "not paper".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rlcr.control.clearance import intersample_deviation
from rlcr.control.jam import JamConfig
from rlcr.core.config import ConfigError
from rlcr.core.solver import SolverOptions
from rlcr.scenario import VehicleSpec

MAX_HORIZON = 300
"""Most MPC nodes: ten times the paper's N = 30; the NLP grows with N and must solve within a period."""
MAX_OBSTACLE_SLOTS = 64
"""Most obstacle slots: a scenario has at most 64 obstacles (rlcr.scenario.MAX_OBSTACLES)."""

MPC_SOLVER = SolverOptions(
    tol=1e-4, max_iter=150, constraint_violation=1e-4, acceptable_tol_factor=10.0, acceptable_iter=5,
    acceptable_constraint_violation=1e-4, mu_strategy="monotone", mu_init=1e-5, warm_start_push=1e-3,
    min_refinement_steps=0, mumps_scaling=False, expand=True, max_wall_time=None, warm_max_iter=50,
)
"""The MPC's IPOPT settings (not paper). tol 1e-4 for speed, while a solution still keeps the constraints to
1e-4 m, an acceptable one too (IPOPT's 1 cm is too much in a parking lot); 150 iterations at most, 50 from a
warm start, whose cold retry from the same plan converges in 20-40 iterations where warm starts that far
from the new optimum run to the cap (RecoveryConfig.period_max_iter shares 100 among a period's solves);
a solve that fails leaves the period to the braking plan. A warm solve starts from the shifted plan at the
barrier parameter mu_init 1e-5 and most finish in two or three iterations: `monotone` barrier updates then
cost less than `adaptive` ones, whose every iteration solves its linear system several times more to choose
the barrier, and with iterative refinement only where a residual asks for it (min_refinement_steps 0). A
push of 1e-3 off the bounds keeps the KKT systems well-conditioned. MUMPS without scaling costs less CPU time
per warm solve, with the same iterations. No wall time cap: max_iter bounds every solve, and a cap would make
runs depend on the machine's load. IPOPT, not FATROP: on paper-4v's closed loop FATROP, which takes no warm
multipliers, failed solves IPOPT solves (eval/bench_dmpc.py compares them)."""


def _positive(value: float | None) -> bool:
    return value is not None and value > 0 and math.isfinite(value)


def _non_negative(value: float | None) -> bool:
    return value is not None and value >= 0 and math.isfinite(value)


@dataclass(frozen=True)
class RecoveryConfig:
    """How a vehicle gets out of failed solves, costly plans and standing stuck (not paper)."""

    resync_after: float | None = 3.0
    """Seconds a vehicle may stand still (net motion below resync_motion) more than resync_lag off its
    reference point before it gets a new reference from where it stands (rlcr.planning.replan), or without one
    its reference set back to the point nearest its state; None: never. Where the way back onto its reference
    is round an obstacle corner, the tracking cost would hold it still for good."""
    resync_lag: float = 1.0
    """Distance (m) of the rear or front axle from the reference point beyond which a vehicle standing still
    is stuck."""
    stuck_off_goal: bool = True
    """After its reference has ended, a vehicle standing still outside its goal (target set and heading, a
    heading 0.2 rad off or 0.4 m to the side, say) is stuck however near the reference's end it stands: its
    3 s horizon sees no way there, and it would stand for good. Off: only beyond resync_lag."""
    resync_motion: float = 0.05
    """Net motion (m) over resync_after below which a vehicle counts as standing still."""
    resync_backoff: float = 2.0
    """Factor by which the wait before the next stuck test grows each time the test fires (3, 6, 12 s, up to
    resync_max_after), until the vehicle gets resync_lag away; 1 waits resync_after every time. A replan from
    the same spot rarely frees a vehicle, and replanning again and again in a jam costs most of a run's wall
    time."""
    resync_max_after: float = 12.0
    """Longest wait (s) before a stuck test, however often it fired."""
    retry_max_periods: int = 8
    """After n failed periods in a row a vehicle at rest holds its braking plan min(2^(n-1), this) periods
    before it solves again (a moving one tries every period); 1 tries every period. Each failing solve may
    take max_iter iterations, and at rest holding a while more loses little."""
    hold_speed: float = 0.05
    """Speed (m/s) below which a vehicle counts as at rest for retry_max_periods: a faster one's held braking
    plan follows its steering, which may lead towards an obstacle."""
    margin_slack: float = 2e-3
    """Depth (m) a vehicle's nodes may come inside a margin (never below d_min) in the solves that follow a
    failed one, or as deep as the guess is already. A vehicle at rest exactly on a margin is a degenerate
    start that can fail every solve; a fixed depth, not relative to the guess, cannot creep down period by
    period."""
    cold_after_warm_failure: int = 0
    """Periods after a period whose warm-started solve failed in which the vehicle solves cold from its
    shifted plan (the start of the cold retry) instead; 0: warm whenever the guess is a solution. Where the
    others' plans change much from one period to the next (vehicles manoeuvring round each other), a warm
    start can fail at max_iter period after period while its cold retry converges in a few tens."""
    restart_cost: float | None = 30.0
    """Cost above which a solved plan (about 0.1 m off the reference at every node) is solved once more cold
    from the reference, the cheaper plan kept; None: never. Warm started, IPOPT keeps a separating line it
    once chose, and a vehicle swinging round a corner can keep planning to stop at the corner's margin."""
    restart_every: int = 5
    """Periods between such restarts while the cost stays high: waiting behind another vehicle is costly too,
    and a restart there rarely helps."""
    restart_backoff: float = 1.0
    """Factor by which the wait before the next restart grows each time a restart gives no cheaper plan (with
    2: 10, 20, 40 periods from restart_every 5, up to restart_max_every), back to restart_every after one that
    does or once the cost falls to restart_cost; 1 waits restart_every every time. A vehicle wedged far from
    its reference costs much with every plan, and a cold solve from the reference takes a hundred iterations
    or more; yet a restart that comes later may be the one that frees a vehicle."""
    restart_max_every: int = 40
    """Longest wait (periods) between restarts, however often they gave no cheaper plan."""
    period_max_iter: int | None = 100
    """Solver iterations a vehicle may spend in one control period over all its solves: the warm one, the
    cold retry, a restart from the reference and the solves pairs join; a solve that would go beyond stops
    there (IPOPT's User_Requested_Stop) and the next are not tried, so the period ends on the braking
    fallback. 100 iterations take up to about half a second in the largest programs (three or four vehicles
    near, with two runs on two cores); the warm solve's own cap (MPC_SOLVER's warm_max_iter, 50) leaves the
    cold retry room. None: each solve has its own max_iter, and a period of a vehicle in trouble can take
    several times that, seconds. FATROP has no iteration callback: its solve runs to its own max_iter, and
    only the period's later solves are skipped once the budget is spent."""

    def __post_init__(self) -> None:
        problems = []
        if self.resync_after is not None:
            if not (_positive(self.resync_after) and _non_negative(self.resync_lag)
                    and _non_negative(self.resync_motion)):
                problems.append(f"resync_after must be > 0 s or None, resync_lag and resync_motion >= 0; got "
                                f"{self.resync_after}, {self.resync_lag}, {self.resync_motion}")
            elif not (self.resync_backoff >= 1 and math.isfinite(self.resync_backoff)
                      and self.resync_after <= self.resync_max_after < math.inf):
                problems.append(f"resync_backoff must be >= 1 and resync_max_after >= resync_after; got "
                                f"{self.resync_backoff} and {self.resync_max_after} (resync_after "
                                f"{self.resync_after})")
        if not isinstance(self.stuck_off_goal, bool):
            problems.append(f"stuck_off_goal must be true or false, got {self.stuck_off_goal!r}")
        cold = self.cold_after_warm_failure
        if isinstance(cold, bool) or not isinstance(cold, int) or cold < 0:
            problems.append(f"cold_after_warm_failure must be a whole number of periods >= 0, got {cold!r}")
        if self.retry_max_periods < 1:
            problems.append(f"retry_max_periods must be >= 1, got {self.retry_max_periods}")
        if not (_non_negative(self.hold_speed) and _non_negative(self.margin_slack)):
            problems.append(f"hold_speed and margin_slack must be finite and >= 0; got {self.hold_speed} and "
                            f"{self.margin_slack}")
        if self.restart_cost is not None and not (self.restart_cost >= 0 and self.restart_every >= 1):
            problems.append(f"restart_cost must be >= 0 or None and restart_every >= 1; got "
                            f"{self.restart_cost} and {self.restart_every}")
        elif not (self.restart_backoff >= 1 and math.isfinite(self.restart_backoff)
                  and self.restart_every <= self.restart_max_every):
            problems.append(f"restart_backoff must be >= 1 and restart_max_every >= restart_every; got "
                            f"{self.restart_backoff} and {self.restart_max_every} (restart_every "
                            f"{self.restart_every})")
        budget = self.period_max_iter
        if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int) or budget < 1):
            problems.append(f"period_max_iter must be a whole number of iterations >= 1 or None, got "
                            f"{budget!r}")
        if problems:
            raise ConfigError("; ".join(problems))


@dataclass(frozen=True)
class ClockConfig:
    """One clock for all references (not paper; off by default).

    Each vehicle advances its copy of the clock from the lags in the messages (its own included) of the period
    before, so all copies agree. The references are solved to keep apart at equal times
    (ReferenceConfig.yield_to_earlier), and with the paper's clock a vehicle held up falls behind while the
    others run on; on one clock, though, a vehicle wedged at a corner holds everyone until its replan, and the
    others' moving on is what frees many a jam.
    """

    slow_lag: float | None = None
    """Lag (m, rear or front axle off its reference point) of any vehicle above which the shared clock slows,
    down to a stop at stop_lag; None: the paper's clock, t."""
    stop_lag: float = 0.8
    """Lag (m) at which the shared clock stops."""
    message_age: float = 1.0
    """Age (s) beyond which a broadcast lag holds no clock: its sender may have fallen silent."""

    def __post_init__(self) -> None:
        if self.slow_lag is not None and not (0 <= self.slow_lag < self.stop_lag < math.inf):
            raise ConfigError(f"slow_lag must be >= 0 m and below stop_lag, or None (the paper's clock); got "
                              f"{self.slow_lag} and {self.stop_lag}")
        if not _positive(self.message_age):
            raise ConfigError(f"message_age must be a positive number of seconds, got {self.message_age}")


@dataclass(frozen=True)
class LinkConfig:
    """Losing the bus (not paper).

    Every message acknowledges the newest message of each other vehicle its sender had read
    (rlcr.control.bus). A vehicle has lost the bus when its radio cannot send, or when another vehicle whose
    messages still reach it has acknowledged none of its messages of the last `lost_after` periods
    (rlcr.control.bus.has_lost_bus). Whatever its controller, the closed loop then brakes it to rest as fast
    as the limits allow and holds it there until it has the bus again (rlcr.control.harness). A receiver
    whose newest message of a vehicle is more than `lost_after` periods old therefore knows that vehicle is
    braking or at rest, no farther from where that message put it than it can travel in `lost_after` + 1
    periods and a stop (rlcr.control.faults.held_prediction), and its margin against it stops growing. The
    one case this misses: messages lost both ways between two vehicles for `lost_after` periods on end.
    """

    lost_after: int | None = 10
    """Periods without an acknowledgement after which a vehicle has lost the bus. Above the round trip of an
    acknowledgement, 2 (delay + 1) periods on a bus `delay` periods late, and half of it above a message's
    age on arrival, delay + 1, or a late bus stops everyone; drops on a late bus lengthen both, so give it
    more room there. None: no vehicle stops for want of acknowledgements, and the margin against an old
    message grows without bound."""

    def __post_init__(self) -> None:
        lost = self.lost_after
        if lost is not None and (isinstance(lost, bool) or not isinstance(lost, int) or lost < 2):
            raise ConfigError(f"lost_after must be a whole number of periods >= 2 (the round trip of an "
                              f"acknowledgement on a bus that is never late), or None; got {lost!r}")


@dataclass(frozen=True)
class MpcConfig:
    """Settings of the distributed (and centralized) MPC."""

    horizon: int = 30
    """N, the nodes after the measured state."""
    tau: float = 0.1
    """Sampling time (s) of the RK4 model, and the control period."""
    position_weight: float = 100.0
    """Q_xx = Q_yy, on the rear axle's distance from the reference (m^-2)."""
    heading_weight: float = 100.0
    """Q_psipsi, on 2 - 2 cos(psi - psi_ref) (about the squared heading error, but periodic)."""
    steer_weight: float = 1.0
    """On delta^2, in place of the paper's psi^2 (rlcr.control.mpc_problem's docstring says why)."""
    steer_rate_weight: float = 1.0
    """On (v omega)^2, the lateral jerk of the steering."""
    accel_weight: float = 1.0
    """On a^2."""
    obstacle_slots: int = 4
    """K (not paper: speed): OBCA against the K obstacles nearest to the predicted path. Obstacles within
    reach left without a slot are counted in SolveRecord.obstacle_overflow."""
    pair_reach: float | None = 0.5
    """(not paper: speed) Distance (m) beyond an OBCA pair's constraint within which the pair is in a solve:
    each period solves the program of just the pairs whose bounding discs come that near along the guess,
    and keeps the plan only if every pair left out still keeps its margin along the plan (else those join
    and it solves again; rlcr.control.dmpc_program). None: every pair in every solve, the paper's fixed
    program."""
    fence_reach: float | None = None
    """(not paper: speed) Distance (m) beyond the geofence's rows within which they are in a solve: only when
    a body corner comes that near the fence along the guess, joining if the plan crosses them (most rows of
    a program with few pairs: about 17 % less CPU in the loop). None: in every solve."""
    slot_reach: float = 1.0
    """Distance (m) beyond the body's reach from the rear axle within which an obstacle is near the predicted
    path (overflow, and a restart's check that its path needs no other slots): the plan moves within a
    period."""
    obstacle_allowance: float = 0.01
    """Extra node margin (m) against obstacles on top of the inter-sample deviation, for corners passing
    corners between nodes (rlcr.control.clearance)."""
    vehicle_allowance: float = 0.04
    """Extra node margin (m) against another vehicle, for its straying from its broadcast (its first step
    differs from the broadcast one by its new u_0)."""
    margin_penalty: float = 1.0e4
    """Cost per metre of a margin given up (rlcr.control.mpc_problem.add_obca)."""
    relax_threshold: float = 1e-3
    """Depth (m) inside a margin the guess must reach before the margin is relaxed for a solve: a guess short
    by no more than the solver's tolerances keeps it hard, or the distance would creep down period by
    period."""
    pass_margin: bool = True
    """(not paper) Widen each node's margin against another vehicle by how far the two bodies move relative
    to each other (rlcr.control.clearance.pass_margin): OBCA between two vehicles holds at the nodes only, and
    two vehicles passing at speed dip far below their node distance between nodes."""
    geofence: bool = True
    """Keep the body corners inside the lot's drivable region (part of Z)."""
    solver: SolverOptions = MPC_SOLVER
    """The NLP solver's settings, IPOPT's by default (MPC_SOLVER says why these); the warm-started solver adds
    the method's warm start. `method = "fatrop"` solves with FATROP instead."""
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    """Failed solves, costly plans and stuck vehicles."""
    clock: ClockConfig = field(default_factory=ClockConfig)
    """The shared clock of the references (off by default)."""
    jam: JamConfig = field(default_factory=JamConfig)
    """Who yields when stuck vehicles block each other, and how (rlcr.control.jam)."""
    link: LinkConfig = field(default_factory=LinkConfig)
    """What a vehicle that has lost the bus does, and what the others may then assume."""

    def __post_init__(self) -> None:
        problems = []
        if not (1 <= self.horizon <= MAX_HORIZON and 0.01 <= self.tau <= 1.0):
            problems.append(f"horizon must be 1..{MAX_HORIZON} and tau in [0.01, 1] s; got N={self.horizon}, "
                            f"tau={self.tau}")
        if not 0 <= self.obstacle_slots <= MAX_OBSTACLE_SLOTS:
            problems.append(f"obstacle_slots must be 0..{MAX_OBSTACLE_SLOTS}, got {self.obstacle_slots}")
        for name in ("pair_reach", "fence_reach"):
            reach = getattr(self, name)
            if reach is not None and not _non_negative(reach):
                problems.append(f"{name} must be a finite distance >= 0 m or None, got {reach}")
        if not all(_non_negative(v) for v in (self.slot_reach, self.relax_threshold)):
            problems.append(f"slot_reach and relax_threshold must be finite and >= 0 m; got "
                            f"{self.slot_reach} and {self.relax_threshold}")
        clock, recovery = self.clock, self.recovery
        if (clock.slow_lag is not None and recovery.resync_after is not None
                and not recovery.resync_lag < clock.stop_lag):
            problems.append(f"resync_lag must be below the clock's stop_lag, or a vehicle that stopped the "
                            f"clock and cannot move holds everyone for good; got {recovery.resync_lag} and "
                            f"{clock.stop_lag}")
        if problems:
            raise ConfigError("; ".join(problems))

    def obstacle_margin(self, spec: VehicleSpec) -> float:
        """Node margin (m) on top of d_min against static sets: one body moves between nodes."""
        return intersample_deviation(spec, self.tau) + self.obstacle_allowance

    def vehicle_margin(self, spec: VehicleSpec) -> float:
        """Node margin (m) on top of d_min between two vehicles: both move, and the other may stray."""
        return 2 * intersample_deviation(spec, self.tau) + self.vehicle_allowance
