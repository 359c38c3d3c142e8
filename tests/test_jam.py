"""Jams resolved by agreement (rlcr.control.jam): who yields, whatever the bus lost, and how it backs off."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dmpc_fixtures import swap_scenario

from rlcr.control.bus import PredictionMessage
from rlcr.control.dmpc import VehicleController
from rlcr.control.faults import link_loss_reach
from rlcr.control.jam import (
    JamConfig,
    Yield,
    cornered_by,
    cornered_decision,
    higher_priority_partners,
    room_reference,
    stuck_beside,
    yield_reference,
)
from rlcr.control.mpc_config import LinkConfig, MpcConfig
from rlcr.core.config import ConfigError
from rlcr.core.dynamics import rk4
from rlcr.core.geometry import body_corners
from rlcr.core.vehicle import VehicleSpec
from rlcr.scenario import TargetSet

SPEC = VehicleSpec()
TAU = 0.1
JAM = JamConfig()


def standing(sender: str, pose: tuple[float, float, float], made_at: int, stuck: bool,
             speed: float = 0.0) -> PredictionMessage:
    states = np.tile([*pose, speed, 0.0], (9, 1))
    return PredictionMessage(sender, made_at, made_at * TAU, states, stuck=stuck)


# three vehicles nose to tail in the aisle, 0.5 m apart: each is within partner_distance of the next
POSES = {"a": (6.0, 17.5, 0.0), "b": (6.0 + SPEC.length + 0.5, 17.5, 0.0),
         "c": (6.0 + 2 * (SPEC.length + 0.5), 17.5, 0.0)}
ORDER = ("a", "b", "c")


# targets elsewhere in the lot
TARGETS = {v: TargetSet((28.0, 30.5), (7.5 + 2.5 * k, 10.0 + 2.5 * k), 0.0) for k, v in enumerate(ORDER)}


def decisions(views: dict[str, dict[str, PredictionMessage]], step: int,
              targets: dict[str, TargetSet] = TARGETS) -> dict[str, tuple[str, ...]]:
    return {v: higher_priority_partners(v, np.array([*POSES[v], 0.0, 0.0]), views[v], step, ORDER, targets,
                                        SPEC, TAU, JAM, LinkConfig().lost_after) for v in ORDER}


def test_stuck_vehicles_near_each_other_yield_to_the_one_of_higher_priority():
    step = 50
    views = {v: {o: standing(o, POSES[o], step - 1, stuck=True) for o in ORDER if o != v} for v in ORDER}
    assert decisions(views, step) == {"a": (), "b": ("a",), "c": ("b",)}  # a is 5 m from c
    # a partner that is moving on (not stuck, a fresh plan that moves) is no reason to yield, nor is a far one
    views["b"]["a"] = standing("a", POSES["a"], step - 1, stuck=False, speed=0.5)
    assert decisions(views, step)["b"] == ()
    views["b"]["a"] = standing("a", POSES["a"], step - 1, stuck=False)  # not stuck yet, but standing
    assert decisions(views, step)["b"] == ("a",)
    views["b"]["a"] = standing("a", POSES["a"], step - 11, stuck=False, speed=0.5)  # too old to tell
    assert decisions(views, step)["b"] == ("a",)
    # a partner parked on its goal will not move again: no reason to yield to it
    views["b"]["a"] = standing("a", POSES["a"], step - 1, stuck=True)
    at_goal = dict(TARGETS, a=TargetSet((5.0, 7.0), (16.5, 18.5), 0.0))
    assert decisions(views, step, at_goal)["b"] == ()
    views["b"]["a"] = standing("a", (POSES["a"][0] - 8.0, 17.5, 0.0), step - 1, stuck=True)
    assert decisions(views, step)["b"] == ()


@pytest.mark.parametrize("seed", range(40))
def test_lost_or_late_messages_never_give_two_vehicles_of_a_jam_the_right_of_way(seed):
    # every vehicle is stuck where POSES says; each receiver's newest message from each sender is random:
    # fresh, late by up to 30 periods (made where the sender stood then, up to v_max per period away, and
    # no farther than a vehicle that lost the bus can get: LinkConfig), or never received at all
    rng = np.random.default_rng(seed)
    lost_after = LinkConfig().lost_after
    lost_reach = link_loss_reach(0.0, SPEC, TAU, lost_after)
    step = 60
    views: dict[str, dict[str, PredictionMessage]] = {}
    for v in ORDER:
        views[v] = {}
        for o in ORDER:
            if o == v or rng.random() < 0.2:
                continue  # lost: nothing from o ever reached v
            age = int(rng.integers(1, 31))
            reach = SPEC.v_max * TAU * (age - 1)
            if age > lost_after:
                reach = min(reach, lost_reach)
            drift = rng.uniform(-1, 1) * reach  # where o stood when it sent it
            pose = (POSES[o][0] + drift, POSES[o][1], POSES[o][2])
            views[v][o] = standing(o, pose, step - age, stuck=bool(rng.random() < 0.7) if age > 1 else True)
    # b yields to a and c to b (and to a, when a's message is lost or old enough that a could be near),
    # whatever reached them: only the first keeps the right of way
    decided = decisions(views, step)
    assert decided["a"] == () and "a" in decided["b"] and "b" in decided["c"]


def test_a_yield_backs_off_along_the_reference_holds_and_then_goes_on():
    giving_way = Yield.begin(("a",), clock=10.0, reference_time=7.0, config=JamConfig(back_off=4.0, hold=6.0))
    assert giving_way.to_time == 3.0 and giving_way.until == 10.0 + 4.0 + 6.0
    assert giving_way.reference_time(12.0) == 5.0 and giving_way.backing(12.0)
    assert giving_way.reference_time(15.0) == 3.0 and not giving_way.backing(15.0)
    np.testing.assert_allclose(giving_way.node_times(13.5, 0.5, 4), [3.0, 3.0, 3.0, 3.0])
    np.testing.assert_allclose(giving_way.node_times(12.0, 0.5, 4), [4.5, 4.0, 3.5, 3.0])
    assert not giving_way.over(19.9) and giving_way.over(20.0)
    # near its start there is less to back off
    assert Yield.begin(("a",), 0.0, 1.5, JamConfig(back_off=4.0)).to_time == 0.0


@pytest.mark.parametrize("value", [-1.0, math.inf, "x"])
def test_bad_jam_settings_are_one_line_errors(value):
    with pytest.raises(ConfigError, match="back_off must be a finite number >= 0"):
        JamConfig(back_off=value)
    with pytest.raises(ConfigError, match="min_room must be None or a finite time > 0 s"):
        JamConfig(min_room=value)


CORNERING = JamConfig(min_room=2.0)


def acking(sender: str, made_at: int, heard: dict[str, int],
           cornered: tuple[str, ...] = ()) -> PredictionMessage:
    """A message of `sender`, standing where POSES says, stuck, acknowledging the periods in `heard`."""
    message = standing(sender, POSES[sender], made_at, stuck=True)
    return PredictionMessage(sender, made_at, made_at * TAU, message.states, stuck=True,
                             heard=tuple(sorted(heard.items())), cornered=cornered)


def test_a_cornered_vehicle_keeps_the_right_of_way_only_once_its_partners_have_heard_so():
    step = 50
    # b is stuck behind a with 0.5 s of its reference to back off: cornered from this period on, and it
    # yields for now, as a has not heard of it yet
    inbox = {"a": acking("a", step - 1, {"b": step - 2})}
    assert cornered_decision(("a",), 0.5, None, step, "b", inbox, CORNERING) == (("a",), step, False)
    # a has acknowledged one of b's messages from then on: b keeps the right of way
    inbox = {"a": acking("a", step + 30, {"b": step + 29})}
    assert cornered_decision(("a",), 0.5, step, step + 31, "b", inbox, CORNERING) == (("a",), step, True)
    # room enough to back off, no partner, or the rule off: not cornered
    assert cornered_decision(("a",), 2.0, step, step + 31, "b", inbox, CORNERING) == ((), None, False)
    assert cornered_decision((), 0.5, step, step + 31, "b", inbox, CORNERING) == ((), None, False)
    assert cornered_decision(("a",), 0.5, step, step + 31, "b", inbox, JAM) == ((), None, False)
    # a yields to whoever names it as cornered, however old that message is
    assert cornered_by("a", {"b": acking("b", step - 40, {}, cornered=("a",)), "c": acking("c", step, {})}) \
        == ("b",)


@pytest.mark.parametrize("seed", range(40))
def test_lost_or_late_messages_never_give_a_cornered_vehicle_and_its_partner_both_the_right_of_way(seed):
    # b, cornered against a since period 40, and a, both stuck; each one's newest message from the other is
    # random: lost altogether, or made at a random period, b's naming a as cornered from period 40 on, a's
    # acknowledging a random earlier message of b
    rng = np.random.default_rng(seed)
    since, step = 40, 60
    b_made = int(rng.integers(30, step))
    b_message = acking("b", b_made, {}, cornered=("a",) if b_made >= since else ())
    a_inbox = {} if rng.random() < 0.2 else {"b": b_message}
    a_made = int(rng.integers(30, step))
    a_heard = int(rng.integers(29, a_made))  # the newest message of b that a had read when it sent this one
    b_inbox = {} if rng.random() < 0.2 else {"a": acking("a", a_made, {"b": a_heard})}
    # what a has read of b is at least what it acknowledged: its newest is not older than a_heard
    if "a" in b_inbox and (not a_inbox or a_inbox["b"].step < a_heard):
        a_inbox = {"b": acking("b", a_heard, {}, cornered=("a",) if a_heard >= since else ())}
    _, _, b_keeps = cornered_decision(("a",), 0.5, since, step, "b", b_inbox, CORNERING)
    a_yields = "b" in cornered_by("a", a_inbox)
    assert not b_keeps or a_yields  # never both keep the right of way


def held_controller(jam: JamConfig) -> tuple[VehicleController, np.ndarray, PredictionMessage]:
    """b's controller, b held 5 s along its reference (west) with a stuck head-on 0.6 m in front of it."""
    scenario, refs = swap_scenario(lane_gap=0.0)
    ref_b = refs["b"]
    held = ref_b.sample([5.0])[0].copy()
    held[3] = 0.0
    a_pose = (held[0] - 2 * SPEC.front_length - 0.6, held[1], 0.0)
    controller = VehicleController(scenario, "b", ref_b, MpcConfig(horizon=8, jam=jam))
    return controller, held, standing("a", a_pose, 0, stuck=True)


