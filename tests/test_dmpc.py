"""One vehicle's MPC step, its braking fallback, the bus, the inter-sample bound and the centralized step."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from dmpc_fixtures import straight_reference, swap_scenario

from rlcr.control.bus import Bus, PredictionMessage
from rlcr.control.centralized import CentralizedController
from rlcr.control.clearance import intersample_deviation, pass_margin
from rlcr.control.dmpc import VehicleController
from rlcr.control.fallback import braking_plan
from rlcr.control.margins import fence_bounds
from rlcr.control.mpc_config import MPC_SOLVER, ClockConfig, MpcConfig, RecoveryConfig
from rlcr.control.mpc_problem import ObstacleSlots
from rlcr.control.output import BUDGET_SPENT, HELD
from rlcr.core.config import ConfigError
from rlcr.core.dynamics import rk4
from rlcr.core.geometry import body_corners, polygon_distance, polygon_distances
from rlcr.scenario import Placement, Pose, Scenario, TargetSet, VehicleTask, load_scenario, paper_lot

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

SHORT = MpcConfig(horizon=10)
CLOCKED = MpcConfig(horizon=10, clock=ClockConfig(slow_lag=0.3, stop_lag=0.8),  # the shared clock on
                    recovery=RecoveryConfig(resync_lag=0.6))
TOL = 1e-4  # IPOPT's constraint tolerance


def _message(sender: str, step: int, states: np.ndarray, lag: float = 0.0) -> PredictionMessage:
    return PredictionMessage(sender, step, step * 0.1, states, lag)


# ---------------------------------------------------------------- bus


def test_bus_delivers_only_when_the_period_closes_and_never_to_the_sender():
    bus = Bus(("a", "b", "c"))
    states = np.zeros((4, 5))
    bus.publish(_message("a", 0, states))
    assert bus.inbox("b") == {}
    bus.close_period()
    assert set(bus.inbox("b")) == {"a"} and bus.inbox("a") == {}
    bus.publish(_message("a", 1, states + 1))
    assert bus.inbox("c")["a"].step == 0  # period 1's message is not visible during period 1
    bus.close_period()
    assert bus.inbox("c")["a"].step == 1


def test_bus_rejects_unknown_vehicles_and_double_publishing():
    bus = Bus(("a", "b"))
    with pytest.raises(ValueError, match="unknown sender 'z'"):
        bus.publish(_message("z", 0, np.zeros((3, 5))))
    bus.publish(_message("a", 0, np.zeros((3, 5))))
    with pytest.raises(ValueError, match="already published"):
        bus.publish(_message("a", 0, np.zeros((3, 5))))
    with pytest.raises(ValueError, match="unknown receiver"):
        bus.inbox("q")


def test_message_shift_moves_the_prediction_and_repeats_its_end():
    states = np.arange(4 * 5, dtype=float).reshape(4, 5)
    m = _message("a", 3, states)
    np.testing.assert_array_equal(m.shifted(3), states)
    np.testing.assert_array_equal(m.shifted(4), states[[1, 2, 3, 3]])
    np.testing.assert_array_equal(m.shifted(9), states[[3, 3, 3, 3]])
    assert m.age(5) == 2
    with pytest.raises(ValueError, match="earlier period"):
        m.shifted(2)
    assert not m.states.flags.writeable


# ---------------------------------------------------------------- one MPC step


def _plan_checks(out, state, spec, tau):
    states, inputs = out.message.states, out.plan_inputs
    np.testing.assert_array_equal(states[0], state)
    assert np.all(inputs >= spec.input_lower - 1e-8) and np.all(inputs <= spec.input_upper + 1e-8)
    assert np.all(np.abs(states[:, 3]) <= spec.v_max + 1e-8)
    assert np.all(np.abs(states[:, 4]) <= spec.delta_max + 1e-8)
    for k in range(len(inputs)):
        np.testing.assert_allclose(states[k + 1], rk4(states[k], inputs[k], tau, spec.wheelbase), atol=1e-6)


def test_one_mpc_step_meets_limits_dynamics_and_obca_distances_at_the_nodes():
    scenario, refs = swap_scenario(lane_gap=1.85)
    spec, d_min = scenario.vehicle, scenario.safety_distance
    controller = VehicleController(scenario, "a", refs["a"], SHORT)
    step = 60  # both cruise at 1.5 m/s towards each other, 2.6 m apart lengthwise, 0.05 m sideways
    state = refs["a"].sample([step * 0.1])[0]
    b_pred = refs["b"].sample((step - 1 + np.arange(SHORT.horizon + 1)) * 0.1)
    b_pred[:, 0] += 2.0  # the bodies start to overlap lengthwise within the horizon
    out = controller.step(state, {"b": _message("b", step - 1, b_pred)}, step)
    assert out.record.success and not out.record.fallback and out.record.iterations > 0
    _plan_checks(out, state, spec, 0.1)
    b_nodes = _message("b", step - 1, b_pred).shifted(step)
    corners = body_corners(out.message.states[1:], spec)
    others = body_corners(b_nodes[1:], spec)
    vehicle_gap = min(polygon_distance(c, o) for c, o in zip(corners, others))
    obstacle_gap = min(polygon_distance(c, p.vertices)
                       for c in corners for p in scenario.lot.obstacle_polytopes)
    assert vehicle_gap >= d_min + SHORT.vehicle_margin(spec) - TOL
    # the constraint was needed and binds, its margin widened for the 3 m/s closing speed (pass margin)
    passing = pass_margin(out.message.states, b_nodes, spec)
    assert 0.1 < passing.max() and vehicle_gap < d_min + SHORT.vehicle_margin(spec) + passing.max() + 0.05
    s = np.linspace(0.0, 1.0, 21)[:, None, None]
    mine, theirs = body_corners(out.message.states, spec), body_corners(b_nodes, spec)
    assert min(polygon_distances((1 - s) * mine[k] + s * mine[k + 1],
                                 (1 - s) * theirs[k] + s * theirs[k + 1]).min()
               for k in range(SHORT.horizon)) >= d_min  # and between the nodes
    assert obstacle_gap >= d_min + SHORT.obstacle_margin(spec) - TOL
    fence = scenario.lot.geofence.normalized()
    assert np.all(np.einsum("nck,mk->ncm", corners, fence.A) <= fence.b + TOL)


def test_a_failed_solve_applies_a_feasible_braking_plan_and_says_so():
    scenario, refs = swap_scenario()
    spec = scenario.vehicle
    controller = VehicleController(scenario, "a", refs["a"],
                                   MpcConfig(horizon=20, solver=replace(MPC_SOLVER, max_iter=1)))
    state = np.array([10.0, 16.55, 0.0, 2.0, 0.3])
    b = refs["b"].sample(np.arange(21) * 0.1)
    out = controller.step(state, {"b": _message("b", 49, b)}, 50)
    assert out.record.fallback and not out.record.success
    assert out.record.status == "Maximum_Iterations_Exceeded"
    _plan_checks(out, state, spec, 0.1)
    speeds = out.message.states[:, 3]
    assert np.all(np.diff(speeds) <= 1e-12) and np.all(speeds >= 0) and speeds[-1] == 0.0
    assert out.input[0] == pytest.approx(-spec.a_max)
    assert out.message.step == 50  # a fresh plan for this period, not an old one replayed


def test_braking_plan_steers_away_from_the_nearest_hazard():
    scenario, _ = swap_scenario()
    spec = scenario.vehicle
    state = np.array([10.0, 17.5, 0.0, 2.5, 0.0])
    wall_left = np.array([[14.0, 18.6], [20.0, 18.6], [20.0, 25.0], [14.0, 25.0]])  # ahead on the left
    plan = braking_plan(state, spec, 0.1, 30, [wall_left], [])
    assert plan.steering == "right"
    assert plan.clearance == pytest.approx(_fine_clearance(plan, spec, [wall_left]), abs=1e-4)
    assert plan.clearance <= min(polygon_distance(c, wall_left) for c in body_corners(plan.states[1:], spec))
    stop = math.ceil(2.5 / spec.a_max / 0.1)
    assert np.all(plan.states[stop:, 3] == 0.0) and plan.states[stop - 1, 3] > 0


def _fine_clearance(plan, spec, obstacles, substeps=50):
    """The smallest distance of a braking plan's bodies to the obstacles, sampled 50 times per period."""
    poses = []
    for k, u in enumerate(plan.inputs):
        z = plan.states[k]
        for _ in range(substeps):
            z = rk4(z, u, 0.1 / substeps, spec.wheelbase)
            poses.append(z[:3])
    corners = body_corners(np.array(poses), spec)
    return min(float(polygon_distances(corners, verts).min()) for verts in obstacles)


