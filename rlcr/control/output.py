"""What a controller gives the closed loop each period (`ControlOutput`: the input, the planned inputs and
the prediction to broadcast) and the record the closed loop keeps of the period (`SolveRecord`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlcr.control.bus import PredictionMessage

HELD = "Held_After_Failures"
"""The status of a period in which no solve was tried (RecoveryConfig.retry_max_periods)."""
BUDGET_SPENT = "Period_Iterations_Spent"
"""The status of a solve not tried: the period's iterations were spent (RecoveryConfig.period_max_iter)."""


@dataclass(frozen=True)
class SolveRecord:
    """One control period of one vehicle."""

    vehicle_id: str
    step: int
    wall_time: float  # s, from the measured state to the input and the message (parameters, solve, readout)
    iterations: int
    status: str  # IPOPT's return status, or HELD when no solve was tried
    success: bool
    fallback: bool  # True when the braking plan was applied instead of the MPC solution
    obstacle_overflow: int  # obstacles near the predicted path that found no slot (0 when K suffices)
    pairs: int = 0  # OBCA pairs (obstacle slots, vehicles) in the period's last solve (MpcConfig.pair_reach)
    stale: str = ""  # other vehicles whose prediction was older than one period: "b 3 periods +0.50 m, ..."
    unstuck: str = ""  # what was done this period because the vehicle was stuck (replan, clock set back)
    replan_s: float = 0.0  # s spent re-solving the reference (at rest; not part of wall_time)
    build_s: float = 0.0  # s spent building a program size's solver first needed now (not part of wall_time)
    lag: float = 0.0  # m off the reference point (rear or front axle), broadcast for the shared clock
    clock_rate: float = 1.0  # how fast the shared clock ran this period (ClockConfig.slow_lag)
    # set by the closed loop (rlcr.control.harness), whatever the controller:
    controller: str = ""  # the name of the controller that drove the vehicle this period
    step_time: float = 0.0  # s the controller's step took, as the closed loop measured it around the call
    deadline_miss: bool = False  # step_time was longer than the control period
    fault: str = ""  # the controller's fault this period (the braking plan was applied), or ""


@dataclass(frozen=True, eq=False)
class ControlOutput:
    vehicle_id: str
    input: np.ndarray  # (2,): u_{0|t}, the input to apply
    plan_inputs: np.ndarray  # (N, 2): the whole planned (or braking) input sequence
    # the prediction to broadcast; None: the closed loop broadcasts plan_inputs applied with the vehicle model
    message: PredictionMessage | None = None
    record: SolveRecord | None = None  # None: the closed loop records the period itself