@pytest.mark.slow  # a few hundred MPC solves
def test_the_vehicle_of_lower_priority_stuck_in_a_jam_backs_off_along_its_reference_then_goes_on():
    controller, held, a_message = held_controller(JamConfig(back_off=3.0, hold=2.0))
    notes, step, state = [], 0, held
    while not any("yields to a" in n for n in notes):  # held in place: the stuck test fires after 3 s
        message = PredictionMessage("a", step - 1, (step - 1) * TAU, a_message.states, stuck=True)
        out = controller.step(held, {"a": message}, step)
        notes.append(out.record.unstuck)
        step += 1
        assert step < 100
    assert out.record.replan_s == 0.0  # yielding costs no reference solve
    start = held.copy()
    for _ in range(30):  # 3 s of backing off: it drives east, the way it came, away from a
        message = PredictionMessage("a", step - 1, (step - 1) * TAU, a_message.states, stuck=True)
        out = controller.step(state, {"a": message}, step)
        assert out.message.stuck
        state = rk4(state, out.input, TAU, SPEC.wheelbase, 4)
        step += 1
    assert state[0] - start[0] > 1.0 and abs(state[1] - start[1]) < 0.3
    for _ in range(40):  # holds 2 s, then goes on west along its reference
        message = PredictionMessage("a", step - 1, (step - 1) * TAU, a_message.states, stuck=True)
        out = controller.step(state, {"a": message}, step)
        notes.append(out.record.unstuck)
        state = rk4(state, out.input, TAU, SPEC.wheelbase, 4)
        step += 1
    assert "jam: goes on along its reference" in notes