def test_a_braking_plan_keeps_its_clearance_between_the_nodes_too():
    """random-4v-seed60000194 (random-1000): v1's solve failed at 2.2 m/s, steering hard 0.43 m short of the
    bottom row. Straightening kept 0.088 m at the nodes, so it was chosen, and its body came within 0.041 m of
    the row between two nodes (d_min 0.05). Holding the steering keeps 0.050 m throughout."""
    scenario = load_scenario("random-4v-seed60000194")
    spec = scenario.vehicle
    state = np.array([14.843252015985978, 17.538208622761655, 4.779951922474171, 2.180241832419657,
                      0.8497389625360382])
    rows = [o.polytope.vertices for o in scenario.lot.obstacles]
    plan = braking_plan(state, spec, 0.1, 30, rows, [])
    assert plan.steering == "hold"
    assert plan.clearance == pytest.approx(_fine_clearance(plan, spec, rows), abs=1e-3)
    assert plan.clearance >= scenario.safety_distance


def test_a_failed_solve_goes_on_with_its_broadcast_plan_when_braking_in_place_would_block_another():
    """random-4v-seed20000098: v3 had broadcast that it would pull away; its solve failed at rest and it
    braked in place, and v1, reversing into the spot v3 was to leave, ran into it."""
    scenario, _ = swap_scenario()
    spec = scenario.vehicle
    state = np.array([10.0, 17.5, 0.0, 0.0, 0.0])
    away = np.tile([1.0, 0.0], (29, 1))  # the rest of the broadcast plan: pull away east at 1 m/s^2
    t = np.arange(31)[:, None] * 0.1
    # the other comes up from behind to where the vehicle stands now (planned against its broadcast)
    behind = np.hstack([np.clip(4.0 + 2.0 * t, None, 9.0), np.full_like(t, 17.5), np.zeros((31, 3))])
    kept = braking_plan(state, spec, 0.1, 30, [], [behind], away)
    assert kept.steering == "broadcast" and kept.clearance > scenario.safety_distance
    z = state
    for k in range(29):
        z = rk4(z, away[k], 0.1, spec.wheelbase)
        assert np.allclose(kept.states[k + 1], z) and np.allclose(kept.inputs[k], away[k])
    assert kept.inputs[29, 0] < 0  # then it brakes
    assert braking_plan(state, spec, 0.1, 30, [], [behind]).clearance < 0  # braking in place: overlap
    assert braking_plan(state, spec, 0.1, 30, [], [], away).steering == "hold"  # nothing near: it brakes


