"""Injected faults: lost, late and missing predictions, actuation and state-estimation noise, their settings,
and a closed loop that runs under each of them."""

from __future__ import annotations

import numpy as np
import pytest
from dmpc_fixtures import swap_scenario

from rlcr.control.bus import Bus, PredictionMessage
from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.faults import (
    FaultConfig,
    FaultError,
    FaultyBus,
    NoisyPlant,
    StateEstimator,
    stale_inflation,
)
from rlcr.control.mpc_config import MpcConfig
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


def test_stale_predictions_are_inflated_by_the_distance_the_other_could_travel():
    spec = VehicleSpec()
    assert stale_inflation(1, spec, 0.1) == 0.0  # made in the previous period: fresh
    assert stale_inflation(4, spec, 0.1) == pytest.approx(3 * 0.1 * spec.v_max)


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
