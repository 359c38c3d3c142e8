"""Controllers end to end: a third-party controller through `rlcr run` and `rlcr eval` by module:attribute
and through an entry point of an installed package, misbehaving controllers recorded as faults with the audit
still run, a mixed fleet, `tracking` caught colliding by the audit, and `dmpc` reproducing pinned metrics of
paper-2v (tests/data/paper-2v-kinematic-dmpc.json, renewed only when the MPC is meant to change)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import run_cli

from rlcr.control.closed_loop import ClosedLoopConfig
from rlcr.control.mpc_config import MpcConfig
from rlcr.planning.reference import ReferenceConfig
from rlcr.run import RunConfig, metrics, run, write_run
from rlcr.run.files import load_solves

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

TESTS = Path(__file__).parent
ROOT = TESTS.parent
RLCR = Path(sys.executable).parent / "rlcr"
QUICK = RunConfig(scenario="paper-2v", strategy="search", plant="kinematic", video=False, figures=False,
                  mpc=MpcConfig(horizon=8), reference=ReferenceConfig(elements_per_step=1, degree=3),
                  closed_loop=ClosedLoopConfig(max_time=3.0))
QUICK_TOML = """
scenario = "paper-2v"
strategy = "search"
plant = "kinematic"
figures = false
[mpc]
horizon = 8
[reference]
elements_per_step = 1
degree = 3
[closed_loop]
max_time = 3.0
"""


def _cli(args: list[str], cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    environment = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([str(RLCR), *args], cwd=cwd, env=environment, capture_output=True, text=True,
                          timeout=900, check=False)


def test_a_controller_of_the_current_folder_runs_through_rlcr_run_by_module_and_attribute(tmp_path):
    (tmp_path / "quick.toml").write_text(QUICK_TOML)
    done = _cli(["run", "--config", str(tmp_path / "quick.toml"), "--controller",
                 "v1=thirdparty_controllers:follower", "--no-video", "--no-progress", "--out",
                 str(tmp_path / "run")], cwd=TESTS)
    assert done.returncode in (0, 1), done.stderr
    assert "controller v1=thirdparty_controllers:follower,*=dmpc: faults 0" in done.stdout
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["controller"] == "v1=thirdparty_controllers:follower,*=dmpc"
    assert m["vehicles"]["v1"]["controller"] == "thirdparty_controllers:follower"
    assert m["vehicles"]["v2"]["controller"] == "dmpc"
    assert m["controller_faults"] == 0 and m["first_controller_fault"] is None and m["real_time_factor"] > 0
    entries = load_solves(tmp_path / "run")
    assert {e.controller for e in entries} == {"thirdparty_controllers:follower", "dmpc"}
    assert not (tmp_path / "run" / "controller_fault.txt").exists()


def test_an_installed_package_s_entry_point_names_a_controller(tmp_path):
    target = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
                          "--no-build-isolation", "--target", str(target),
                          str(TESTS / "data" / "rlcr_test_controller")],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path, check=False)
    assert pip.returncode == 0, pip.stderr
    (tmp_path / "quick.toml").write_text(QUICK_TOML)
    done = _cli(["run", "--config", str(tmp_path / "quick.toml"), "--controller", "v2=test-brake",
                 "--no-video", "--no-progress", "--out", str(tmp_path / "run")], cwd=tmp_path,
                env={"PYTHONPATH": str(target)})
    assert done.returncode in (0, 1), done.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["vehicles"]["v2"]["controller"] == "test-brake" and m["controller_faults"] == 0
    # without the package on the path the name is unknown: one line, nothing run
    gone = _cli(["run", "--config", str(tmp_path / "quick.toml"), "--controller", "test-brake", "--no-video",
                 "--out", str(tmp_path / "other")], cwd=tmp_path)
    assert gone.returncode == 2 and gone.stderr.strip().count("\n") == 0
    assert "unknown controller 'test-brake'" in gone.stderr and not (tmp_path / "other").exists()


def test_misbehaving_controllers_are_recorded_faults_and_the_run_goes_on_to_its_audit(tmp_path):
    outcome = run(replace(QUICK, controller=("v1=thirdparty_controllers:raising,"
                                             "v2=thirdparty_controllers:nan")))
    m = metrics(outcome)
    periods = len(outcome.closed_loop.times) - 1
    assert m["controller_faults"] == 2 * periods and m["vehicles"]["v1"]["controller_faults"] == periods
    assert m["first_controller_fault"].startswith("vehicle v1, period 0, controller "
                                                  "thirdparty_controllers:raising: step() raised")
    assert outcome.audit.pairs and m["min_distance_vehicle_vehicle_m"] is not None  # audited
    out = write_run(outcome, tmp_path / "run")
    text = (out / "controller_fault.txt").read_text()
    assert "ZeroDivisionError" in text and "Traceback (most recent call last)" in text
    faults = {e.fault.split(":")[0] for e in load_solves(out)}
    assert faults == {"step() raised ZeroDivisionError", "the input is not finite"}
    outcome = run(replace(QUICK, controller=("v1=thirdparty_controllers:wrong_shape,"
                                             "v2=thirdparty_controllers:too_strong")))
    records = outcome.closed_loop.records
    assert all(r.fault.startswith("the input has shape (3,)") for r in records if r.vehicle_id == "v1")
    assert all("outside the limits" in r.fault for r in records if r.vehicle_id == "v2")
    assert outcome.audit.pairs


def test_rlcr_eval_compares_controllers_side_by_side(tmp_path, capsys):
    suite = tmp_path / "cmp.toml"
    suite.write_text("""