# ---------------------------------------------------------------- between nodes


def test_intersample_deviation_bounds_body_points_against_their_chords():
    scenario, _ = swap_scenario()
    spec, tau = scenario.vehicle, 0.1
    bound = intersample_deviation(spec, tau)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        z = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi), rng.uniform(spec.v_min, spec.v_max),
                      rng.uniform(-spec.delta_max, spec.delta_max)])
        u = rng.uniform(spec.input_lower, spec.input_upper)
        fine = [z]
        for _ in range(20):
            fine.append(rk4(fine[-1], u, tau / 20, spec.wheelbase))
        fine = np.array(fine)
        fine[:, 3:] = np.clip(fine[:, 3:], spec.state_lower[3:], spec.state_upper[3:])
        corners = body_corners(fine, spec)  # (21, 4, 2)
        s = np.linspace(0, 1, 21)[:, None, None]
        chord = (1 - s) * corners[0] + s * corners[-1]
        worst = max(worst, float(np.linalg.norm(corners - chord, axis=-1).max()))
    assert 0 < worst <= bound
    assert bound < 0.02  # small enough to be a margin in a parking lot


def test_pass_margin_bounds_the_dip_between_nodes_of_two_moving_bodies():
    """Corners moving on their chords: between two nodes the distance stays above the smaller node distance
    less the pass margin, which is exact for a head-on pass and zero for two cars moving as one."""
    scenario, _ = swap_scenario()
    spec = scenario.vehicle
    ahead = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    np.testing.assert_allclose(pass_margin(ahead, ahead + [0.0, 2.5, 0.0], spec), [0.0], atol=1e-12)
    np.testing.assert_allclose(pass_margin(ahead, ahead[::-1] + [0.0, 2.5, 0.0], spec), [0.2])  # 0.4 m closer
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 1.0, 101)[:, None, None]
    worst = np.inf
    for _ in range(300):
        mine = np.array([[0.0, 0.0, rng.uniform(-math.pi, math.pi)]] * 2)
        mine += rng.normal(0, [0.2, 0.2, 0.05], (2, 3))
        other = np.array([[rng.uniform(-6, 6), rng.uniform(-4, 4), rng.uniform(-math.pi, math.pi)]] * 2)
        other += rng.normal(0, [0.2, 0.2, 0.05], (2, 3))
        a, b = body_corners(mine, spec), body_corners(other, spec)
        between = polygon_distances((1 - s) * a[0] + s * a[1], (1 - s) * b[0] + s * b[1])
        nodes = min(polygon_distance(a[0], b[0]), polygon_distance(a[1], b[1]))
        if nodes > 0:
            worst = min(worst, between.min() - (nodes - pass_margin(mine, other, spec)[0]))
    assert worst >= -1e-9


# ---------------------------------------------------------------- centralized


def test_centralized_step_keeps_both_vehicles_apart_at_the_nodes():
    scenario, refs = swap_scenario(lane_gap=1.85)
    spec, d_min = scenario.vehicle, scenario.safety_distance
    controller = CentralizedController(scenario, refs, SHORT)
    step = 60
    states = np.stack([refs["a"].sample([step * 0.1])[0], refs["b"].sample([step * 0.1])[0]])
    states[1, 0] += 2.0
    u, record = controller.step(states, step)
    assert record.success and u.shape == (2, 2)
    x = controller._guess[0]  # the solution, shifted one node: nodes 2..N (and N repeated)
    za, zb = controller._car(x, 0)[1][:-1], controller._car(x, 1)[1][:-1]
    gaps = [polygon_distance(a, b) for a, b in zip(body_corners(za, spec), body_corners(zb, spec))]
    assert min(gaps) >= d_min + SHORT.vehicle_margin(spec) - TOL


def test_straight_reference_fixture_ends_at_rest_on_its_target():
    ref = straight_reference("a", (6.0, 16.0), (12.0, 16.0), 0.0)
    np.testing.assert_allclose(ref.sample([0.0, ref.duration])[:, [0, 3]], [[6.0, 0.0], [12.0, 0.0]],
                               atol=1e-9)


