"""`rlcr run` end to end on paper-2v with a short horizon, on the kinematic and the MuJoCo plant."""

import json
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from rlcr.cli import main as cli_main
from rlcr.control.mpc_problem import MpcConfig
from rlcr.planning.reference import ReferenceConfig
from rlcr.run import RunConfig, RunError, metrics, run, write_run
from rlcr.run.files import load_references, load_solves, load_trajectories

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

QUICK = RunConfig(scenario="paper-2v", strategy="search", plant="kinematic", video=False, figures=False,
                  mpc=MpcConfig(horizon=12), reference=ReferenceConfig(elements_per_step=1, degree=3))


@pytest.fixture(scope="module")
def kinematic_outcome():
    return run(QUICK)


def test_paper_2v_resolves_on_the_kinematic_plant_with_safe_margins(kinematic_outcome):
    m = metrics(kinematic_outcome)
    assert m["success"] and m["status"] == "success"
    assert all(v["reached"] for v in m["vehicles"].values())
    d_min = kinematic_outcome.scenario.safety_distance
    assert m["min_distance_vehicle_vehicle_m"] >= d_min - 1e-3
    assert m["min_distance_vehicle_obstacle_m"] >= d_min - 1e-3
    assert m["contacts"] == 0 and m["intervals_below_d_min"] == 0
    # the search optimum with bodies kept apart (grid rule: 4, 5)
    assert m["strategy_lengths"] == {"v1": 5, "v2": 5}
    # the kinematic plant is the MPC's own model integrated finely: the one-period prediction error is tiny
    assert m["plant_model_mismatch_m"]["max"] < 0.01


def test_run_folder_holds_what_the_run_used_and_produced(tmp_path, kinematic_outcome):
    out = write_run(kinematic_outcome, tmp_path / "run")
    config = tomllib.loads((out / "config.toml").read_text())
    assert config["scenario"] == "paper-2v" and config["plant"] == "kinematic"
    assert config["mpc"]["horizon"] == 12
    assert [v["id"] for v in config["scenario_definition"]["vehicles"]] == ["v1", "v2"]
    tr = load_trajectories(out)
    assert tr.vehicles == ("v1", "v2") and tr.states.shape == (2, tr.t.shape[0], 5)
    assert tr.inputs.shape == (2, tr.t.shape[0], 2)
    np.testing.assert_allclose(tr.states[:, -1], kinematic_outcome.closed_loop.states[:, -1])
    refs = load_references(out / "references.npz")
    assert set(refs) == {"v1", "v2"}
    assert len(load_solves(out / "solves.csv")) == len(kinematic_outcome.closed_loop.records)
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["success"] is True and set(saved["solve_time_s"]) >= {"median", "p95", "p99", "max"}
    assert json.loads((out / "audit.json").read_text())["pairs"]
    assert json.loads((out / "strategy.json").read_text())["vehicles"]["v1"]["cells"][0] == [[8, 7], [9, 7]]


def test_cli_run_on_mujoco_writes_video_and_prints_the_summary(tmp_path, capsys):
    out = tmp_path / "mj"
    code = cli_main(["run", "paper-2v", "--out", str(out), "--plant", "mujoco", "--strategy", "search",
                     "--no-figures", "--no-progress", "--max-time", "4"])
    printed = capsys.readouterr().out
    assert code == 1  # 4 s are too short to arrive: a timeout, reported, with everything written
    assert "status: timeout" in printed and "contacts 0" in printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "mujoco" and m["status"] == "timeout" and m["contacts"] == 0
    assert m["min_distance_vehicle_vehicle_m"] >= 0.049
    import imageio.v2 as imageio

    with imageio.get_reader(out / "video.mp4") as reader:
        assert reader.count_frames() == 81  # 4 s at 20 frames/s, both ends included


def test_bad_run_settings_are_user_errors(tmp_path, capsys):
    with pytest.raises(RunError, match="unknown plant"):
        replace(QUICK, plant="gazebo")
    assert cli_main(["run", "nope", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert "no built-in scenario or file named 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("n, seed, needs", [
    (2, 20_000_006, "bodies kept apart, references that yield, one separating line per obstacle and period"),
    (3, 20_000_010, "a replan for v1, stuck at a spot entrance"),
    (3, 20_000_001, "a restart from the reference for v0, whose warm starts kept it at an aisle corner"),
])
def test_random_scenarios_that_used_to_fail_now_succeed(n, seed, needs):
    """Two of random-100's scenarios, default settings, kinematic plant: each failed before what `needs` says
    (deadlock, or an interval below d_min) and must now succeed with every interval at d_min or more."""
    name = f"random-{n}v-seed{seed}"
    outcome = run(RunConfig(scenario=name, strategy="search", plant="kinematic", video=False, figures=False))
    m = metrics(outcome)
    assert m["success"], (f"{name} ({needs}): {m['status']}, {m['intervals_below_d_min']} intervals below "
                          f"d_min")
    assert m["intervals_below_d_min"] == 0 and m["contacts"] == 0
