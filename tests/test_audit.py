"""The audit: staged overlaps are caught by FCL and MuJoCo alike; the two engines agree; files round-trip."""

import mujoco
import numpy as np
import pytest

import rlcr.audit as audit_module
from rlcr.audit import Audit, EngineDisagreement, audit, densify
from rlcr.cli import main
from rlcr.core.geometry import body_corners, polygon_distance
from rlcr.core.trajectory import Trajectories
from rlcr.core.userfiles import RunFileError
from rlcr.run.files import audit_run_dir, load_trajectories, save_run_scenario, save_trajectories
from rlcr.scenario import load_scenario
from rlcr.sim.mjcf import VehiclePhysics
from rlcr.sim.mujoco_plant import MujocoPlant, MujocoWorld


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-2v")


def static_run(states: np.ndarray, duration: float = 0.5,
               period: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Vehicles standing at states (V, 5), sampled at the control steps only (the audit densifies)."""
    t = np.arange(0.0, duration + 1e-9, period)
    return t, np.repeat(states[:, None, :], len(t), axis=1)


def test_two_overlapping_vehicles_are_caught(scenario):
    a, b = scenario.vehicle_ids
    # bumpers 0.3 m into each other
    states = np.array([[12.0, 17.5, 0.0, 0.0, 0.0], [15.0, 17.9, 0.2, 0.0, 0.0]])
    expected = polygon_distance(body_corners(states[0], scenario.vehicle),
                                body_corners(states[1], scenario.vehicle))
    t, traj = static_run(states)
    result = audit(t, traj, (a, b), scenario, control_period=0.1)
    pair = next(p for p in result.pairs if p.kind == "vehicle-vehicle")
    assert expected < 0
    assert pair.min_distance == pytest.approx(expected, abs=1e-9)
    assert [(i.start, i.end) for i in pair.below_d_min] == [(0.0, pytest.approx(0.5))]
    assert pair.contact_samples == result.n_samples
    assert result.n_samples == 51  # 10 samples per control period
    assert not result.ok and result.min_vehicle_vehicle < 0


def test_vehicle_driven_into_a_parked_row_is_caught_by_plant_and_audit(scenario):
    plant = MujocoPlant(scenario)
    # the first faces south
    start = np.array([[11.25, 18.75, -np.pi / 2, 0.0, 0.0], [23.75, 18.75, np.pi, 0.0, 0.0]])
    plant.reset(start)
    times, samples, contacts = [0.0], [plant.states], {}
    for _ in range(25):
        step = plant.step(np.array([[1.5, 0.0], [0.0, 0.0]]), 0.1)
        times += list(step.times)
        samples += list(step.states)
        for pair, n in step.contacts.items():
            contacts[pair] = contacts.get(pair, 0) + n
    row = "bottom row, spots 1-5"
    first = scenario.vehicle_ids[0]
    assert contacts.get((first, row), 0) > 0
    result = audit(np.array(times), np.stack(samples, axis=1), scenario.vehicle_ids, scenario, 0.1, contacts)
    pair = next(p for p in result.pairs if (p.first, p.second) == (first, row))
    assert pair.min_distance < 0 and pair.below_d_min and pair.contact_samples > 0
    assert pair.plant_contacts == contacts[(first, row)]
    assert pair.below_d_min[0].start < 2.0  # 1.7 m to the row at 1.5 m/s^2: contact after about 1.5 s
    others = [p for p in result.pairs if (p.first, p.second) != (first, row)]
    assert all(not p.below_d_min and p.contact_samples == 0 for p in others)


def test_fcl_and_mujoco_agree_on_random_poses(scenario):
    """Random and axis-aligned poses (the parallel-face case FCL's GJK gets wrong), with the exact
    polygon distance as a third opinion."""
    rng = np.random.default_rng(7)
    n = 200
    states = np.zeros((2, n, 5))
    states[:, :, 0] = rng.uniform(9, 14, (2, n))
    states[:, :, 1] = rng.uniform(15.5, 19.5, (2, n))
    states[:, :, 2] = np.where(rng.random((2, n)) < 0.5, rng.integers(0, 4, (2, n)) * np.pi / 2,
                               rng.uniform(-np.pi, np.pi, (2, n)))
    t = np.arange(n) * 0.01
    result = audit(t, states, scenario.vehicle_ids, scenario, control_period=0.1)
    assert result.engine_max_disagreement <= 1e-6
    exact = [polygon_distance(body_corners(states[0, k], scenario.vehicle),
                              body_corners(states[1, k], scenario.vehicle))
             for k in range(n)]
    pair = next(p for p in result.pairs if p.kind == "vehicle-vehicle")
    # deeper overlaps than the box height are measured vertically
    height = VehiclePhysics().collision_height
    assert pair.min_distance == pytest.approx(max(min(exact), -height), abs=1e-9)
    assert sum(d < 0 for d in exact) > 20 and sum(d > 0 for d in exact) > 20  # both regimes exercised
    # the boxes are as tall as the plant's physics says (RunConfig.physics), not a setting of the audit's
    low = audit(t, states, scenario.vehicle_ids, scenario, 0.1, physics=VehiclePhysics(collision_height=0.5))
    low_pair = next(p for p in low.pairs if p.kind == "vehicle-vehicle")
    assert low_pair.min_distance == pytest.approx(max(min(exact), -0.5), abs=1e-9)


def test_mj_geom_distance_matches_exact_distance_for_aligned_cars(scenario):
    world = MujocoWorld(scenario)
    states = np.array([[10.0, 17.5, np.pi / 2], [10.0, 25.0, np.pi / 2]])  # one behind the other, 3.6 m apart
    world.set_poses(states)
    d = mujoco.mj_geomDistance(world.model, world.data, world.collision_geoms[0], world.collision_geoms[1],
                               50.0, None)
    assert d == pytest.approx(3.6, abs=1e-9)
    t, traj = static_run(np.column_stack([states, np.zeros((2, 2))]), duration=0.1)
    vv = next(p for p in audit(t, traj, scenario.vehicle_ids, scenario, 0.1).pairs
              if p.kind == "vehicle-vehicle")
    assert vv.min_distance == pytest.approx(3.6, abs=1e-9)


def test_a_disagreement_between_the_engines_is_an_error(scenario, monkeypatch):
    t, traj = static_run(np.stack([v.start.as_state() for v in scenario.vehicles]), duration=0.1)
    real = mujoco.mj_geomDistance

    class Skewed:
        def __getattr__(self, name):
            return getattr(mujoco, name)

        @staticmethod
        def mj_geomDistance(*args):
            return real(*args) + 1e-4

    monkeypatch.setattr(audit_module, "mujoco", Skewed())
    with pytest.raises(EngineDisagreement, match="FCL says"):
        audit(t, traj, scenario.vehicle_ids, scenario, 0.1)


def test_engines_that_both_see_an_overlap_agree_whatever_depth_each_measures(scenario, monkeypatch):
    states = np.array([[10.0, 17.5, 0.0, 0.0, 0.0], [12.0, 17.5, 0.0, 0.0, 0.0]])  # 1.9 m overlap along x
    t, traj = static_run(states, duration=0.1)
    real = mujoco.mj_geomDistance

    class DeeperOverlaps:
        def __getattr__(self, name):
            return getattr(mujoco, name)

        @staticmethod
        def mj_geomDistance(*args):
            d = real(*args)
            return 1.05 * d if d < 0 else d  # another EPA's depth: 5 % off

    monkeypatch.setattr(audit_module, "mujoco", DeeperOverlaps())
    pair = next(p for p in audit(t, traj, scenario.vehicle_ids, scenario, 0.1).pairs
                if p.kind == "vehicle-vehicle")
    assert pair.min_distance < 0  # a collision, reported by FCL's depth


def test_densify_adds_samples_between_control_steps():
    t = np.array([0.0, 0.1, 0.2])
    states = np.zeros((1, 3, 5))
    states[0, :, 0] = [0.0, 1.0, 2.0]
    states[0, :, 2] = [3.0, -3.0, 3.0]  # crosses the +-pi cut: interpolate the short way
    fine_t, fine = densify(t, states, 0.01)
    assert len(fine_t) == 21
    np.testing.assert_allclose(fine[0, :, 0], np.linspace(0, 2, 21), atol=1e-12)
    assert np.all(np.abs(np.diff(fine[0, :, 2])) < 0.05)


def test_audit_json_round_trip(scenario, tmp_path):
    t, traj = static_run(np.stack([v.start.as_state() for v in scenario.vehicles]))
    result = audit(t, traj, scenario.vehicle_ids, scenario, 0.1)
    assert result.ok
    assert Audit.read(result.write(tmp_path / "audit.json")) == result


def test_rlcr_audit_recomputes_a_saved_run(scenario, tmp_path):
    states = np.array([[12.0, 17.5, 0.0, 0.0, 0.0], [15.0, 17.9, 0.2, 0.0, 0.0]])
    t, traj = static_run(states)
    save_trajectories(Trajectories(t, traj, np.zeros((2, len(t), 2)), scenario.vehicle_ids, 0.1), tmp_path)
    save_run_scenario(scenario, tmp_path)
    assert load_trajectories(tmp_path).contacts == {}
    assert main(["audit", str(tmp_path)]) == 1  # not ok: the vehicles overlap
    written = Audit.read(tmp_path / "audit.json")
    assert written == audit_run_dir(tmp_path)
    assert written.min_vehicle_vehicle < 0


def test_rlcr_audit_uses_the_runs_own_audit_and_physics_settings(scenario, tmp_path):
    t, traj = static_run(np.stack([v.start.as_state() for v in scenario.vehicles]))
    inputs = np.zeros((len(traj), len(t), 2))
    save_trajectories(Trajectories(t, traj, inputs, scenario.vehicle_ids, 0.1), tmp_path)
    save_run_scenario(scenario, tmp_path)
    config = tmp_path / "config.toml"
    config.write_text("[audit]\nengine_tolerance = 1e-5\n[physics]\ncollision_height = 2.0\n",
                      encoding="utf-8")
    assert audit_run_dir(tmp_path).engine_tolerance == 1e-5
    config.write_text("[physics]\ncollision_height = \"tall\"\n", encoding="utf-8")
    with pytest.raises(RunFileError, match=r"\[physics\] collision_height must be a number"):
        audit_run_dir(tmp_path)


def test_trajectory_files_reject_bad_shapes(scenario, tmp_path):
    with pytest.raises(RunFileError, match="states must have shape"):
        Trajectories(np.arange(3.0), np.zeros((2, 4, 5)), np.zeros((2, 3, 2)), scenario.vehicle_ids, 0.1)
    tr = Trajectories(np.arange(3.0), np.zeros((2, 3, 5)), np.zeros((2, 3, 2)), scenario.vehicle_ids, 0.1,
                      {(scenario.vehicle_ids[0], scenario.vehicle_ids[1]): 4})
    assert load_trajectories(save_trajectories(tr, tmp_path)).contacts == tr.contacts
    assert main(["audit", str(tmp_path / "missing")]) == 2