def test_a_neighbour_already_inside_the_margin_relaxes_it_only_to_the_current_gap():
    # lanes 0.07 m apart: inside the vehicle margin, above d_min
    scenario, refs = swap_scenario(lane_gap=1.87)
    spec, d_min = scenario.vehicle, scenario.safety_distance
    assert d_min < 0.07 < d_min + SHORT.vehicle_margin(spec)
    controller = VehicleController(scenario, "a", refs["a"], SHORT)
    step = 60
    state = refs["a"].sample([step * 0.1])[0]
    alongside = refs["a"].sample((step - 1 + np.arange(SHORT.horizon + 1)) * 0.1)
    alongside[:, 1] += 1.87  # b drives beside a, in the same direction, 0.07 m away
    out = controller.step(state, {"b": _message("b", step - 1, alongside)}, step)
    assert out.record.success
    corners = body_corners(out.message.states[1:], spec)
    others = body_corners(_message("b", step - 1, alongside).shifted(step)[1:], spec)
    gaps = np.array([polygon_distance(c, o) for c, o in zip(corners, others)])
    assert gaps.min() >= 0.07 - 2 * TOL  # it may not trade the gap it has for better tracking


def test_after_a_failed_solve_nodes_on_a_margin_get_a_little_room_but_never_more_in_all():
    """RecoveryConfig.margin_slack: a vehicle at rest exactly on a margin is a degenerate start for IPOPT."""
    give = SHORT.recovery.margin_slack
    scenario, refs = swap_scenario()
    spec, d_min = scenario.vehicle, scenario.safety_distance
    controller = VehicleController(scenario, "a", refs["a"], SHORT)
    path = refs["a"].sample(6.0 + 0.1 * np.arange(1, SHORT.horizon + 1))
    margin = d_min + SHORT.vehicle_margin(spec)
    column = controller._layout.vehicles[0].sigma  # the margin slack against b

    def slack(gap, recovering):
        beside = np.vstack([path[:1], path])
        beside[:, 1] += spec.width + gap  # b drives alongside, `gap` away
        ubx = controller._margin_slack(path, [beside], np.zeros((1, SHORT.horizon)), recovering)
        return controller._nodes.blocks(ubx, "x")[:, column]

    assert not slack(margin, recovering=False).any()  # normally hard where the guess keeps the margin
    np.testing.assert_allclose(slack(margin, recovering=True), give, atol=1e-9)
    # already further in: that much, not margin_slack more
    np.testing.assert_allclose(slack(margin - 0.005, recovering=True), 0.005, atol=1e-9)
    np.testing.assert_allclose(slack(margin - 0.005, recovering=False), 0.005, atol=1e-9)
    assert not slack(margin + 2 * give, recovering=True).any()  # clear of the margin
    # never below d_min
    assert slack(d_min + 0.001, recovering=True).max() <= SHORT.vehicle_margin(spec) + 1e-9


def test_after_failures_in_a_row_a_vehicle_holds_its_braking_plan_longer_before_each_try():
    scenario, refs = swap_scenario()
    controller = VehicleController(scenario, "a", refs["a"],
                                   replace(SHORT, recovery=RecoveryConfig(retry_max_periods=4)))
    real, periods = controller._solve, []

    def failing_six_periods(warm, guess, data, ubx):
        sol, status, success, iterations, pairs = real(warm, guess, data, ubx)
        if len(set(periods)) <= 6:
            return None, "Forced_Failure", False, iterations, pairs
        return sol, status, success, iterations, pairs

    controller._solve = failing_six_periods
    records = []
    for step in range(30):
        periods.append(step)
        b = refs["b"].sample((step - 1 + np.arange(SHORT.horizon + 1)) * 0.1)
        at_rest = refs["a"].sample([step * 0.1])[0] * [1, 1, 1, 0, 1]
        records.append(controller.step(at_rest, {"b": _message("b", step - 1, b)}, step).record)
        periods[-1:] = [step] if records[-1].status != HELD else []
    tried = [r.step for r in records if r.status != HELD]
    assert tried[:7] == [0, 1, 3, 7, 11, 15, 19]  # waits of 1, 2, 4, then capped at 4 periods
    # solved: every period again
    assert tried[7:] == list(range(20, 30)) and all(r.success for r in records[19:])
    held = [r for r in records if r.status == HELD]
    assert all(r.fallback and not r.success and r.iterations == 0 for r in held)
    moving = VehicleController(scenario, "a", refs["a"],
                               replace(SHORT, recovery=RecoveryConfig(retry_max_periods=4)))
    moving._failures, moving._retry_at = 3, 100  # as after three failures: yet it is moving, so it tries
    b = refs["b"].sample((19 + np.arange(SHORT.horizon + 1)) * 0.1)
    assert moving.step(refs["a"].sample([2.0])[0], {"b": _message("b", 19, b)}, 20).record.status != HELD
    with pytest.raises(ValueError, match="retry_max_periods"):
        RecoveryConfig(retry_max_periods=0)


