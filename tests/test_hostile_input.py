"""Hostile input to every command: a one-line error naming the problem, a non-zero exit, never a traceback.

The CLI runs in-process (`rlcr.cli.main`) for speed; two checks go through a real subprocess. The fuzz tests
mutate scenario and suite files (truncations, byte flips, deleted lines, numbers swapped for NaN, infinities,
strings and huge values).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_one_line_error, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rlcr.evaluation.suite import SuiteError, suite_from_toml
from rlcr.scenario import Placement, Scenario, paper_lot, save_scenario, task_from_placements

PAPER_2V = (Path(__file__).parents[1] / "rlcr" / "scenario" / "builtin" / "paper-2v.toml").read_text()
SUITE = """name = "s"
[scenarios]
names = ["paper-2v"]
random_count = 2
random_first_seed = 20000000
[run]
plant = "kinematic"
strategy = "search"
[mpc]
horizon = 8
[faults]
drop_probability = 0.1
actuation_noise = [0.01, 0.01]
"""
NUMBER = re.compile(r"(?<![\w.])-?\d+(\.\d+)?(?![\w.])")
SWAPS = ("nan", "inf", "-inf", "\"x\"", "1e300", "-1e300", "99999999999999999999", "true", "[]", "{}")


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("hostile")
    texts = {
        "truncated": PAPER_2V[:300],
        "unknown_key": PAPER_2V.replace('lot = "paper"', 'lot = "paper"\nbogus = 3'),
        "nan": PAPER_2V.replace("x = 23.75", "x = nan"),
        "inf": PAPER_2V.replace("safety_distance = 0.05", "safety_distance = inf"),
        "huge": PAPER_2V.replace("x = 23.75", "x = 1e308"),
        "negative": PAPER_2V.replace("safety_distance = 0.05", "safety_distance = -1"),
        "string": PAPER_2V.replace("x = 23.75", 'x = "abc"'),
        "off_grid": PAPER_2V.replace("front = [8, 7]", "front = [80, 7]"),
    }
    out = {name: d / f"{name}.toml" for name in texts}
    for name, text in texts.items():
        out[name].write_text(text)
    out["binary"] = d / "binary.toml"
    out["binary"].write_bytes(bytes(range(256)))
    out["corrupt_model"] = d / "corrupt.pt"
    out["corrupt_model"].write_bytes(b"not a model" * 20)
    lot = paper_lot()  # crosswise at the west aisle end: this car can never move
    stuck = task_from_placements("v1", lot, Placement((1, 6), (1, 7)), Placement((6, 3), (6, 4)))
    out["unreachable"] = save_scenario(Scenario("stuck", lot, (stuck,)), d / "unreachable.toml")
    out["a_file"] = d / "a_file"
    out["a_file"].write_text("x")
    out["dir"] = d
    return out


EXPECTED = {
    "truncated": "invalid TOML", "unknown_key": "unknown key 'bogus'",
    "nan": "start.x must be a finite number", "inf": "safety_distance must be a finite number",
    "huge": "beyond any lot", "negative": "safety_distance must be", "string": "start.x must be a number",
    "off_grid": "off the 14 x 14 grid", "binary": "not a UTF-8 text file",
}
SCENARIO_COMMANDS = {
    "scenario show": lambda f, d: ["scenario", "show", f],
    "scenario export": lambda f, d: ["scenario", "export", f, "--out", d / "o.toml"],
    "sim export": lambda f, d: ["sim", "export", f, "--out", d / "o.xml"],
    "grid render": lambda f, d: ["grid", "render", f, "--out", d / "o.png"],
    "grid play": lambda f, d: ["grid", "play", f, "--out", d / "play", "--steps", "2"],
    "strategy": lambda f, d: ["strategy", f, "--source", "search", "--out", d / "o.json"],
    "run": lambda f, d: ["run", f, "--out", d / "run", "--plant", "kinematic", "--strategy", "search",
                         "--no-video", "--no-figures", "--no-progress"],
}


@pytest.mark.parametrize("command", SCENARIO_COMMANDS)
@pytest.mark.parametrize("bad", [*EXPECTED, "unknown_name"])
def test_every_scenario_command_rejects_a_bad_scenario_in_one_line(command, bad, files, tmp_path, capsys):
    scenario = "paper-9v" if bad == "unknown_name" else files[bad]
    code, _, err = run_cli(SCENARIO_COMMANDS[command](scenario, tmp_path), capsys)
    assert_one_line_error(code, err, "no built-in scenario" if bad == "unknown_name" else EXPECTED[bad])


@pytest.mark.parametrize("bad", [*EXPECTED, "unknown_name"])
def test_scenario_check_lists_the_problems_and_exits_1(bad, files, capsys):
    code, out, err = run_cli(["scenario", "check", "paper-9v" if bad == "unknown_name" else files[bad]],
                             capsys)
    assert code == 1 and "Traceback" not in out + err and "problem" in out


@pytest.mark.slow
def test_unwritable_output_folders_are_one_line_errors(files, capsys):
    below_a_file = files["a_file"] / "sub"  # as root nothing is read-only; a path through a file never works
    for argv, phrase in [
        (["scenario", "export", "paper-2v", "--out", below_a_file / "x.toml"], "Not a directory"),
        (["scenario", "random", "--seed", "1", "--out", below_a_file / "x.toml"], "Not a directory"),
        (["sim", "export", "paper-2v", "--out", below_a_file / "x.xml"], "Not a directory"),
        (["grid", "render", "paper-2v", "--out", below_a_file / "x.png"], "does not exist"),
        (["grid", "play", "paper-2v", "--out", below_a_file], "Not a directory"),
        (["strategy", "paper-2v", "--source", "search", "--out", below_a_file / "s.json"], "does not exist"),
        (["run", "paper-2v", "--out", below_a_file], "cannot write to output folder"),
        (["eval", "paper", "--out", below_a_file], "cannot write to output folder"),
        (["train", "--out", below_a_file, "--total-steps", "10"], "Not a directory"),
        (["audit", files["a_file"]], "is not a run folder"),
        (["audit", files["dir"]], "trajectories.npz"),
    ]:
        code, _, err = run_cli(argv, capsys)
        assert_one_line_error(code, err, phrase)


def test_out_of_range_values_and_model_files_are_one_line_errors(files, tmp_path, capsys):
    for argv, phrase in [
        (["scenario", "random", "--seed", "-1", "--out", tmp_path / "r.toml"], "seed must be"),
        (["scenario", "random", "--vehicles", "0", "--seed", "1", "--out", tmp_path / "r.toml"],
         "n_vehicles"),
        (["grid", "play", "paper-2v", "--out", tmp_path / "p", "--steps", "-3"], "--steps"),
        (["grid", "play", "paper-2v", "--out", tmp_path / "p", "--strip", "0"], "--strip"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--max-time", "nan", "--no-progress"], "max_time"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--max-time", "inf", "--no-progress"], "max_time"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--max-time", "-1", "--no-progress"], "max_time"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--silent", "v9"],
         "silent_vehicle 'v9' is not a vehicle"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--silent", "v1@soon"], "--silent takes"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--drop-probability", "nan"], "drop_probability"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--delay-periods", "-2"], "delay_periods"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--state-noise", "0", "0", "0", "0", "inf"],
         "state_noise"),
        (["strategy", "paper-2v", "--out", tmp_path / "s.json", "--model", tmp_path / "none.pt"],
         "no such model"),
        (["strategy", "paper-2v", "--out", tmp_path / "s.json", "--model", files["corrupt_model"]],
         "not a readable model"),
        (["run", "paper-2v", "--out", tmp_path / "r", "--model", files["corrupt_model"], "--plant",
          "kinematic", "--no-progress", "--no-video"], "not a readable model"),
        (["eval", files["truncated"], "--out", tmp_path / "e"], "invalid TOML"),
        (["eval", files["unknown_key"], "--out", tmp_path / "e"], "unknown keys"),
        (["eval", "random-101", "--out", tmp_path / "e"], "no built-in suite"),
        (["eval", "paper", "--out", tmp_path / "e", "--backend", "ray", "--ray-address", "127.0.0.1:1"],
         "cannot reach Ray at 127.0.0.1:1"),
        (["eval", _suite(tmp_path, f'model = "{files["corrupt_model"]}"'), "--out", tmp_path / "e"],
         "[run] model: "),
        (["eval", _suite(tmp_path, 'model = "none.pt"'), "--out", tmp_path / "e"], "no such model file"),
        (["train", "--out", tmp_path / "t", "--learning-rate", "nan"], "learning_rate"),
        (["train", "--out", tmp_path / "t", "--total-steps", "-5"], "total_steps"),
        (["train", "--out", tmp_path / "t", "--config", files["binary"]], "not a UTF-8 text file"),
        (["train", "--out", tmp_path / "t", "--config", files["nan"]], "unknown keys"),
        (["train", "--out", tmp_path / "t", "--resume"], "cannot resume"),
    ]:
        code, _, err = run_cli(argv, capsys)
        assert_one_line_error(code, err, phrase)


def _suite(folder: Path, run_line: str) -> Path:
    path = folder / f"suite-{abs(hash(run_line))}.toml"
    path.write_text(f'[scenarios]\nnames = ["paper-2v"]\n[run]\n{run_line}\n')
    return path


def test_an_unreachable_goal_is_a_one_line_error(files, tmp_path, capsys):
    for argv in (["strategy", files["unreachable"], "--source", "search", "--out", tmp_path / "s.json"],
                 ["run", files["unreachable"], "--strategy", "search", "--plant", "kinematic", "--out",
                  tmp_path / "run", "--no-progress", "--no-video"]):
        code, _, err = run_cli(argv, capsys)
        assert_one_line_error(code, err, "cannot reach their goals")


@pytest.mark.slow
def test_audit_of_a_run_folder_with_corrupt_files_is_a_one_line_error(tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    code, _, _ = run_cli(["run", "paper-2v", "--out", run, "--plant", "kinematic", "--strategy", "search",
                          "--max-time", "0.3", "--no-video", "--no-figures", "--no-progress"], capsys)
    assert code in (0, 1) and run_cli(["audit", run], capsys)[0] in (0, 1)
    good = (run / "trajectories.npz").read_bytes()
    for k, (name, damage, phrase) in enumerate([
        ("trajectories.npz", good[:len(good) // 2], "not a readable .npz file"),
        ("trajectories.npz", b"garbage", "not a readable .npz file"),
        ("scenario.toml", b"name = ", "invalid TOML"),
    ]):
        broken = tmp_path / f"broken-{k}"
        shutil.copytree(run, broken)
        (broken / name).write_bytes(damage)
        code, _, err = run_cli(["audit", broken], capsys)
        assert_one_line_error(code, err, phrase)


def mutate(text: str, data) -> str:
    kind = data.draw(st.sampled_from(["truncate", "flip", "delete_line", "swap_number", "duplicate_line"]))
    if kind == "truncate":
        return text[:data.draw(st.integers(0, len(text) - 1))]
    if kind == "flip":
        raw = bytearray(text.encode())
        for _ in range(data.draw(st.integers(1, 4))):
            k = data.draw(st.integers(0, len(raw) - 1))
            raw[k] ^= 1 << data.draw(st.integers(0, 7))
        return raw.decode("utf-8", errors="surrogateescape")
    lines = text.splitlines()
    if kind in ("delete_line", "duplicate_line"):
        k = data.draw(st.integers(0, len(lines) - 1))
        lines[k:k + 1] = [] if kind == "delete_line" else [lines[k], lines[k]]
        return "\n".join(lines)
    numbers = list(NUMBER.finditer(text))
    m = numbers[data.draw(st.integers(0, len(numbers) - 1))]
    return text[:m.start()] + data.draw(st.sampled_from(SWAPS)) + text[m.end():]


def write_mutant(path: Path, text: str) -> None:
    path.write_bytes(text.encode("utf-8", errors="surrogateescape"))


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_scenario_files_never_leak_a_traceback(data, tmp_path, capsys):
    path = tmp_path / "mutant.toml"
    write_mutant(path, mutate(PAPER_2V, data))
    for argv in (["scenario", "check", path], ["scenario", "show", path],
                 ["sim", "export", path, "--out", tmp_path / "m.xml"],
                 ["grid", "render", path, "--out", tmp_path / "m.png"],
                 ["strategy", path, "--source", "search", "--out", tmp_path / "m.json"]):
        code, out, err = run_cli(argv, capsys)
        assert "Traceback" not in out + err
        if code not in (0, 1) or (code == 1 and argv[1] != "check"):
            assert_one_line_error(code, err)


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_fuzzed_suite_files_load_or_raise_a_suite_error(data):
    text = mutate(SUITE, data)
    try:
        suite = suite_from_toml(text, "fuzz.toml", base=None)
    except SuiteError as exc:
        assert "\n" not in str(exc).strip() or "invalid TOML" in str(exc)
        return
    assert suite.jobs and all(j.config.plant in ("kinematic", "mujoco") for j in suite.jobs)


@pytest.mark.parametrize("argv, phrase", [
    (["scenario", "show", "paper-9v"], "no built-in scenario"),
    (["eval", "nope.toml", "--out", "/tmp/rlcr-never-written"], "no built-in suite"),
])
def test_the_installed_command_prints_one_line_and_no_traceback(argv, phrase):
    rlcr = Path(sys.executable).with_name("rlcr")
    done = subprocess.run([str(rlcr), *argv], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr and done.stderr.strip().count("\n") == 0
    assert phrase in done.stderr