@pytest.mark.slow
def test_without_the_agreement_the_stuck_vehicle_does_not_yield():
    controller, held, a_message = held_controller(JamConfig(enabled=False))
    for step in range(60):
        message = PredictionMessage("a", step - 1, (step - 1) * TAU, a_message.states, stuck=True)
        out = controller.step(held, {"a": message}, step)
        assert "yields" not in out.record.unstuck



@pytest.mark.slow  # a few hundred MPC solves
def test_a_cornered_vehicle_yields_until_its_partner_has_heard_then_keeps_the_right_of_way():
    # b has 4 s of its reference behind it, less than min_room asks: cornered against a
    controller, held, a_message = held_controller(JamConfig(back_off=4.0, hold=1.0, min_room=4.5))
    step, notes, cornered_at = 0, [], None

    def a_says(step: int, heard: int) -> PredictionMessage:
        return PredictionMessage("a", step - 1, (step - 1) * TAU, a_message.states, stuck=True,
                                 heard=(("b", heard),))

    while not any("keeps the right of way" in n for n in notes):
        # a acknowledges b's messages only from when b said it is cornered, and then a period late
        heard = -1 if cornered_at is None else max(cornered_at, step - 2)
        out = controller.step(held, {"a": a_says(step, heard)}, step)
        notes.append(out.record.unstuck)
        if out.message.cornered and cornered_at is None:
            cornered_at = step
            assert out.message.cornered == ("a",) and "yields to a" in out.record.unstuck  # a has not heard
        step += 1
        assert step < 300
    assert cornered_at is not None and "yields to a" not in notes[-1]
    # its yield ended as soon as a had heard (a period or two, not back_off + hold = 5 s), and the next stuck
    # test found it cornered still
    ended = notes.index("jam: cornered, its partners heard so: goes on along its reference")
    assert ended - cornered_at <= 3