@pytest.mark.parametrize("cold_periods", [0, 2])
def test_after_a_warm_solve_fails_the_next_periods_solve_cold(cold_periods):
    scenario, refs = swap_scenario()
    config = replace(SHORT, recovery=RecoveryConfig(cold_after_warm_failure=cold_periods))
    controller = VehicleController(scenario, "a", refs["a"], config)
    real, starts, period = controller._solve, [], [0]

    def warm_fails_in_period_3(warm, guess, data, ubx):
        starts.append((period[0], warm))
        sol, status, success, iterations, pairs = real(warm, guess, data, ubx)
        if warm and period[0] == 3:
            return None, "Forced_Failure", False, iterations, pairs
        return sol, status, success, iterations, pairs

    controller._solve = warm_fails_in_period_3
    for step in range(8):
        period[0] = step
        b = refs["b"].sample((step - 1 + np.arange(SHORT.horizon + 1)) * 0.1)
        out = controller.step(refs["a"].sample([step * 0.1])[0], {"b": _message("b", step - 1, b)}, step)
        assert out.record.success, step
    cold = [step for step, warm in starts if not warm]
    assert cold == [0, 3, *range(4, 4 + cold_periods)]  # the first period, the retry, then cold_periods
    assert [step for step, warm in starts if warm] == [s for s in range(1, 8) if s not in cold[2:]]
    with pytest.raises(ConfigError, match="cold_after_warm_failure must be a whole number"):
        RecoveryConfig(cold_after_warm_failure=-1)


def _swap_periods(config: MpcConfig, steps: int) -> list:
    """Vehicle a's outputs over `steps` periods of the swap, driven along its reference, b on its own."""
    scenario, refs = swap_scenario()
    controller = VehicleController(scenario, "a", refs["a"], config)
    outs = []
    for step in range(steps):
        b = refs["b"].sample((step - 1 + np.arange(config.horizon + 1)) * 0.1)
        state = refs["a"].sample([step * 0.1])[0]
        outs.append(controller.step(state, {"b": _message("b", step - 1, b)}, step))
    return outs


def test_a_period_spends_at_most_its_iteration_budget_over_all_its_solves():
    free = _swap_periods(replace(SHORT, recovery=RecoveryConfig(period_max_iter=None)), 6)
    assert all(o.record.success for o in free) and free[0].record.iterations > 2  # the first period is cold
    roomy = _swap_periods(replace(SHORT, recovery=RecoveryConfig(period_max_iter=1000)), 6)
    for a, b in zip(free, roomy):  # a budget never reached changes nothing
        assert a.record.iterations == b.record.iterations and a.record.status == b.record.status
        np.testing.assert_array_equal(a.plan_inputs, b.plan_inputs)
    tight = _swap_periods(replace(SHORT, recovery=RecoveryConfig(period_max_iter=2)), 6)
    assert all(o.record.iterations <= 2 for o in tight)
    first = tight[0].record  # the cold start needs more: stopped at 2, no retry tried, braking instead
    assert not first.success and first.fallback and first.status in ("User_Requested_Stop", BUDGET_SPENT)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="period_max_iter must be a whole number"):
            RecoveryConfig(period_max_iter=bad)
    # FATROP calls no iteration callback: its solve runs on, and only the period's later solves are skipped
    fatrop = replace(SHORT, solver=replace(MPC_SOLVER, method="fatrop"),
                     recovery=RecoveryConfig(period_max_iter=2))
    first = _swap_periods(fatrop, 1)[0].record
    assert first.iterations > 2 and first.status != BUDGET_SPENT


def test_a_costly_plan_is_solved_again_from_the_reference_less_often_while_restarts_do_not_help():
    """Restarts every restart_every periods while they give cheaper plans, the wait doubling while they do
    not. The restart itself, out of a warm start's trap, is random-3v-seed20000001's in tests/test_run.py."""
    scenario, refs = swap_scenario()
    parked_b = refs["b"].sample([30.0])[0]
    cases = [(RecoveryConfig(restart_every=4, restart_backoff=1.0), None, [80, 84, 88]),
             (RecoveryConfig(restart_every=1, restart_backoff=2.0), True, list(range(80, 90))),  # each helps
             (RecoveryConfig(restart_every=1, restart_backoff=2.0), False, [80, 82, 86]),  # waits 2, 4, 8
             (RecoveryConfig(restart_every=1, restart_backoff=2.0, restart_max_every=2), False,
              [80, 82, 84, 86, 88]),
             (RecoveryConfig(restart_every=2), False, [80, 82, 84, 86, 88]),  # the default factor 1
             (RecoveryConfig(restart_cost=None), None, [])]
    for recovery, helps, expected in cases:
        controller = VehicleController(scenario, "a", refs["a"], replace(SHORT, recovery=recovery))
        restarts, real, period = [], controller._restart_from_reference, [0]

        def spy(sol, *args, restarts=restarts, real=real, helps=helps, period=period):
            restarts.append(period[0])
            kept, iterations, pairs = real(sol, *args)
            if helps is None:
                return kept, iterations, pairs
            return kept, iterations, (pairs or 0) if helps else None

        controller._restart_from_reference = spy
        held = refs["a"].sample([8.0])[0]
        # 1 m behind its reference point, at rest: every plan costs > 30
        held[0], held[3] = held[0] - 1.0, 0.0
        outs = []
        for step in range(80, 90):
            period[0] = step
            outs += _hold_still(controller, held, parked_b, [step])
        assert restarts == expected and all(o.record.success for o in outs), (recovery, helps)
    # a plan that costs little again sets the wait back to restart_every
    controller = VehicleController(scenario, "a", refs["a"],
                                   replace(SHORT, recovery=RecoveryConfig(restart_backoff=2.0)))
    controller._restart_after(10, helped=False)
    controller._restart_after(20, helped=False)
    assert controller._restart_wait == 20 and controller._restart_at == 40
    cheap = SimpleNamespace(cost=1.0)
    assert not controller._restart_due(41, cheap) and controller._restart_wait == 5
    for bad in ({"restart_every": 0}, {"restart_backoff": 0.5}, {"restart_backoff": math.inf},
                {"restart_every": 8, "restart_max_every": 4}):
        with pytest.raises(ValueError, match="restart_"):
            RecoveryConfig(**bad)


