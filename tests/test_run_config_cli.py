"""`rlcr run --config FILE`: a run folder's config.toml runs the run again; hand-written partial files run;
options given on the command line override the file; bad files are one-line errors."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, run_cli

from rlcr.core.config import config_to_table
from rlcr.run import RunConfig
from rlcr.run.files import load_trajectories
from rlcr.run.pipeline import read_run_config, run_config_from_document

RUN = ("--plant", "kinematic", "--no-video", "--no-figures", "--no-progress")


@pytest.fixture(scope="module")
def first_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "A"
    code, _, err = run_cli_plain(["run", "paper-2v", *RUN, "--out", out])
    assert code == 0, err
    return out


def run_cli_plain(argv) -> tuple[int, str, str]:
    """`rlcr ARGV` in this process for a module-scoped fixture (no capsys there)."""
    import contextlib
    import io

    from rlcr.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.mark.slow
def test_a_run_folders_config_reproduces_the_run(first_run, tmp_path, capsys):
    again = tmp_path / "B"
    code, _, err = run_cli(["run", "--config", first_run / "config.toml", "--no-progress", "--out", again],
                           capsys)
    assert code == 0, err
    a, b = load_trajectories(first_run), load_trajectories(again)
    assert a.vehicles == b.vehicles and a.t.shape == b.t.shape
    assert np.allclose(a.t, b.t, atol=1e-9) and np.allclose(a.states, b.states, atol=1e-9)
    assert np.allclose(a.inputs, b.inputs, atol=1e-9)
    first = tomllib.loads((first_run / "config.toml").read_text())
    assert tomllib.loads((again / "config.toml").read_text()) == first
    assert first["plant"] == "kinematic" and first["video"] is False and first["search"]["body_gap"] == 0.3


@pytest.mark.slow
def test_the_scenario_definition_is_run_even_when_the_named_file_changed(tmp_path, capsys):
    scenario = tmp_path / "lot.toml"
    assert run_cli(["scenario", "export", "paper-2v", "--out", scenario], capsys)[0] == 0
    text = scenario.read_text()
    config = tmp_path / "config.toml"
    config.write_text(f'scenario = "{scenario}"\nstrategy = "search"\n')
    # a short horizon: this test is about which scenario runs, not how well
    config.write_text(config.read_text() + "[mpc]\nhorizon = 12\n")
    out = tmp_path / "A"
    assert run_cli(["run", "--config", config, *RUN, "--out", out], capsys)[0] == 0, capsys.readouterr()
    scenario.write_text(text.replace('name = "paper-2v"', 'name = "changed"'))  # the file changes afterwards
    again = tmp_path / "B"
    assert run_cli(["run", "--config", out / "config.toml", "--no-progress", "--out", again], capsys)[0] == 0
    document = tomllib.loads((again / "config.toml").read_text())
    assert document["scenario_definition"]["name"] == "paper-2v" and document["mpc"]["horizon"] == 12
    assert np.allclose(load_trajectories(out).states, load_trajectories(again).states, atol=1e-9)


@pytest.mark.slow
def test_a_hand_written_partial_config_runs_and_the_command_line_overrides_it(tmp_path, capsys):
    config = tmp_path / "mine.toml"
    config.write_text('scenario = "paper-3v"\nstrategy = "search"\nplant = "mujoco"\nvideo = true\n'
                      '[mpc]\nhorizon = 12\n[faults]\nseed = 7\n')
    out = tmp_path / "run"
    code, _, err = run_cli(["run", "paper-2v", "--config", config, *RUN, "--fault-seed", "3", "--out", out],
                           capsys)
    assert code == 0, err
    document = tomllib.loads((out / "config.toml").read_text())
    assert document["scenario"] == "paper-2v" and document["scenario_definition"]["name"] == "paper-2v"
    assert document["plant"] == "kinematic" and document["video"] is False and document["figures"] is False
    assert document["strategy"] == "search" and document["mpc"]["horizon"] == 12
    assert document["faults"]["seed"] == 3
    assert document["reference"] == config_to_table(RunConfig().reference)  # not in the file: the defaults


def test_reading_a_partial_document_keeps_the_defaults():
    config, scenario = run_config_from_document({"scenario": "paper-2v", "mpc": {"horizon": 20}}, "mine.toml")
    assert scenario is None and config.scenario == "paper-2v" and config.mpc.horizon == 20
    assert config.plant == "mujoco" and config.search.body_gap == 0.3


def test_a_definition_without_a_scenario_key_names_the_run(tmp_path, capsys):
    from rlcr.scenario import load_scenario, scenario_to_dict

    definition = scenario_to_dict(load_scenario("paper-3v"))
    config, scenario = run_config_from_document({"scenario_definition": definition}, "c.toml")
    assert scenario == load_scenario("paper-3v") and config.scenario == "paper-3v"
    path = tmp_path / "c.toml"
    path.write_text('rlcr_version = "0.0.1"\nplant = "kinematic"\n')
    config, scenario = read_run_config(path)
    assert config.plant == "kinematic" and scenario is None


@pytest.mark.parametrize("text, phrase", [
    ("bogus = 1\n", "c.toml: unknown key 'bogus' (known: rlcr_version, scenario, "),
    ("[mpc]\nhorizont = 3\n", "c.toml: unknown key 'horizont' in [mpc]"),
    ("[mpc]\nhorizon = 'x'\n", "c.toml: [mpc] horizon must be a whole number, got 'x'"),
    ("[faults]\ndrop_probability = nan\n", "c.toml: [faults] drop_probability must be a finite number"),
    ("plant = 'lego'\n", "c.toml: unknown plant 'lego'"),
    ("rlcr_version = 1\n", "c.toml: rlcr_version must be a string, got 1"),
    ("mpc = 3\n", "c.toml: [mpc] must be a table, got 3"),
    ("scenario_definition = 3\n", "c.toml: scenario_definition: scenario must be a table"),
    ("strategy = 'search'\nshielded = true\n",
     "c.toml: shielded = true goes with strategy = \"policy\" only"),
    ("[scenarios]\nnames = ['paper-2v']\n", "c.toml: unknown key 'scenarios'"),
    ("scenario = 'paper-3v'\n[scenario_definition]\nname = 'paper-2v'\n", "scenario_definition: "),
    ("x = [", "c.toml: invalid TOML"),
])
def test_bad_config_files_are_one_line_errors(text, phrase, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("c.toml").write_text(text)
    code, _, err = run_cli(["run", "--config", "c.toml", *RUN, "--out", "out"], capsys)
    assert_one_line_error(code, err, phrase, exit_code=2)
    assert not Path("out").exists()


def test_a_scenario_that_disagrees_with_the_definition_is_refused(tmp_path, capsys):
    from rlcr.core.config import ConfigError
    from rlcr.scenario import load_scenario, scenario_to_dict

    definition = scenario_to_dict(load_scenario("paper-2v"))
    with pytest.raises(ConfigError, match="c.toml: scenario = 'paper-3v' but scenario_definition is scenario "
                                          "'paper-2v'; remove one of them"):
        run_config_from_document({"scenario": "paper-3v", "scenario_definition": definition}, "c.toml")
    path = tmp_path / "c.toml"
    path.write_text('scenario = "paper-3v"\n')
    code, _, err = run_cli(["run", "--config", path, "--strategy", "search", "--shielded", *RUN, "--out",
                            tmp_path / "o"], capsys)
    assert_one_line_error(code, err, "--shielded goes with --strategy policy only", exit_code=2)
    code, _, err = run_cli(["run", "--config", tmp_path / "none.toml", *RUN, "--out", tmp_path / "o"], capsys)
    assert_one_line_error(code, err, "none.toml: no such run config file", exit_code=2)