@pytest.mark.slow
def test_a_vehicle_yields_to_a_cornered_one_of_lower_priority():
    scenario, refs = swap_scenario(lane_gap=0.0)
    held = refs["a"].sample([5.0])[0].copy()
    held[3] = 0.0
    b_pose = (held[0] + 2 * SPEC.front_length + 0.6, held[1], math.pi)  # head-on, 0.6 m ahead
    b_states = standing("b", b_pose, 0, stuck=True).states
    controller = VehicleController(scenario, "a", refs["a"], MpcConfig(horizon=8, jam=CORNERING))
    for step in range(200):
        b = PredictionMessage("b", step - 1, (step - 1) * TAU, b_states, stuck=True, cornered=("a",))
        out = controller.step(held, {"b": b}, step)
        if out.record.unstuck:
            break
    assert "in a jam: yields to b" in out.record.unstuck  # a, first in priority, gives way


def test_the_way_back_is_the_path_run_backwards_and_holding_stands_still():
    _, refs = swap_scenario()
    ref = refs["a"]
    times = np.array([5.0, 4.5, 4.0, 3.0, 3.0])
    states, inputs = yield_reference(ref, times, to_time=3.0)
    np.testing.assert_allclose(states[:, :3], ref.sample(times)[:, :3])  # the same poses
    np.testing.assert_allclose(states[:3, 3], -ref.sample(times[:3])[:, 3])  # driven the other way
    assert np.all(states[3:, 3] == 0.0) and np.all(inputs[3:] == 0.0)  # held where it backed off to
    forward = ref.sample_inputs(times[:3])
    np.testing.assert_allclose(inputs[:3], np.column_stack([forward[:, 0], -forward[:, 1]]))


def test_a_parked_vehicle_makes_room_for_stuck_ones_beside_it_only():
    spec, jam = SPEC, JamConfig()
    parked = np.array([10.0, 17.5, 0.0, 0.0, 0.0])  # heading east
    behind = (10.0 - SPEC.length - 0.6, 17.5, 0.0)  # nose to tail, 0.6 m behind it
    targets = dict(TARGETS, p=TargetSet((9.0, 11.0), (16.5, 18.5), 0.0))
    step = 40
    inbox = {"a": standing("a", behind, step - 1, stuck=True)}
    assert stuck_beside("p", parked, inbox, step, targets, spec, TAU, jam) == ("a",)
    assert stuck_beside("p", parked, {"a": standing("a", behind, step - 1, stuck=False)}, step, targets, spec,
                        TAU, jam) == ()  # only waiting
    assert stuck_beside("p", parked, {"a": standing("a", behind, step - 20, stuck=True)}, step, targets, spec,
                        TAU, jam) == ()  # too old to tell
    far = (10.0 - SPEC.length - 3.0, 17.5, 0.0)
    assert stuck_beside("p", parked, {"a": standing("a", far, step - 1, stuck=True)}, step, targets, spec,
                        TAU, jam) == ()
    arrived = dict(targets, a=TargetSet((behind[0] - 1, behind[0] + 1), (16.5, 18.5), 0.0))
    assert stuck_beside("p", parked, inbox, step, arrived, spec, TAU, jam) == ()