def test_obstacle_slots_cover_a_path_only_if_every_obstacle_within_its_reach_has_a_slot():
    scenario, _ = swap_scenario()
    slots = ObstacleSlots(scenario.lot.obstacle_polytopes, 1, scenario.vehicle, SHORT.slot_reach)
    bottom_left = np.array([[8.0, 15.0], [9.0, 15.2]])  # 1.25 m above the bottom row of spots 1-5
    slots.assign(bottom_left)
    assert slots.active_vertices()[0][:, 1].max() == 13.75 and slots.covers(bottom_left)
    assert not slots.covers(np.array([[8.0, 20.0]]))  # 1.25 m below the top row, which has no slot
    every = ObstacleSlots(scenario.lot.obstacle_polytopes, len(scenario.lot.obstacles), scenario.vehicle,
                          SHORT.slot_reach)
    every.assign(bottom_left)
    assert every.covers(np.array([[8.0, 20.0]]))


# ---------------------------------------------------------------- a stuck vehicle


class _FakeReplanner:
    """Stands in for rlcr.planning.replan.Replanner: records its calls and answers with a given reference."""

    def __init__(self, answer):
        self.answer, self.calls = answer, []

    def replan(self, state, reference, reference_time, clock_time=0.0):
        self.calls.append((state.copy(), reference_time))
        return self.answer


def _hold_still(controller, state, other, steps):
    """Step the controller `steps` periods from `state`, which never moves (a vehicle held up)."""
    outs = []
    for step in steps:
        outs.append(controller.step(state, {"b": _message("b", step - 1, np.tile(other, (11, 1)))}, step))
    return outs


def test_a_stuck_vehicle_sets_its_clock_back_to_the_nearest_reference_point():
    scenario, refs = swap_scenario()
    mpc = MpcConfig(horizon=10, recovery=RecoveryConfig(resync_after=1.0))
    controller = VehicleController(scenario, "a", refs["a"], mpc)
    held = refs["a"].sample([4.0])[0]  # where the reference was at 4 s
    held[3] = 0.0
    parked_b = refs["b"].sample([30.0])[0]
    outs = _hold_still(controller, held, parked_b, range(80, 92))  # the reference ran on to 8-9 s
    notes = [(o.record.step, o.record.unstuck) for o in outs if o.record.unstuck]
    assert len(notes) == 1 and notes[0][0] == 90  # after resync_after (10 periods) standing still
    assert "clock set back" in notes[0][1] and "replan" not in notes[0][1]
    # from then on it tracks from the 4 s point again: the clock runs 5 s behind
    assert controller._reference_time(held, 91)[0] == pytest.approx(4.1, abs=0.11)


def test_a_stuck_vehicle_with_a_replanner_takes_the_new_reference_from_now():
    scenario, refs = swap_scenario()
    mpc = MpcConfig(horizon=10, recovery=RecoveryConfig(resync_after=1.0))
    lane = refs["a"].sample([0.0])[0, 1]
    fresh = straight_reference("a", (10.0, lane), (20.0, lane), 0.0)
    replanner = _FakeReplanner(fresh)
    controller = VehicleController(scenario, "a", refs["a"], mpc, replanner)
    held = refs["a"].sample([4.0])[0]
    held[3] = 0.0
    outs = _hold_still(controller, held, refs["b"].sample([30.0])[0], range(80, 92))
    assert len(replanner.calls) == 1 and replanner.calls[0][1] == pytest.approx(4.0, abs=0.11)
    record = next(o.record for o in outs if o.record.unstuck)
    assert "new reference from here" in record.unstuck and record.replan_s >= 0
    assert controller.reference is fresh and controller._reference_time(held, 95)[0] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="resync_after"):
        RecoveryConfig(resync_after=0.0)


@pytest.mark.parametrize("heading_error, on, stuck", [(0.25, True, True), (0.1, True, False),
                                                      (0.25, False, False)])
