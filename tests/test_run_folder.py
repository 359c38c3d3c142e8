"""Run folders and the user's files: strict JSON, the --out rule, whole-or-nothing writes, locks, hostile run
files for `rlcr audit`, and an unusable MUJOCO_GL.

One real run (a one-vehicle scenario on the kinematic plant, no video) is shared; everything else writes small
folders by hand, so the module takes seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error

from rlcr.audit import Audit
from rlcr.cli import main
from rlcr.core.trajectory import Trajectories
from rlcr.core.userfiles import RunFileError, json_text
from rlcr.run import files as runfiles
from rlcr.run.files import (
    RUN_MARKER,
    SUITE_MARKER,
    FolderLock,
    RunFolderError,
    RunFolderWriter,
    SuiteFolder,
    folder_kind,
    save_run_scenario,
    save_trajectories,
)
from rlcr.scenario import load_scenario, random_scenario, save_scenario
from rlcr.sim import render

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

SUITE = """name = "tiny"
[scenarios]
names = ["paper-2v"]
[run]
plant = "kinematic"
strategy = "search"
"""


def strict(path: Path):
    """Parse a JSON file as strict JSON: NaN and Infinity fail."""
    def refuse(name):
        raise AssertionError(f"{path} holds {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


# ---------------------------------------------------------------- one real run


@pytest.fixture(scope="module")
def one_vehicle_run(tmp_path_factory):
    """`rlcr run` of a one-vehicle scenario: there is no vehicle-vehicle pair, so that distance is
    undefined."""
    folder = tmp_path_factory.mktemp("one")
    scenario = save_scenario(random_scenario(1, 5), folder / "s.toml")
    out = folder / "run"
    code = main(["run", str(scenario), "--out", str(out), "--plant", "kinematic", "--strategy", "search",
                 "--no-video", "--no-figures", "--no-progress"])
    return scenario, out, code


def test_a_one_vehicle_run_writes_strict_json_and_reads_it_back(one_vehicle_run, capsys):
    _, out, code = one_vehicle_run
    assert code in (0, 1)
    for name in ("config.toml", "scenario.toml", "strategy.json", "references.npz", "trajectories.npz",
                 "solves.csv", "audit.json", "metrics.json", RUN_MARKER):
        assert (out / name).is_file(), name
    audit_doc, metrics_doc = strict(out / "audit.json"), strict(out / "metrics.json")
    assert audit_doc["min_vehicle_vehicle"] is None and metrics_doc["min_distance_vehicle_vehicle_m"] is None
    assert metrics_doc["min_distance_vehicle_obstacle_m"] > 0
    audit = Audit.read(out / "audit.json")
    assert audit.min_vehicle_vehicle == float("inf") and audit.pairs
    assert "vehicle-vehicle - (no such pair)" in audit.summary()
    assert main(["audit", str(out), "--out", str(out.parent / "again.json")]) == 0
    assert Audit.read(out.parent / "again.json") == audit
    (out / "audit.json").write_text("spoilt")  # a run folder's own audit.json is rlcr's to replace
    assert main(["audit", str(out)]) == 0 and Audit.read(out / "audit.json") == audit
    assert not list(out.parent.glob(".run.*"))  # no temporary sibling or lock file left behind
    capsys.readouterr()


def test_json_text_is_strict_and_writes_none_for_non_finite_numbers():
    text = json_text({"a": float("inf"), "b": np.float64("nan"), "c": np.int64(3), "d": (1.5, -float("inf"))})
    assert json.loads(text) == {"a": None, "b": None, "c": 3, "d": [1.5, None]}


def test_a_second_run_into_a_run_folder_needs_overwrite_and_then_replaces_it_whole(one_vehicle_run, capsys):
    scenario, out, _ = one_vehicle_run
    stray = out / "notes.txt"
    stray.write_text("mine")
    before = (out / "metrics.json").read_bytes()
    argv = ["run", str(scenario), "--out", str(out), "--plant", "kinematic", "--strategy", "search",
            "--no-video", "--no-figures", "--no-progress"]
    capsys.readouterr()
    assert_one_line_error(main(argv), capsys.readouterr().err, "holds a run already", "--overwrite",
                          exit_code=2)
    assert stray.exists() and (out / "metrics.json").read_bytes() == before  # refused before any work
    assert main([*argv, "--overwrite"]) in (0, 1)
    assert not stray.exists() and (out / RUN_MARKER).is_file() and strict(out / "metrics.json")


def test_run_refuses_a_folder_that_is_not_an_rlcr_run_folder(tmp_path, capsys):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_bytes(b"\xff\xd8")
    suite = tmp_path / "suite"
    with SuiteFolder(suite):
        pass
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for target, phrase in ((other, "not an rlcr run folder"), (suite, "a suite's report folder"),
                           (a_file, "is a file")):
        for extra in ([], ["--overwrite"]):
            code = main(["run", "paper-2v", "--out", str(target), "--no-video", "--no-progress", *extra])
            assert_one_line_error(code, capsys.readouterr().err, str(target), phrase, exit_code=2)
    assert (other / "cat.jpg").read_bytes() == b"\xff\xd8" and a_file.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "photos", "suite"]


# ---------------------------------------------------------------- whole or nothing


def write_folder(target: Path, text: str, overwrite: bool = False) -> Path:
    with RunFolderWriter(target, overwrite) as writer:
        (writer.folder / "metrics.json").write_text(text)
    return writer.target


def test_the_folder_rule_missing_empty_run_other(tmp_path):
    assert folder_kind(tmp_path / "new") == "missing"
    write_folder(tmp_path / "new", "1")
    assert folder_kind(tmp_path / "new") == "run" and (tmp_path / "new" / "metrics.json").read_text() == "1"
    (tmp_path / "empty").mkdir()
    write_folder(tmp_path / "empty", "2")
    assert (tmp_path / "empty" / "metrics.json").read_text() == "2"
    with pytest.raises(RunFolderError, match="holds a run already"):
        write_folder(tmp_path / "new", "3")
    write_folder(tmp_path / "new", "3", overwrite=True)
    assert (tmp_path / "new" / "metrics.json").read_text() == "3"
    (tmp_path / "legacy").mkdir()  # a run folder written before the marker: config.toml of rlcr's
    (tmp_path / "legacy" / "config.toml").write_text('rlcr_version = "0.1"\n'
                                                     '[scenario_definition]\nname = "x"\n')
    assert folder_kind(tmp_path / "legacy") == "run"
    (tmp_path / "legacy" / "config.toml").write_text('name = "not rlcr"\n')
    assert folder_kind(tmp_path / "legacy") == "other"
    with pytest.raises(RunFolderError, match="not an rlcr run folder"):
        write_folder(tmp_path / "legacy", "4", overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "legacy", "new"]


def test_a_failure_mid_write_leaves_the_old_run_intact_and_no_leftovers(tmp_path):
    target = write_folder(tmp_path / "run", "old")
    with (pytest.raises(RuntimeError, match="solver crashed"),
          RunFolderWriter(target, overwrite=True) as writer):
        (writer.folder / "metrics.json").write_text("new, half")
        raise RuntimeError("solver crashed")
    assert (target / "metrics.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


KILLED_WRITER = """
import os, sys
from rlcr.run.files import RunFolderWriter
writer = RunFolderWriter(sys.argv[1], overwrite=True).__enter__()
(writer.folder / "metrics.json").write_text("new, half")
os._exit(9)  # killed mid-write: no clean-up runs
"""


def test_a_killed_writer_leaves_the_old_run_and_the_next_writer_clears_its_leftovers(tmp_path):
    target = write_folder(tmp_path / "run", "old")
    subprocess.run([sys.executable, "-c", KILLED_WRITER, str(target)], check=False, timeout=60)
    assert (target / "metrics.json").read_text() == "old"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "run"]
    # the half-written sibling, not under the run's name
    assert any(".rlcr-new-" in name for name in leftovers)
    # the lock died with the process; the leftovers are cleared
    write_folder(target, "newer", overwrite=True)
    assert (target / "metrics.json").read_text() == "newer"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_writer_killed_between_its_two_renames_gets_the_old_run_back(tmp_path):
    target = write_folder(tmp_path / "run", "old")
    os.rename(target, tmp_path / ".run.rlcr-old-12345")  # moved aside, the new one never arrived
    with pytest.raises(RunFolderError, match="holds a run already"):
        write_folder(target, "new")
    assert (target / "metrics.json").read_text() == "old"


def test_two_writers_of_one_folder_do_not_interleave(tmp_path, capsys):
    target = tmp_path / "run"
    with RunFolderWriter(target) as writer:
        with pytest.raises(RunFolderError, match=rf"being written by another rlcr run \(pid {os.getpid()}\)"):
            write_folder(target, "second")
        code = main(["run", "paper-2v", "--out", str(target), "--no-video", "--no-progress"])
        assert_one_line_error(code, capsys.readouterr().err, f"{target} is being written by another rlcr run",
                              exit_code=2)
        code = main(["eval", "paper", "--out", str(target), "--no-progress"])
        assert_one_line_error(code, capsys.readouterr().err, "being written by another rlcr run", exit_code=2)
        (writer.folder / "metrics.json").write_text("first")
    assert (target / "metrics.json").read_text() == "first"
    with FolderLock(tmp_path / "suite", "eval"), pytest.raises(RunFolderError, match="by another rlcr eval"):
        SuiteFolder(tmp_path / "suite").__enter__()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # lock files are removed on release


def test_eval_refuses_a_folder_that_is_not_a_suite_folder_and_resumes_its_own(tmp_path, capsys):
    suite = tmp_path / "tiny.toml"
    suite.write_text(SUITE)
    other = tmp_path / "other"
    other.mkdir()
    (other / "thesis.tex").write_text("x")
    run_folder = write_folder(tmp_path / "run", "1")
    for target, phrase in ((other, "not an rlcr suite folder"), (run_folder, "a run folder")):
        code = main(["eval", str(suite), "--out", str(target), "--no-progress"])
        assert_one_line_error(code, capsys.readouterr().err, str(target), phrase, exit_code=2)
    assert sorted(p.name for p in other.iterdir()) == ["thesis.tex"]
    with SuiteFolder(tmp_path / "report") as folder:
        (folder / "results").mkdir()
    assert (tmp_path / "report" / SUITE_MARKER).is_file() and folder_kind(tmp_path / "report") == "suite"
    # its own folder is kept as it is: its results/ make a rerun resume
    with SuiteFolder(tmp_path / "report"):
        assert (tmp_path / "report" / "results").is_dir()


# ---------------------------------------------------------------- hostile run files for `rlcr audit`


@pytest.fixture()
def small_run(tmp_path):
    """A run folder with what `rlcr audit` reads: two vehicles standing apart for half a second."""
    scenario = load_scenario("paper-2v")
    t = np.arange(0.0, 0.5 + 1e-9, 0.1)
    states = np.repeat(np.stack([v.start.as_state() for v in scenario.vehicles])[:, None, :], len(t), axis=1)
    folder = tmp_path / "run"
    folder.mkdir()
    save_trajectories(Trajectories(t, states, np.zeros((2, len(t), 2)), scenario.vehicle_ids, 0.1), folder)
    save_run_scenario(scenario, folder)
    assert main(["audit", str(folder)]) == 0
    return folder


def garbage(path: Path) -> None:
    path.write_bytes(bytes(range(256)) * 4)


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])


def empty(path: Path) -> None:
    path.write_bytes(b"")


def missing(path: Path) -> None:
    path.unlink()


def a_folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def a_fifo(path: Path) -> None:
    path.unlink()
    os.mkfifo(path)


@pytest.mark.parametrize("name", ["trajectories.npz", "scenario.toml"])
@pytest.mark.parametrize("spoil", [missing, empty, truncate, garbage, a_folder, a_fifo])
def test_audit_of_a_spoilt_run_file_is_a_one_line_error(small_run, name, spoil, capsys):
    spoil(small_run / name)
    capsys.readouterr()
    assert_one_line_error(main(["audit", str(small_run)]), capsys.readouterr().err, name)


def rewrite_npz(path: Path, **changes) -> None:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data}
    arrays.update(changes)
    np.savez_compressed(path, **arrays)


@pytest.mark.parametrize("changes, phrase", [
    ({"vehicles": np.array(["v1", "v9"])}, "v9"),
    ({"vehicles": np.array(["v1", "v1"])}, "unique"),
    ({"states": np.zeros((2, 3, 5))}, "states must have shape"),
    ({"states": np.full((2, 6, 5), 1e300)}, "within"),
    ({"t": np.array(["a"] * 6)}, "real numbers"),
    ({"control_period": np.float64(1e-12)}, "samples an audit checks"),
    ({"control_period": np.array("x")}, "control_period"),
    ({"contact_pairs": np.array([["v1", "a wall"]]), "contact_counts": np.array([3])}, "unknown pairs"),
    ({"contact_counts": np.array([1.5])}, "contact"),
])
def test_audit_of_trajectories_that_do_not_fit_is_a_one_line_error(small_run, changes, phrase, capsys):
    rewrite_npz(small_run / "trajectories.npz", **changes)
    capsys.readouterr()
    assert_one_line_error(main(["audit", str(small_run)]), capsys.readouterr().err, phrase)


def test_audit_refuses_an_npz_that_unpacks_too_large(small_run, monkeypatch, capsys):
    with zipfile.ZipFile(small_run / "trajectories.npz") as archive:
        unpacked = sum(m.file_size for m in archive.infolist())
    monkeypatch.setattr(runfiles, "MAX_NPZ_UNPACKED_BYTES", unpacked - 1)  # as a zip bomb would exceed it
    capsys.readouterr()
    assert_one_line_error(main(["audit", str(small_run)]), capsys.readouterr().err, "trajectories.npz",
                          "unpack")


def test_audit_of_an_invalid_scenario_names_the_problem(small_run, capsys):
    (small_run / "scenario.toml").write_text('name = "x"\nsafety_distance = "far"\n')
    capsys.readouterr()
    assert_one_line_error(main(["audit", str(small_run)]), capsys.readouterr().err, "scenario.toml")


def test_audit_out_writes_only_that_file_and_never_over_another_kind_of_file(small_run, tmp_path, capsys):
    before = (small_run / "audit.json").read_bytes()
    (small_run / "audit.json").unlink()
    out = tmp_path / "elsewhere.json"
    assert main(["audit", str(small_run), "--out", str(out)]) == 0
    assert Audit.read(out).pairs and not (small_run / "audit.json").exists()
    assert main(["audit", str(small_run), "--out", str(out)]) == 0  # an earlier audit is replaced
    assert strict(out) == json.loads(before)
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": true}')
    capsys.readouterr()
    for target, phrase in ((notes, "not an audit JSON of rlcr's"),
                           (tmp_path / "a.txt", "must be a .json file"),
                           (tmp_path / "no" / "a.json", "does not exist")):
        assert_one_line_error(main(["audit", str(small_run), "--out", str(target)]), capsys.readouterr().err,
                              phrase)
    assert notes.read_text() == '{"mine": true}'


def test_audit_json_that_is_not_an_audit_is_a_run_file_error(tmp_path):
    path = tmp_path / "audit.json"
    for text in ("{", "[]", '{"scenario": "x"}', '{"scenario": "x", "d_min": NaN}'):
        path.write_text(text)
        with pytest.raises(RunFileError, match="audit"):
            Audit.read(path)


# ---------------------------------------------------------------- MUJOCO_GL


def rlcr_subprocess(args, env_changes, cwd):
    env = {**os.environ, **env_changes, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "rlcr.cli", *args], env=env, capture_output=True, text=True,
                          timeout=300, cwd=cwd, check=False)


def test_a_mujoco_gl_that_mujoco_does_not_know_is_a_one_line_error_before_any_work(tmp_path):
    # a subprocess: mujoco reads MUJOCO_GL once, when it is first imported
    for args in (["run", "paper-2v", "--out", str(tmp_path / "r"), "--no-video", "--no-progress"],
                 ["audit", str(tmp_path)]):
        proc = rlcr_subprocess(args, {"MUJOCO_GL": "bogus"}, tmp_path)
        assert_one_line_error(proc.returncode, proc.stderr, "MUJOCO_GL=bogus", exit_code=2)
    assert not (tmp_path / "r").exists()


@pytest.fixture()
def only_egl_works(monkeypatch):
    monkeypatch.setattr(render, "probe_backend",
                        lambda backend: None if backend == "egl" else "libOSMesa missing")
    render.gl_backend.cache_clear()
    yield
    render.gl_backend.cache_clear()


@pytest.mark.parametrize("value, phrase", [
    ("glx", "MUJOCO_GL=glx: rlcr renders videos off-screen"),
    ("osmesa", "MUJOCO_GL=osmesa does not work here (libOSMesa missing)"),
])
def test_a_mujoco_gl_that_cannot_render_is_a_one_line_error_naming_what_works(value, phrase, only_egl_works,
                                                                              monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("MUJOCO_GL", value)
    code = main(["run", "paper-2v", "--out", str(tmp_path / "r"), "--no-progress"])
    assert_one_line_error(code, capsys.readouterr().err, phrase, "values that work here: egl", exit_code=2)
    assert not (tmp_path / "r").exists()
    assert render.check_gl_setting(video=False) is None  # without a video the setting does not matter
    monkeypatch.delenv("MUJOCO_GL")
    assert render.check_gl_setting(video=True) == "egl"