name = "cmp"
[scenarios]
names = ["paper-2v"]
[run]
plant = "kinematic"
strategy = "search"
[mpc]
horizon = 8
[reference]
elements_per_step = 1
degree = 3
[closed_loop]
max_time = 2.0
""")
    compared = "dmpc,thirdparty_controllers:follower,v1=replay;*=dmpc"
    code, _, err = run_cli(["eval", suite, "--controllers", compared, "--out", tmp_path / "report",
                            "--no-progress"], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    compared = summary["controllers"]
    assert list(compared) == ["dmpc", "thirdparty_controllers:follower", "v1=replay,*=dmpc"]
    for figures in compared.values():
        assert figures["scenarios"] == figures["completed"] == 1
        assert set(figures) >= {"success_rate", "collisions", "intervals_below_d_min", "contacts",
                                "min_distance_vehicle_vehicle_m", "min_distance_vehicle_obstacle_m",
                                "time_to_goal_s", "solve_time_s", "deadline_misses", "controller_faults",
                                "real_time_factor"}
    markdown = (tmp_path / "report" / "summary.md").read_text()
    assert "## Controllers" in markdown and "| `thirdparty_controllers:follower` |" in markdown
    assert (tmp_path / "report" / "plots" / "controllers.png").is_file()
    rows = (tmp_path / "report" / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("key,controller,") and rows[1].startswith("paper-2v@dmpc,dmpc,")


def test_the_audit_catches_tracking_where_the_references_alone_collide():
    # the paper's references each solved alone (no yield_to_earlier): only coordination keeps them apart
    config = RunConfig(scenario="paper-4v", plant="kinematic", controller="tracking", video=False,
                       figures=False, reference=ReferenceConfig(yield_to_earlier=False))
    outcome = run(config)
    m = metrics(outcome)
    assert not outcome.success and not m["success"]
    assert m["min_distance_vehicle_vehicle_m"] < 0 and m["intervals_below_d_min"] > 0
    assert any(p.min_distance < 0 for p in outcome.audit.pairs)
    assert m["controller_faults"] == 0


def test_dmpc_reproduces_the_pinned_paper_2v_metrics():
    before = json.loads((TESTS / "data" / "paper-2v-kinematic-dmpc.json").read_text())["metrics"]
    now = metrics(run(RunConfig(scenario="paper-2v", plant="kinematic", video=False, figures=False)))
    assert now["controller"] == "dmpc" and now["controller_faults"] == 0
    now["solve_time_s"] = {"count": now["solve_time_s"]["count"]}
    for v in now["vehicles"].values():
        assert v.pop("controller") == "dmpc" and v.pop("controller_faults") == 0
        v.pop("deadline_misses")
        v.pop("reference_solve_s")
    for key in ("timings_s", "controller", "controller_faults", "first_controller_fault", "deadline_misses",
                "real_time_factor"):
        now.pop(key)
    assert _close(now, before), (now, before)


def _close(a, b) -> bool:
    """Equal, floats to within 1e-9 relative (the same solves, printed and read back)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b