def test_a_vehicle_standing_near_its_reference_end_off_its_goal_heading_is_stuck(heading_error, on, stuck):
    # at the end of its reference, less than resync_lag off it, its heading outside the goal's 0.15 rad
    scenario, refs = swap_scenario()
    mpc = MpcConfig(horizon=10, recovery=RecoveryConfig(resync_after=1.0, stuck_off_goal=on))
    replanner = _FakeReplanner(refs["a"])
    controller = VehicleController(scenario, "a", refs["a"], mpc, replanner)
    end = refs["a"].duration
    held = refs["a"].sample([end])[0] + np.array([0.0, 0.0, heading_error, 0.0, 0.0])
    assert controller._off_reference(held, refs["a"].sample([end])[0]) < mpc.recovery.resync_lag
    first = round(end / mpc.tau) + 5
    outs = _hold_still(controller, held, refs["b"].sample([30.0])[0], range(first, first + 12))
    notes = [o.record.unstuck for o in outs if o.record.unstuck]
    assert len(replanner.calls) == int(stuck)
    assert notes == (["stuck short of its goal: new reference from here"] if stuck else [])


def test_a_vehicle_rocking_to_and_fro_in_place_counts_as_stuck():
    scenario, refs = swap_scenario()
    replanner = _FakeReplanner(refs["a"])
    controller = VehicleController(scenario, "a", refs["a"],
                                   MpcConfig(horizon=10, recovery=RecoveryConfig(resync_after=1.0)),
                                   replanner)
    held = refs["a"].sample([4.0])[0]
    held[3] = 0.0
    parked_b = np.tile(refs["b"].sample([30.0])[0], (11, 1))
    fired = []
    for step in range(80, 92):
        rocked = held + np.array([0.1 * (step % 2), 0, 0, 0, 0])  # 0.1 m back and forth: it gets nowhere
        out = controller.step(rocked, {"b": _message("b", step - 1, parked_b)}, step)
        fired += [step] if out.record.unstuck else []
    assert fired == [90] and len(replanner.calls) == 1


def test_a_vehicle_stuck_again_where_it_was_waits_longer_each_time_until_it_gets_away():
    scenario, refs = swap_scenario()
    mpc = MpcConfig(horizon=10, recovery=RecoveryConfig(resync_after=1.0, resync_max_after=3.0))
    y = refs["a"].sample([0.0])[0, 1]
    far = straight_reference("a", (20.0, y), (24.0, y), 0.0)  # a reference it never gets near: it stays stuck
    replanner = _FakeReplanner(far)
    controller = VehicleController(scenario, "a", refs["a"], mpc, replanner)
    held = refs["a"].sample([4.0])[0]
    held[3] = 0.0
    parked_b = refs["b"].sample([30.0])[0]
    outs = _hold_still(controller, held, parked_b, range(80, 180))
    fired = [o.record.step for o in outs if o.record.unstuck]
    # 1 s, then 2 s, then capped at 3 s (plus the firing period)
    assert np.diff(fired).tolist() == [21, 31, 31]
    moved = held.copy()
    moved[0] -= 1.5  # it got resync_lag away: the next wait is resync_after again
    outs = _hold_still(controller, moved, parked_b, range(180, 200))
    assert [o.record.step for o in outs if o.record.unstuck] == [190]
    steady = VehicleController(scenario, "a", refs["a"],
                               replace(mpc, recovery=replace(mpc.recovery, resync_backoff=1.0)),
                               _FakeReplanner(far))
    outs = _hold_still(steady, held, parked_b, range(80, 125))
    assert np.diff([o.record.step for o in outs if o.record.unstuck]).tolist() == [11, 11, 11]
    with pytest.raises(ValueError, match="resync_backoff"):
        RecoveryConfig(resync_backoff=0.5)
    with pytest.raises(ValueError, match="resync_max_after"):
        RecoveryConfig(resync_after=3.0, resync_max_after=2.0)


# ---------------------------------------------------------------- the shared clock


@pytest.mark.parametrize("lag, age, rate", [(0.0, 1, 1.0), (0.55, 1, 0.5), (0.8, 1, 0.0), (2.0, 1, 0.0),
                                            (2.0, 11, 1.0)])
def test_the_shared_clock_slows_and_stops_with_the_largest_lag_broadcast(lag, age, rate):
    """Linear between the clock's slow_lag (0.3 m) and stop_lag (0.8 m); a message older than 1 s holds
    nothing."""
    scenario, refs = swap_scenario()
    controller = VehicleController(scenario, "a", refs["a"], CLOCKED)
    step = 0
    state = refs["a"].sample([0.0])[0]  # at rest on its reference point: its own lag is 0
    parked_b = np.tile(refs["b"].sample([0.0])[0], (CLOCKED.horizon + 1, 1))  # at its start, far away
    out = controller.step(state, {"b": _message("b", step - age, parked_b, lag)}, step)
    assert out.record.success and out.record.clock_rate == pytest.approx(rate)
    assert out.record.lag == pytest.approx(0.0, abs=1e-9) and out.message.lag == out.record.lag
    # the next period's reference time runs on at that rate: all copies of the clock read the same lags
    assert controller._reference_time(state, step + 1)[0] == pytest.approx((step + rate) * 0.1)
    # stopped, the plan holds the vehicle on its reference point instead of driving on along the reference
    travelled = np.hypot(*(out.message.states[-1, :2] - state[:2]))
    assert travelled < 0.01 if rate == 0.0 else travelled > 0.05


