"""Injected faults: lost, late and missing predictions, actuation and state-estimation noise, their settings,
and a closed loop that runs under each of them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from dmpc_fixtures import swap_scenario

from rlcr.control.bus import Bus, PredictionMessage, acknowledged, has_lost_bus, link_age
from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.faults import (
    FaultConfig,
    FaultError,
    FaultyBus,
    NoisyPlant,
    StateEstimator,
    held_prediction,
    link_loss_reach,
    stale_inflation,
)
from rlcr.control.harness import LINK_LOST_STATUS
from rlcr.control.mpc_config import LinkConfig, MpcConfig
from rlcr.core.config import ConfigError
from rlcr.core.dynamics import rk4
from rlcr.core.geometry import body_corners
from rlcr.scenario import VehicleSpec
from rlcr.sim.kinematic import KinematicPlant

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

IDS = ("a", "b", "c")


def message(sender: str, step: int) -> PredictionMessage:
    return PredictionMessage(sender, step, 0.1 * step, np.full((4, 5), float(step)))


def drive(bus, periods: int) -> list[dict[str, dict[str, int]]]:
    """Publish initial messages, then one message per vehicle per period; per period, what each receiver holds
    (sender -> the step of the held message) when it reads its inbox."""
    for v in IDS:
        bus.publish(message(v, -1))
    bus.close_period()
    seen = []
    for step in range(periods):
        seen.append({r: {s: m.step for s, m in bus.inbox(r).items()} for r in IDS})
        for v in IDS:
            bus.publish(message(v, step))
        bus.close_period()
    return seen


def test_fault_free_faulty_bus_delivers_like_the_bus():
    assert drive(FaultyBus(IDS, FaultConfig()), 6) == drive(Bus(IDS), 6)


def test_delayed_messages_arrive_k_periods_late():
    seen = drive(FaultyBus(IDS, FaultConfig(delay_periods=3)), 8)
    for step, inboxes in enumerate(seen):
        assert inboxes["a"] == {"b": max(-1, step - 4), "c": max(-1, step - 4)}


def test_dropped_messages_leave_the_newest_that_arrived_and_the_draws_are_seeded():
    bus = FaultyBus(IDS, FaultConfig(drop_probability=0.3, seed=2))
    seen = drive(bus, 200)
    ages = np.array([step - inboxes["a"]["b"] for step, inboxes in enumerate(seen)])
    assert ages.min() == 1 and ages.max() >= 3  # mostly fresh, sometimes several periods old
    assert 0.2 < bus.counts.dropped / (bus.counts.dropped + bus.counts.delivered) < 0.4
    assert drive(FaultyBus(IDS, FaultConfig(drop_probability=0.3, seed=2)), 200) == seen
    assert drive(FaultyBus(IDS, FaultConfig(drop_probability=0.3, seed=3)), 200) != seen
    everything_lost = drive(FaultyBus(IDS, FaultConfig(drop_probability=1.0)), 5)
    assert all(inboxes["a"] == {"b": -1, "c": -1} for inboxes in everything_lost)  # initial messages only


def test_a_silent_vehicle_stops_broadcasting_from_its_time_on():
    bus = FaultyBus(IDS, FaultConfig(silent_vehicle="b", silent_from=0.3))
    seen = drive(bus, 8)
    assert [inboxes["a"]["b"] for inboxes in seen] == [-1, 0, 1, 2, 2, 2, 2, 2]
    assert [inboxes["a"]["c"] for inboxes in seen] == [-1, 0, 1, 2, 3, 4, 5, 6]
    assert "b" not in seen[-1]["b"] and seen[-1]["b"]["a"] == 6  # b still hears the others
    assert bus.counts.silenced == 2 * 5  # steps 3..7, to two receivers


def acknowledging(bus, periods: int) -> list[dict[str, int]]:
    """As `drive`, each message acknowledging its sender's inbox; per period, each vehicle's link age, and
    the truth beside it: the periods since the newest of its messages some other vehicle holds."""
    for v in IDS:
        bus.publish(message(v, -1))
    bus.close_period()
    ages = []
    for step in range(periods):
        inboxes = {r: bus.inbox(r) for r in IDS}
        for v in IDS:
            truth = max(step - inboxes[r][v].step for r in IDS if r != v)
            ages.append((v, link_age(v, inboxes[v], step), truth))
        for v in IDS:
            bus.publish(acknowledged(message(v, step), inboxes[v]))
        bus.close_period()
    return ages


@pytest.mark.parametrize("faults, steady", [(None, 2), (FaultConfig(delay_periods=3), 8),
                                            (FaultConfig(drop_probability=0.3, seed=4), None)])
def test_acknowledgements_tell_a_vehicle_how_long_ago_the_others_heard_it(faults, steady):
    bus = Bus(IDS) if faults is None else FaultyBus(IDS, faults)
    ages = acknowledging(bus, 40)
    # an acknowledgement is never newer than what the other holds: a vehicle never thinks itself better heard
    assert all(age >= truth for _, age, truth in ages)
    if steady is not None:  # a round trip: out one way, acknowledged back the other
        assert {age for _, age, _ in ages[3 * 3 * steady:]} == {steady}
    else:
        assert max(age for _, age, _ in ages) > 2


def test_a_silent_vehicle_finds_out_from_the_missing_acknowledgements():
    bus = FaultyBus(IDS, FaultConfig(silent_vehicle="b", silent_from=0.3))
    ages = [age for v, age, _ in acknowledging(bus, 20) if v == "b"]  # per period
    assert ages[4:12] == list(range(2, 10))  # its message of period 2 was the last to get out
    assert max(age for _, age, _ in acknowledging(FaultyBus(IDS, FaultConfig()), 20)) == 2


def test_a_vehicle_loses_the_bus_when_one_that_still_talks_to_it_stops_hearing_it():
    def heard(sender: str, made_at: int, heard_a_at: int) -> PredictionMessage:
        return replace(message(sender, made_at), heard=(("a", heard_a_at),))

    step, lost_after = 50, 10
    hears = {"b": heard("b", 49, 48), "c": heard("c", 49, 48)}
    assert not has_lost_bus("a", hears, step, lost_after)
    assert has_lost_bus("a", hears, step, lost_after, transmitting=False)  # its own radio: it knows
    deaf = dict(hears, c=heard("c", 49, 39))  # c talks, but has heard nothing of a since period 39
    assert has_lost_bus("a", deaf, step, lost_after)
    # c fell silent (its newest message is old): its old acknowledgement is no sign a is unheard
    quiet = dict(hears, c=heard("c", 44, 39))
    assert not has_lost_bus("a", quiet, step, lost_after)


def test_stale_predictions_are_inflated_by_the_distance_the_other_could_travel():
    spec = VehicleSpec()
    assert stale_inflation(1, spec, 0.1) == 0.0  # made in the previous period: fresh
    assert stale_inflation(4, spec, 0.1) == pytest.approx(3 * 0.1 * spec.v_max)


@pytest.mark.parametrize("seed", range(12))
def test_a_vehicle_that_lost_the_bus_stays_within_its_link_loss_reach(seed):
    # any inputs within the limits for lost_after + 1 periods, then braking as hard as the limits allow with
    # any steering: no corner of the body gets farther from where it was than link_loss_reach
    spec, tau, lost_after = VehicleSpec(), 0.1, int(np.random.default_rng(seed).integers(2, 12))
    rng = np.random.default_rng(seed)
    z = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi), rng.uniform(spec.v_min, spec.v_max),
                  rng.uniform(-spec.delta_max, spec.delta_max)])
    reach = link_loss_reach(float(z[3]), spec, tau, lost_after)
    start, farthest = body_corners(z[:3], spec), 0.0
    for period in range(400):
        if period <= lost_after:
            a = (rng.choice([-1.0, 1.0]) if rng.random() < 0.3 else np.sign(z[3] or 1)) * spec.a_max
        else:
            a = -np.sign(z[3]) * min(spec.a_max, abs(z[3]) / tau)
        omega = rng.uniform(-spec.omega_max, spec.omega_max)
        for _ in range(10):  # fine steps, speed and steering kept within their limits
            z = rk4(z, np.array([a, omega]), tau / 10, spec.wheelbase)
            z[3] = np.clip(z[3], spec.v_min, spec.v_max)
            z[4] = np.clip(z[4], -spec.delta_max, spec.delta_max)
            corners = body_corners(z[:3], spec)
            farthest = max(farthest, float(np.max(np.hypot(*(corners - start).T))))
        if period > lost_after and abs(z[3]) < 1e-9:
            break
    assert abs(z[3]) < 1e-9 and farthest <= reach


def test_a_message_older_than_lost_after_is_held_at_rest_within_its_reach():
    spec, tau = VehicleSpec(), 0.1
    states = np.array([[1.0 + 0.1 * k, 2.0, 0.0, 1.0, 0.0] for k in range(11)])
    sent = PredictionMessage("b", 0, 0.0, states)
    held, margin = held_prediction(sent, 5, spec, tau, lost_after=10)  # not yet known lost: shifted, grown
    np.testing.assert_array_equal(held, sent.shifted(5))
    assert margin == stale_inflation(5, spec, tau)
    reach = link_loss_reach(1.0, spec, tau, 10)
    old = int(np.ceil(reach / (spec.v_max * tau))) + 2
    held, margin = held_prediction(sent, old, spec, tau, lost_after=10)  # lost: at rest where it was
    assert margin == reach < stale_inflation(old, spec, tau)
    np.testing.assert_array_equal(held[:, :3], np.repeat(states[:1, :3], 11, axis=0))
    assert not held[:, 3].any()
    _, grown = held_prediction(sent, 1000, spec, tau, lost_after=None)  # no bus-loss rule: no bound
    assert grown == stale_inflation(1000, spec, tau)


@pytest.mark.parametrize("bad", [1, -3, 2.5, True, "10"])
def test_bad_lost_after_is_refused(bad):
    with pytest.raises(ConfigError, match="lost_after"):
        LinkConfig(lost_after=bad)


@pytest.mark.parametrize("settings, problem", [
    ({"drop_probability": -0.1}, "drop_probability"),
    ({"drop_probability": float("nan")}, "drop_probability"),
    ({"delay_periods": -1}, "delay_periods"), ({"delay_periods": 1.5}, "delay_periods"),
    ({"silent_from": float("inf")}, "silent_from"), ({"actuation_noise": (0.1,)}, "actuation_noise"),
    ({"state_noise": (0.1, 0.1, 0.1, 0.1, -1.0)}, "state_noise"),
    ({"state_noise": (0.1, 0.1, float("nan"), 0.1, 0.1)}, "state_noise"),
])
def test_bad_fault_settings_name_the_setting(settings, problem):
    with pytest.raises(FaultError, match=problem):
        FaultConfig(**settings)


def test_actuation_noise_is_seeded_zero_mean_and_of_the_given_size():
    scenario, _ = swap_scenario()
    faults = FaultConfig(actuation_noise=(0.2, 0.05), seed=1)
    runs = []
    for _ in range(2):
        plant = NoisyPlant(KinematicPlant(scenario), faults)
        plant.reset(np.stack([v.start.as_state() for v in scenario.vehicles]))
        runs.append(np.stack([plant.step(np.array([[0.5, 0.0], [0.5, 0.0]]), 0.1).final for _ in range(20)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    exact = KinematicPlant(scenario)
    exact.reset(np.stack([v.start.as_state() for v in scenario.vehicles]))
    clean = np.stack([exact.step(np.array([[0.5, 0.0], [0.5, 0.0]]), 0.1).final for _ in range(20)])
    speed_error = runs[0][:, :, 3] - clean[:, :, 3]
    assert 0 < np.abs(speed_error).max() < 0.2 * 0.1 * 20  # a random walk of 0.02 m/s steps
    assert not np.allclose(runs[0][:, :, 4], clean[:, :, 4])  # the steering rate is noisy too


def test_state_estimates_are_noisy_seeded_and_stay_within_the_physical_limits():
    spec = VehicleSpec()
    truth = np.array([[10.0, 10.0, 0.0, spec.v_max, spec.delta_max]] * 2000)
    estimator = StateEstimator(spec, FaultConfig(state_noise=(0.1, 0.1, 0.01, 0.1, 0.01), seed=5))
    noisy = estimator.measure(truth)
    assert np.std(noisy[:, 0] - truth[:, 0]) == pytest.approx(0.1, rel=0.1)
    assert noisy[:, 3].max() <= spec.v_max and noisy[:, 4].max() <= spec.delta_max
    again = StateEstimator(spec, FaultConfig(state_noise=(0.1, 0.1, 0.01, 0.1, 0.01), seed=5)).measure(truth)
    np.testing.assert_array_equal(noisy, again)
    np.testing.assert_array_equal(StateEstimator(spec, FaultConfig()).measure(truth), truth)


SHORT = MpcConfig(horizon=10)
LOOP = ClosedLoopConfig(max_time=3.0)


@pytest.fixture(scope="module")
def swap():
    scenario, refs = swap_scenario(lane_gap=1.85)
    return scenario, refs, run_closed_loop(scenario, refs, SHORT, LOOP, plant=KinematicPlant(scenario))


@pytest.mark.parametrize("faults", [
    FaultConfig(drop_probability=0.3, seed=1), FaultConfig(delay_periods=3),
    FaultConfig(silent_vehicle="b", silent_from=0.5),
    FaultConfig(actuation_noise=(0.1, 0.05), state_noise=(0.01, 0.01, 0.005, 0.02, 0.005), seed=3),
], ids=["drops", "delay", "silent", "noise"])
def test_the_closed_loop_runs_under_each_fault_reproducibly(faults, swap):
    scenario, refs, clean = swap
    faulty = run_closed_loop(scenario, refs, SHORT, LOOP, faults=faults, plant=KinematicPlant(scenario))
    if faults.communication:  # the controllers read stale predictions (apart, the states need not change)
        assert any(r.stale for r in faulty.records) and not any(r.stale for r in clean.records)
    else:
        assert not np.array_equal(faulty.states, clean.states)  # the fault changed the run
    again = run_closed_loop(scenario, refs, SHORT, LOOP, faults=faults, plant=KinematicPlant(scenario))
    np.testing.assert_array_equal(faulty.states, again.states)
    if faults.communication:
        counts = faulty.bus_counts
        assert counts["dropped"] + counts["silenced"] > 0 or faults.delay_periods
        assert any(r.stale for r in faulty.records)  # the controllers said they used old predictions
    else:
        assert faulty.bus_counts == {}


def test_a_silent_vehicle_brakes_to_rest_and_holds_once_it_lost_the_bus(swap):
    scenario, refs, _ = swap
    long = ClosedLoopConfig(max_time=4.0)
    silent = FaultConfig(silent_vehicle="b", silent_from=0.5)
    run = run_closed_loop(scenario, refs, SHORT, long, faults=silent, plant=KinematicPlant(scenario))
    lost = [(r.vehicle_id, r.step) for r in run.records if r.status == LINK_LOST_STATUS]
    # b's radio knows it cannot send from period 5 on; a, which b still hears, drives on
    assert lost == [("b", k) for k in range(5, len(run.times) - 1)]
    b = run.vehicle_ids.index("b")
    assert abs(run.states[b, -1, 3]) < 1e-9
    assert all(r.fallback and not r.success for r in run.records if r.status == LINK_LOST_STATUS)
    late = run_closed_loop(scenario, refs, SHORT, long, faults=FaultConfig(delay_periods=3),
                           plant=KinematicPlant(scenario))
    assert not any(r.status == LINK_LOST_STATUS for r in late.records)  # a late bus is not a lost one


def test_rlcr_run_takes_faults_and_records_them(tmp_path, capsys):
    import json
    import tomllib

    from rlcr.cli import main

    code = main(["run", "paper-2v", "--out", str(tmp_path), "--plant", "kinematic", "--strategy", "search",
                 "--max-time", "1", "--no-video", "--no-figures", "--no-progress", "--drop-probability",
                 "0.5", "--silent", "v2@0.5", "--actuation-noise", "0.05", "0.02", "--fault-seed", "3"])
    assert code in (0, 1) and "Traceback" not in capsys.readouterr().err
    faults = tomllib.loads((tmp_path / "config.toml").read_text())["faults"]
    assert faults["drop_probability"] == 0.5 and faults["silent_vehicle"] == "v2" and faults["seed"] == 3
    messages = json.loads((tmp_path / "metrics.json").read_text())["messages"]
    assert messages["dropped"] > 0 and messages["silenced"] > 0


def test_a_silent_vehicle_unknown_to_the_scenario_is_refused(swap):
    scenario, refs, _ = swap
    with pytest.raises(FaultError, match="silent_vehicle 'z'"):
        run_closed_loop(scenario, refs, SHORT, LOOP, faults=FaultConfig(silent_vehicle="z"),
                        plant=KinematicPlant(scenario))