def test_making_room_drives_straight_away_holds_and_comes_back_at_rest():
    jam = JamConfig(room_distance=1.5, room_speed=0.5, hold=2.0)
    parked = np.array([10.0, 17.5, 0.3, 0.0, 0.0])
    heading = np.array([np.cos(0.3), np.sin(0.3)])
    behind = body_corners(np.array([*(parked[:2] - (SPEC.length + 0.6) * heading), 0.3]), SPEC)
    room = room_reference("p", parked, [behind], SPEC, jam, TAU)
    times = np.arange(0.0, room.duration + 1e-9, 0.05)
    states = room.sample(times)
    along = (states[:, :2] - parked[:2]) @ heading
    assert along.max() == pytest.approx(1.5) and along.min() >= -1e-9  # forward, away from the one behind
    np.testing.assert_allclose(np.abs((states[:, :2] - parked[:2]) @ [-heading[1], heading[0]]), 0, atol=1e-9)
    assert np.all(np.abs(states[:, 3]) <= 0.5 + 1e-9) and np.all(states[:, 2] == 0.3)
    np.testing.assert_allclose(room.sample([room.duration])[0], parked, atol=1e-9)  # back, at rest
    held = times[np.isclose(along, 1.5)]
    assert held.max() - held.min() >= 2.0 - 0.05  # held out of the way for `hold` (to the sampling)
    # the speed is the rate of the distance along: a path the vehicle can drive
    np.testing.assert_allclose(np.gradient(along, times)[1:-1], states[1:-1, 3], atol=0.03)
    # boxed in front and behind alike: neither way makes room; and 0 m: parked vehicles stay
    ahead = body_corners(np.array([*(parked[:2] + (SPEC.length + 0.6) * heading), 0.3]), SPEC)
    assert room_reference("p", parked, [behind, ahead], SPEC, jam, TAU) is None
    assert room_reference("p", parked, [behind], SPEC, JamConfig(room_distance=0.0), TAU) is None


@pytest.mark.slow  # some tens of MPC solves
def test_a_vehicle_parked_on_its_goal_makes_room_for_a_stuck_one_and_comes_back():
    scenario, refs = swap_scenario(lane_gap=0.0)
    ref_b = refs["b"]
    end = ref_b.sample([ref_b.duration])[0].copy()
    end[3] = 0.0
    assert scenario.task("b").target.contains(end, JamConfig().arrived_heading)
    # a stuck head-on 0.6 m in front of b (west of it, b faces west)
    a_pose = (end[0] - 2 * SPEC.front_length - 0.6, end[1], 0.0)
    jam = JamConfig(room_distance=1.0, hold=1.0)
    controller = VehicleController(scenario, "b", ref_b, MpcConfig(horizon=8, jam=jam))
    state, notes, east = end.copy(), [], []
    step = int(np.ceil(ref_b.duration / TAU))
    for _ in range(70):
        a = standing("a", a_pose, step - 1, stuck=True)
        out = controller.step(state, {"a": a}, step)
        notes.append(out.record.unstuck)
        assert not out.message.stuck  # making room is not being stuck: a never yields to it
        state = rk4(state, out.input, TAU, SPEC.wheelbase, 4)
        east.append(state[0] - end[0])
        step += 1
    assert "makes room" in notes[0]
    assert max(east[:40]) > 0.8  # backed off east, away from a, held, and came back to its goal in 6.4 s
    back = next(k for k, n in enumerate(notes) if k > 0 and "makes room" in n)
    assert 60 <= back <= 66 and abs(east[back - 1]) < 0.15
    assert "makes room" not in "".join(notes[1:back])  # once per time out; a still stuck: once more


@pytest.mark.parametrize("seed", range(20))
def test_lost_or_late_messages_never_leave_a_parked_and_a_stuck_vehicle_both_waiting_on_the_other(seed):
    # p parked on its goal, s stuck 0.6 m behind it; p's newest message from s is fresh, late by up to 30
    # periods, or lost. Either p makes room, or s's newest message p holds is more than lost_after periods
    # old, so s has lost the bus and holds at rest (LinkConfig): no one waits for right of way
    rng = np.random.default_rng(seed)
    parked = np.array([10.0, 17.5, 0.0, 0.0, 0.0])
    behind = (10.0 - SPEC.length - 0.6, 17.5, 0.0)
    targets = dict(TARGETS, p=TargetSet((9.0, 11.0), (16.5, 18.5), 0.0))
    lost_after, step = LinkConfig().lost_after, 60
    for _ in range(30):
        inbox = {}
        if rng.random() > 0.2:
            age = int(rng.integers(1, 31))
            inbox["s"] = standing("s", behind, step - age, stuck=True)
        gives_way = stuck_beside("p", parked, inbox, step, dict(targets, s=TARGETS["a"]), SPEC, TAU, JAM)
        assert gives_way == ("s",) or "s" not in inbox or inbox["s"].age(step) > lost_after