def test_the_lag_broadcast_is_the_larger_axle_offset_from_the_reference_point():
    scenario, refs = swap_scenario()
    controller = VehicleController(scenario, "a", refs["a"], SHORT)
    state = refs["a"].sample([2.0])[0]
    behind = state.copy()
    behind[0] -= 0.4  # 0.4 m behind along the lane, same heading: both axles 0.4 m off
    turned = state.copy()
    turned[2] += 0.1  # same rear axle, heading 0.1 rad off: the front axle moves by wheelbase * 0.1
    parked_b = np.tile(refs["b"].sample([30.0])[0], (SHORT.horizon + 1, 1))
    assert controller.step(behind, {"b": _message("b", 19, parked_b)}, 20).record.lag == pytest.approx(0.4)
    controller = VehicleController(scenario, "a", refs["a"], SHORT)
    lag = controller.step(turned, {"b": _message("b", 19, parked_b)}, 20).record.lag
    assert lag == pytest.approx(2 * scenario.vehicle.wheelbase * math.sin(0.05))


def test_shared_clock_settings_are_checked():
    with pytest.raises(ConfigError, match="slow_lag must be >= 0 m and below stop_lag"):
        ClockConfig(slow_lag=0.9, stop_lag=0.8)
    with pytest.raises(ConfigError, match="resync_lag must be below the clock's stop_lag"):
        MpcConfig(clock=ClockConfig(slow_lag=0.3), recovery=RecoveryConfig(resync_lag=0.9))
    # the paper's clock: no constraint
    assert MpcConfig(recovery=RecoveryConfig(resync_lag=2.0)).recovery.resync_lag == 2.0
    assert MpcConfig().clock.slow_lag is None and SHORT.clock.slow_lag is None  # off by default


def test_fence_bounds_relax_only_a_leading_run_of_nodes_that_lack_the_margin_and_never_beyond_the_fence():
    spec, fence = load_scenario("paper-2v").vehicle, paper_lot().geofence
    margin, threshold = 0.03, 1e-3
    front = spec.front_length  # the front corners reach this far ahead of the rear axle (heading 0)
    east = 32.5  # the fence's east side
    xs = east - front - np.array([0.01, 0.02, 0.05, 0.05, 0.02, 0.0])  # in, further in, out, out, in, on it
    path = np.column_stack([xs, np.full(6, 17.5), np.zeros(6)])
    bounds = fence_bounds(path, fence, spec, margin, threshold)
    plain = np.tile(fence.normalized().b - margin, 4)
    assert bounds.shape == (6, plain.size)
    reached = (body_corners(path, spec) @ fence.normalized().A.T).reshape(6, -1)
    # the first two nodes lack the margin: their bounds are what they reach; the later ones keep the margin,
    # the tail's lack included (the solver is to fix that)
    np.testing.assert_allclose(bounds[:2].max(axis=1), reached[:2].max(axis=1))
    np.testing.assert_array_equal(bounds[2:], np.broadcast_to(plain, (4, plain.size)))
    assert bounds.max() <= fence.normalized().b.max() + 1e-12  # never beyond the fence
    assert fence_bounds(path, None, spec, margin, threshold) is None
    # within the threshold of the margin: hard
    near = np.column_stack([np.full(3, east - front - margin + threshold / 2), np.full(3, 17.5), np.zeros(3)])
    np.testing.assert_array_equal(fence_bounds(near, fence, spec, margin, threshold),
                                  np.broadcast_to(plain, (3, plain.size)))


def test_a_vehicle_at_rest_inside_the_fence_margin_plans_its_way_out_instead_of_failing():
    """random-4v-seed60000164 (random-1000): a braking fallback left v2's front corner 0.017 m from the lot's
    east fence, inside the MPC's fence margin, steered hard; from rest it could not get out of the margin by
    the first node, and it failed every period for 16 s (a deadlock). Its pose then, alone in the lot."""
    pose = (29.0647, 16.2007, 0.2317)
    scenario = Scenario("fenced", paper_lot(), (VehicleTask(
        "a", Pose(*pose), TargetSet((27.5, 30.0), (15.0, 17.5), 0.0), Placement((11, 3), (10, 3)),
        Placement((11, 3), (10, 3))),))
    spec, fence = scenario.vehicle, scenario.lot.geofence.normalized()
    margin = SHORT.obstacle_margin(spec)
    state = np.array([*pose, 0.0, 0.65])
    gap = float((fence.b - body_corners(state, spec) @ fence.A.T).min())
    assert 0 < gap < margin - 0.01  # inside the margin by more than the first node can make up from rest
    reference = straight_reference("a", pose[:2], pose[:2], pose[2])  # stay here
    out = VehicleController(scenario, "a", reference, SHORT).step(state, {}, 0)
    assert out.record.success and not out.record.fallback
    corners = body_corners(out.message.states[1:], spec)  # (N, 4, 2)
    gaps = (fence.b - corners @ fence.A.T).min(axis=(1, 2))
    assert gaps.min() >= gap - TOL  # it gives up none of the room it has
