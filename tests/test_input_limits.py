"""Hostile scenario, suite, config and strategy files (issue 14): every class of bad input is refused at once,
in one line (or as a list of problems by `rlcr scenario check`), before any grid is built or anything solved.

Classes: vehicle ids and scenario names; numbers too large for a float; nesting deep enough to exhaust the
recursion; lots whose numbers pass one check and would break a later stage (magnitudes, polytopes, grid size,
counts); unbounded work (devices, FIFOs, huge files, huge suites, huge seeds).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import assert_one_line_error, run_cli

from rlcr.cli import main
from rlcr.core.geometry import Polytope
from rlcr.evaluation.suite import MAX_SUITE_SCENARIOS, SuiteError, load_suite, suite_from_toml
from rlcr.rl.config import ConfigError, load_config
from rlcr.scenario import (
    MAX_FREE_CELLS,
    MAX_VEHICLES,
    GridLayout,
    Lot,
    Obstacle,
    Placement,
    Scenario,
    ScenarioError,
    check_scenario_file,
    load_scenario,
    paper_lot,
    polytope_problems,
    random_scenario,
    scenario_problems,
    task_from_placements,
)
from rlcr.strategy.core import Strategy, StrategyError

PAPER_2V = (Path(__file__).parents[1] / "rlcr" / "scenario" / "builtin" / "paper-2v.toml").read_text()
BIG = "9" * 400  # a TOML integer far beyond any float
PAPER_OBSTACLES = [(o.name, *o.polytope.bounds()) for o in paper_lot().obstacles]
BOX_FENCE = "{ x = [2.5, 32.5], y = [7.5, 27.5] }"
BOX_A, BOX_B = [[1, 0], [0, 1], [-1, 0], [0, -1]], [32.5, 27.5, -2.5, -7.5]  # the paper's fence, A p <= b
STRATEGY = '{"format": 1, "scenario": "s", "source": "search", "vehicles": %s}'


def custom_lot(cell="2.5", shape="[14, 14]", origin="[0.0, 0.0]", fence=BOX_FENCE, obstacles=None) -> str:
    """paper-2v in the paper's lot written out as a [lot] table, with one part of it replaced."""
    rows = PAPER_OBSTACLES if obstacles is None else obstacles
    text = PAPER_2V.replace('lot = "paper"\n', "")
    text += f"\n[lot]\ncell_size = {cell}\ngrid_shape = {shape}\ngrid_origin = {origin}\ngeofence = {fence}\n"
    for name, (x0, x1), (y0, y1) in rows:
        text += f'[[lot.obstacles]]\nname = "{name}"\nx = [{x0}, {x1}]\ny = [{y0}, {y1}]\n'
    return text


def polytope_fence(A, b) -> str:
    return "{ A = " + json.dumps(A).replace("NaN", "nan") + ", b = " + json.dumps(b) + " }"


def check_refuses(tmp_path, capsys, text: str, phrase: str) -> None:
    """`scenario check` lists the problem (exit 1) and `scenario show` says it in one line (exit 2)."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    start = time.monotonic()
    code, out, err = run_cli(["scenario", "check", path], capsys)
    assert code == 1 and "Traceback" not in out + err and phrase in out, out + err
    code, _, err = run_cli(["scenario", "show", path], capsys)
    assert_one_line_error(code, err, phrase)
    assert code == 2
    assert time.monotonic() - start < 20


def test_the_custom_lot_helper_writes_a_valid_scenario(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(custom_lot())
    assert run_cli(["scenario", "check", path], capsys)[0] == 0
    assert load_scenario(path).lot == paper_lot()


# ---------------------------------------------------------------- 1. ids and names


ID_RULE = "must be 1-32 ASCII letters, digits, '-' or '_'"


@pytest.mark.parametrize("vid, phrase", [
    ("v 1", ID_RULE), ("../v1", ID_RULE), ("v1/steer", ID_RULE), ("v" * 33, ID_RULE), ("-v1", ID_RULE),
    ("v1\\nv2", ID_RULE), ("v1,v2", ID_RULE), ("vé", ID_RULE), ("", "must be a non-empty string"),
    ("v2", "vehicle 'v2': id is used twice"),
])
def test_vehicle_ids_follow_one_rule(vid, phrase, tmp_path, capsys):
    check_refuses(tmp_path, capsys, PAPER_2V.replace('id = "v1"', f'id = "{vid}"'), phrase)


def test_the_id_problem_names_the_vehicle_index(tmp_path, capsys):
    text = PAPER_2V.replace('id = "v2"', 'id = "a b"')
    check_refuses(tmp_path, capsys, text, f"vehicles[1]: id 'a b' {ID_RULE}")


@pytest.mark.parametrize("name", ["../../etc", "a/b", ".hidden", "n" * 65, "two words", "x\\u0000y"])
def test_scenario_names_are_safe_file_names(name, tmp_path, capsys):
    check_refuses(tmp_path, capsys, PAPER_2V.replace('name = "paper-2v"', f'name = "{name}"'),
                  "must be 1-64 ASCII letters, digits")


@pytest.mark.parametrize("name, phrase", [
    ("v1/x", "without '/'"), ("a" * 65, "1-64 printable"), ("tab\\there", "printable"),
    ("v1", "also an obstacle's"),
])
def test_obstacle_names_cannot_break_the_simulation_names(name, phrase, tmp_path, capsys):
    obstacles = [(name, *PAPER_OBSTACLES[0][1:]), *PAPER_OBSTACLES[1:]]
    check_refuses(tmp_path, capsys, custom_lot(obstacles=obstacles), phrase)


def test_scenarios_built_in_python_are_checked_by_the_same_rules():
    good = load_scenario("paper-2v")
    bad_id = replace(good, vehicles=(replace(good.vehicles[0], id="v 1"), good.vehicles[1]))
    twice = replace(good, vehicles=(good.vehicles[0], replace(good.vehicles[1], id=good.vehicles[0].id)))
    number_id = replace(good, vehicles=(replace(good.vehicles[0], id=7),))
    for scenario, phrase in [(bad_id, f"vehicles[0]: id 'v 1' {ID_RULE}"), (twice, "id is used twice"),
                             (replace(good, name="../x"), "scenario name '../x'"),
                             (number_id, "vehicles[0]: id 7")]:
        with pytest.raises(ScenarioError) as info:
            load_scenario(scenario)
        assert any(phrase in p for p in info.value.problems), info.value.problems


def test_a_file_name_that_is_no_scenario_name_needs_a_name_key(tmp_path, capsys):
    path = tmp_path / "my lot.toml"
    path.write_text(PAPER_2V.replace('name = "paper-2v"\n', ""))
    code, out, _ = run_cli(["scenario", "check", path], capsys)
    assert code == 1 and "from the file's name; set name" in out
    path.write_text(PAPER_2V)
    assert run_cli(["scenario", "check", path], capsys)[0] == 0


# ---------------------------------------------------------------- 2. numbers


@pytest.mark.parametrize("old, new, phrase", [
    ("x = 23.75", f"x = {BIG}", "start.x = an integer of 400 digits is beyond any lot"),
    ("x = 23.75", f"x = -{BIG}", "beyond any lot"),
    ("heading_deg = 180.0", f"heading_deg = {BIG}", "start.heading_deg = an integer of 400 digits"),
    ("x = [15.0, 17.5]", f"x = [15.0, {BIG}]", "target.x = [15.0, 9999"),
    ("front = [8, 7]", f"front = [{BIG}, 7]", "grid_start.front = [9999"),
    ("front = [8, 7], back = [9, 7]", f"front = [{10**30}, 7], back = [{10**30 + 1}, 7]",
     "is beyond any grid"),
    ("safety_distance = 0.05", f"safety_distance = {BIG}", "safety_distance = an integer of 400 digits"),
    ("safety_distance = 0.05", "safety_distance = 0.05\n[vehicle]\nwheelbase = " + BIG,
     "vehicle.wheelbase = an"),
    ("x = 23.75", "x = " + "9" * 5000, "invalid TOML"),  # beyond the digits Python converts at all
])
def test_integers_too_large_for_a_float_are_problems_not_overflows(old, new, phrase, tmp_path, capsys):
    check_refuses(tmp_path, capsys, PAPER_2V.replace(old, new, 1), phrase)


@pytest.mark.parametrize("kwargs, phrase", [
    ({"cell": BIG}, "lot.cell_size = an integer of 400 digits"),
    ({"shape": f"[{BIG}, 14]"}, "lot.grid_shape = [9999"),
    ({"shape": "[100000, 100000]"}, "must have 1-64 cells a side"),
    ({"shape": "[64, 65]"}, "must have 1-64 cells a side"),
    ({"shape": "[0, 14]"}, "grid_shape must be positive"),
    ({"origin": f"[{BIG}, 0]"}, "lot.grid_origin = [9999"),
    ({"fence": polytope_fence(BOX_A, BOX_B).replace("32.5", BIG)},
     "lot.geofence.b[0] = an integer of 400 digits"),
    ({"fence": polytope_fence(BOX_A, BOX_B).replace("[1, 0]", f"[{BIG}, 0]")},
     "lot.geofence.A[0][0] = an integer of 400 digits"),
])
def test_lot_numbers_too_large_are_problems(kwargs, phrase, tmp_path, capsys):
    check_refuses(tmp_path, capsys, custom_lot(**kwargs), phrase)


# ---------------------------------------------------------------- 3. nesting


DEEP_TOML = "x = " + "[" * 5000 + "]" * 5000


@pytest.mark.parametrize("argv", [
    lambda p, d: ["scenario", "show", p],
    lambda p, d: ["eval", p, "--out", d / "e"],
    lambda p, d: ["train", "--config", p, "--out", d / "t"],
])
def test_toml_nested_deep_enough_to_exhaust_the_recursion_is_one_line(argv, tmp_path, capsys):
    path = tmp_path / "deep.toml"
    path.write_text(DEEP_TOML)
    code, _, err = run_cli(argv(path, tmp_path), capsys)
    assert_one_line_error(code, err, "nested deeper than the 32 levels")
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("content, phrase", [
    ("[" * 100_000 + "]" * 100_000, "nested too deep"),
    ("9" * 5000, "not valid JSON"),
    (STRATEGY.replace('"format": 1', '"format": true') % "{}", "unsupported strategy format True"),
    (STRATEGY.replace('"s"', "3") % "{}", "'scenario' must be a string"),
    (STRATEGY % "{}", "'vehicles' must map 1-8"),
    (STRATEGY % '{"a b": {"cells": [[[1, 2], [1, 3]]]}}', "id 'a b' must be"),
    (STRATEGY % '{"v": {"cells": [[[1e300, 2], [1, 3]]]}}',
     "step 0 must be [[front x, front y], [back x, back y]] of whole numbers"),
    (STRATEGY % '{"v": {"cells": [[[true, 2], [1, 3]]]}}', "of whole numbers"),
    (STRATEGY % '{"v": {"cells": [[[1, 2], [1, 3]]], "steps": 4}}', "'steps' is 0, not 4"),
    (STRATEGY % '{"v": {"cells": [[[1, 2], [1, 3]]]}}', None),
])
def test_strategy_json_is_read_within_limits_and_its_shape_checked(content, phrase, tmp_path):
    path = tmp_path / "s.json"
    path.write_text(content)
    if phrase is None:
        assert Strategy.load(path).of("v").placements == (Placement((1, 2), (1, 3)),)
        return
    with pytest.raises(StrategyError) as info:
        Strategy.load(path)
    message = str(info.value)
    assert phrase in message and "\n" not in message and len(message) < 400, message
    assert info.value.exit_code == 2  # a bad file is bad input, not a failure of the method


def test_a_strategy_file_that_is_a_fifo_or_a_device_is_refused_at_once(tmp_path):
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    for path in (fifo, Path("/dev/zero"), tmp_path):
        with pytest.raises(StrategyError, match="cannot read"):
            Strategy.load(path)


# ---------------------------------------------------------------- 4. lots that would break a later stage


@pytest.mark.parametrize("kwargs, phrase", [
    ({"fence": "{ x = [2.5, 1e300], y = [7.5, 27.5] }"}, "lot.geofence.x = [2.5, 1e+300] is beyond any lot"),
    ({"fence": "{ x = [2.5, 1000], y = [7.5, 27.5] }"}, "reaches outside the grid"),
    ({"origin": "[5000.0, 5000.0]"}, "reaches outside the grid"),
    ({"cell": "1e-9"}, "lot.cell_size 1e-09 is below half the wheelbase"),
    ({"cell": "1e5", "shape": "[14, 14]"}, "beyond any lot"),
    ({"fence": polytope_fence([[1, 0]] * 3000, [30] * 3000)}, "has 3000 rows, more than the 32"),
    ({"fence": polytope_fence([[1, 0], [0, 1], [-1, float("nan")], [0, -1]], [32.5, 27.5, -2.5, -7.5])},
     "lot.geofence.A[2][1] must be a finite number, got nan"),
    ({"fence": polytope_fence([[1e300, 0], [0, 1], [-1, 0], [0, -1]], [3e301, 27.5, -2.5, -7.5])},
     "lot.geofence.A[0][0] = 1e+300 is beyond any lot"),
    ({"fence": polytope_fence([[1e-300, 0], *BOX_A[1:]], [3e-299, *BOX_B[1:]])}, "lot.geofence"),
    ({"fence": polytope_fence([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], [1, 32.5, 27.5, -2.5, -7.5])},
     "row 0 of A is shorter than 0.001"),
    ({"fence": polytope_fence(BOX_A, [1, *BOX_B[1:]])}, "empty or unbounded"),
    ({"fence": polytope_fence([[0, 1], [-1, 0], [0, -1]], [27.5, -2.5, -7.5])}, "empty or unbounded"),
    ({"fence": polytope_fence([[1, 0], [0, 1]], [32.5, 27.5])}, "at least 3"),
    ({"fence": polytope_fence([[1, 0, 3], *BOX_A[1:]], BOX_B)}, "[a_x, a_y] rows"),
    ({"obstacles": [(f"o{k}", (0.1, 0.2), (0.1, 0.2)) for k in range(3000)]},
     "3000 obstacles, more than the 64"),
    ({"obstacles": [("far", (2.85, 1e5), (7.5, 13.75))]}, "obstacle 'far' (x 2.85..100000"),
    ({"obstacles": [("a", (2.85, 14.65), (7.5, 13.75)), ("a", (17.85, 19.65), (7.5, 13.75))]},
     "is used twice"),
    ({"fence": "{ x = [0, 35], y = [0, 35] }", "obstacles": []},
     f"more than the {MAX_FREE_CELLS} a lot may have"),
])
def test_lots_beyond_the_limits_are_refused_before_any_grid_is_built(kwargs, phrase, tmp_path, capsys):
    check_refuses(tmp_path, capsys, custom_lot(**kwargs), phrase)


def test_too_many_vehicles_is_one_problem(tmp_path, capsys):
    block = PAPER_2V[PAPER_2V.index("[[vehicles]]"):]
    text = PAPER_2V + "".join(block.replace('"v1"', f'"a{k}"').replace('"v2"', f'"b{k}"') for k in range(20))
    check_refuses(tmp_path, capsys, text, f"scenario has 42 vehicles, more than the {MAX_VEHICLES}")


def test_lots_built_in_python_are_checked_before_their_wall_map():
    """A 100000 x 100000 grid would be a 9 GiB wall map and billions of cell checks."""
    good = load_scenario("paper-2v")
    fence = Polytope.box((0, 100), (0, 100))
    unbounded = Polytope(  # three vertices, open towards +x
        [[-1.0, 0.0], [0.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]], [0.0, 0.0, -1.0, 5.0])
    cases = [
        (Lot(fence, (), GridLayout(2.5, (100_000, 100_000))), "must have 1-64 cells a side"),
        (Lot(fence, (), GridLayout(1e-9, (14, 14))), "below half the wheelbase"),
        (Lot(fence, (), GridLayout(2.5, (14, 14), (math.nan, 0.0))), "lot.grid_origin must be two finite"),
        (Lot(fence, (), GridLayout(2.5, (14.0, 14))), "grid_shape must be two whole numbers"),
        (Lot(fence, (), GridLayout(10**400, (14, 14))), "lot.cell_size must be a finite number"),
        (Lot(Polytope.box((0, 1e7), (0, 1)), (), GridLayout()), "lot.geofence: entries of A and b"),
        (Lot(unbounded, (), GridLayout()), "lot.geofence is unbounded"),
        (Lot(paper_lot().geofence, tuple(Obstacle(f"o{k}", fence) for k in range(65)), GridLayout()),
         "65 obstacles"),
    ]
    for lot, phrase in cases:
        start = time.monotonic()
        problems = scenario_problems(replace(good, lot=lot))
        assert time.monotonic() - start < 2 and "walls" not in lot.__dict__  # no wall map was built
        assert any(phrase in p for p in problems), (phrase, problems)
    rows = Polytope([[math.cos(a), math.sin(a)] for a in range(40)], [1.0] * 40)
    assert polytope_problems(rows, "obstacle 'x'") == [
        "obstacle 'x' has 40 half-planes, more than the 32 a polytope may have"]


def test_vehicle_cells_built_in_python_must_be_whole_numbers():
    good = load_scenario("paper-2v")
    odd = replace(good.vehicles[0], grid_start=Placement((8.5, 7), (9, 7)))
    problems = scenario_problems(replace(good, vehicles=(odd, good.vehicles[1])))
    assert any("grid_start: front and back must be cells" in p for p in problems), problems
    huge = replace(good.vehicles[0], grid_start=Placement((10**400, 7), (10**400 + 1, 7)))
    problems = scenario_problems(replace(good, vehicles=(huge, good.vehicles[1])))
    assert any("is off the 14 x 14 grid" in p for p in problems), problems


# ---------------------------------------------------------------- 5. unbounded work


def test_a_device_a_huge_file_and_a_folder_are_refused_at_once(tmp_path, capsys):
    huge = tmp_path / "huge.toml"
    with open(huge, "wb") as f:
        f.truncate(50_000_000)  # sparse: 50 MB by its size, nothing on disk
    for path, phrase in [("/dev/zero", "not a regular file"), (huge, "50000000 bytes, larger than"),
                         (tmp_path, "is a folder")]:
        start = time.monotonic()
        code, out, err = run_cli(["scenario", "check", path], capsys)
        assert code == 1 and phrase in out, out + err
        for argv in (["scenario", "show", path], ["eval", path, "--out", tmp_path / "e"],
                     ["train", "--config", path, "--out", tmp_path / "t"]):
            code, _, err = run_cli(argv, capsys)
            assert_one_line_error(code, err)
        assert time.monotonic() - start < 10


FIFO_READERS = """
import sys
from rlcr.evaluation.suite import load_suite
from rlcr.rl.config import load_config
from rlcr.scenario import load_scenario
from rlcr.strategy.core import Strategy
for read in (load_scenario, load_suite, load_config, Strategy.load):
    try:
        read(sys.argv[1])
    except Exception as exc:
        print(type(exc).__name__, exc)
"""


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    """Opening a FIFO blocks until someone writes to it: the readers must refuse it by its kind first."""
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    rlcr = Path(sys.executable).with_name("rlcr")
    done = subprocess.run([str(rlcr), "scenario", "check", str(fifo)], capture_output=True, text=True,
                          timeout=20, check=False)
    assert done.returncode == 1 and "Traceback" not in done.stderr and "not a regular file" in done.stdout
    done = subprocess.run([sys.executable, "-c", FIFO_READERS, str(fifo)], capture_output=True, text=True,
                          timeout=60, check=False)  # the suite reader imports the whole pipeline
    errors = done.stdout.strip().splitlines()
    kinds = [e.split()[0] for e in errors]
    assert kinds == ["ScenarioError", "SuiteError", "ConfigError", "StrategyFileError"], errors
    assert all("not a regular file" in e for e in errors), errors


SUITE_HEAD = "name = \"s\"\n[scenarios]\n"


@pytest.mark.parametrize("scenarios, phrase", [
    ("random_count = 10000000\nrandom_first_seed = 0",
     f"more than the {MAX_SUITE_SCENARIOS} a suite may have"),
    ("random_count = 1000000000000000000", f"more than the {MAX_SUITE_SCENARIOS} a suite may have"),
    ("random_count = 1\nrandom_first_seed = 1000000000000000000", "the seeds at most"),
    ("random_count = 1\nrandom_first_seed = 18446744073709551616", "beyond a 64-bit whole number"),
    (f"random_count = {BIG}", "an integer of 400 digits is beyond a 64-bit whole number"),
    ("random_count = -1", "must be >= 0"),
    ('names = ["random-9v-seed1"]', f"more than the {MAX_VEHICLES} vehicles"),
    ("names = [" + ", ".join(['"paper-2v"'] * 60_000) + "]", "scenarios listed twice: paper-2v"),
])
def test_suites_refuse_unbounded_lists_before_building_jobs(scenarios, phrase, tmp_path, capsys):
    path = tmp_path / "suite.toml"
    path.write_text(SUITE_HEAD + scenarios + "\n")
    start = time.monotonic()
    code, _, err = run_cli(["eval", path, "--out", tmp_path / "e"], capsys)
    assert_one_line_error(code, err, phrase)
    assert time.monotonic() - start < 10 and not (tmp_path / "e").exists()


def test_a_suite_of_the_largest_count_builds_its_jobs_quickly():
    start = time.monotonic()
    text = SUITE_HEAD + f"random_count = {MAX_SUITE_SCENARIOS}\nrandom_first_seed = 20000000\n"
    suite = suite_from_toml(text, "s.toml", base=None)
    assert len(suite.jobs) == MAX_SUITE_SCENARIOS and time.monotonic() - start < 20


@pytest.mark.parametrize("text, phrase", [
    ('name = "../x"\n[scenarios]\nnames = ["paper-2v"]\n', "name '../x' must be"),
    ('[scenarios]\nnames = ["paper-2v"]\n[mpc]\nhorizon = ' + BIG + "\n", "beyond a 64-bit whole number"),
    ('[scenarios]\nnames = ["paper-2v"]\n[faults]\ndrop_probability = ' + BIG + "\n",
     "must be a finite number"),
])
def test_suite_values_too_large_or_unsafe_are_suite_errors(text, phrase):
    with pytest.raises(SuiteError, match="^[^\n]*$") as info:
        suite_from_toml(text, "s.toml", base=None)
    assert phrase in str(info.value)


def test_a_suite_file_whose_name_is_no_scenario_name_is_refused(tmp_path):
    (tmp_path / "my lot.toml").write_text(PAPER_2V)
    (tmp_path / "suite.toml").write_text('[scenarios]\nnames = ["my lot.toml"]\n')
    with pytest.raises(SuiteError, match="the file's name 'my lot' must be"):
        load_suite(tmp_path / "suite.toml")


@pytest.mark.parametrize("argv, phrase", [
    (["scenario", "random", "--seed", str(10**30)], "seed must be a whole number in 0..999999999999999999"),
    (["scenario", "random", "--seed", "-5"], "seed must be"),
    (["scenario", "random", "--seed", "1", "--vehicles", str(10**6)], f"at most {MAX_VEHICLES}"),
    (["scenario", "show", "random-99v-seed1"], f"at most {MAX_VEHICLES}"),
])
def test_random_scenarios_beyond_their_limits_are_one_line_errors(argv, phrase, tmp_path, capsys):
    start = time.monotonic()
    code, _, err = run_cli([*argv, "--out", tmp_path / "r.toml"] if argv[1] == "random" else argv, capsys)
    assert_one_line_error(code, err, phrase)
    assert time.monotonic() - start < 5 and not (tmp_path / "r.toml").exists()


def test_random_scenario_refuses_more_vehicles_than_the_lot_holds():
    lot = Lot(Polytope.box((0, 10), (0, 5)), (), GridLayout(2.5, (4, 2)))  # 8 free cells
    with pytest.raises(ScenarioError, match="could not place 5 vehicles in this lot: it has 8 free cells"):
        random_scenario(5, 1, lot=lot)
    with pytest.raises(ScenarioError, match="at most 8"):
        random_scenario(MAX_VEHICLES + 1, 1)
    with pytest.raises(ScenarioError, match="must have 1-64 cells a side"):
        random_scenario(2, 1, lot=Lot(Polytope.box((0, 10), (0, 5)), (), GridLayout(2.5, (10**6, 2))))


@pytest.mark.parametrize("text, phrase", [
    (DEEP_TOML, "nested deeper than the 32 levels"),
    (f"total_steps = {BIG}", "total_steps = an integer of 400 digits is beyond a 64-bit whole number"),
    ("paper_mix_weights = [" + BIG + ", 1, 1, 1]", "paper_mix_weights[0] must be a finite number"),
    ("x = " + "9" * 5000, "invalid TOML"),
    ('paper_mix_weights = {a = 1}', "config.toml: "),
])
def test_dqn_config_files_are_read_within_limits(text, phrase, tmp_path):
    path = tmp_path / "config.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="^[^\n]*$") as info:
        load_config(path)
    assert phrase in str(info.value)


# ---------------------------------------------------------------- 6. check_scenario_file and load_scenario


def test_check_scenario_file_lists_problems_and_load_scenario_raises_scenario_error(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(PAPER_2V.replace('id = "v1"', 'id = "a b"').replace("x = 23.75", f"x = {BIG}"))
    scenario, problems = check_scenario_file(path)
    assert scenario is None and len(problems) == 2
    for name in (path, tmp_path / "missing.toml", "/dev/zero", tmp_path, "a\0b", "x" * 5000):
        with pytest.raises(ScenarioError):
            load_scenario(name)
        assert check_scenario_file(name)[0] is None


def test_a_scenario_of_thousands_of_problems_is_one_line_and_a_bounded_list(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(PAPER_2V + "".join(f"[k{k}]\n" for k in range(5000)))
    code, out, _ = run_cli(["scenario", "check", path], capsys)
    assert code == 1 and "5000 problems" in out and "... and 4900 more" in out
    assert len(out.splitlines()) == 102
    code, _, err = run_cli(["scenario", "show", path], capsys)
    assert_one_line_error(code, err, "and 4980 more problems")
    assert len(err) < 2000


def test_edge_lots_that_pass_validation_work_in_the_grid_stages(tmp_path, capsys):
    """A lot of the most free cells, on a grid of the most cells, far from the origin, with 8 vehicles: the
    stages that scenario check vouches for render it and export it."""
    origin = (9000.0, -9000.0)
    lot = Lot(Polytope.box((9000, 9025), (-9000, -8975)), (), GridLayout(2.5, (64, 64), origin))
    assert len(lot.free_cells) == MAX_FREE_CELLS
    tasks = [task_from_placements(f"v{k}", lot, Placement((k, 0), (k, 1)), Placement((k, 9), (k, 8)))
             for k in range(MAX_VEHICLES)]
    scenario = Scenario("edge", lot, tuple(tasks))
    assert scenario_problems(scenario) == []
    from rlcr.scenario import save_scenario

    path = save_scenario(scenario, tmp_path / "edge.toml")
    for argv in (["scenario", "check", path], ["grid", "render", path, "--out", tmp_path / "g.png"],
                 ["sim", "export", path, "--out", tmp_path / "m.xml"]):
        code, out, err = run_cli(argv, capsys)
        assert code == 0, out + err


def test_a_policy_trained_on_another_grid_is_a_strategy_error_not_a_crash():
    """rlcr run falls back to the search on a StrategyError; a network's ValueError would end the run."""
    from rlcr.strategy.rollout import rollout_strategy

    class PaperGridPolicy:
        obs_mode, obs_shape = "grid", (10, 14, 14)

        def act(self, obs):
            raise AssertionError("never asked: the observations do not fit")

    lot = Lot(Polytope.box((0, 25), (0, 25)), (), GridLayout(2.5, (10, 10)))
    expected = r"shape \(10, 14, 14\), scenario 'random-2v-seed1' gives \(10, 10, 10\)"
    with pytest.raises(StrategyError, match=expected):
        rollout_strategy(random_scenario(2, 1, lot=lot), PaperGridPolicy())


def test_a_path_with_a_nul_and_an_integer_beyond_pythons_digit_limit_are_one_line_errors(tmp_path, capsys):

    from rlcr.core.userfiles import InputFileError, read_user_bytes

    with pytest.raises(InputFileError, match="NUL"):
        read_user_bytes("bad\0name.pt", "model")
    assert main(["scenario", "show", "bad\0name.toml"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    huge = tmp_path / "huge.toml"
    huge.write_text("name = \"x\"\nsafety_distance = " + "9" * 5000 + "\n")
    assert main(["scenario", "show", str(huge)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rlcr: error:") and len(err.strip().splitlines()) == 1


def test_a_closed_loop_longer_than_an_hour_is_refused():
    from rlcr.control.closed_loop import ClosedLoopConfig, ClosedLoopConfigError

    with pytest.raises(ClosedLoopConfigError, match="at most 3600 s"):
        ClosedLoopConfig(max_time=1e9)


def test_an_error_about_a_file_whose_name_holds_a_newline_stays_on_one_line(tmp_path, capsys):
    from rlcr.cli import main

    path = tmp_path / "new\nline.toml"
    path.write_text('name = "x"\n')  # no vehicles
    code = main(["scenario", "show", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "new\\nline.toml" in err, err


def test_train_resume_refuses_a_config_whose_numbers_have_the_wrong_type(tmp_path):
    from rlcr.rl.config import ConfigError, DQNConfig

    for field, value in (("seed", float("nan")), ("seed", -0.0), ("learning_rate", "fast"),
                         ("stop_on_success", 1), ("paper_mix_weights", [0.5, "x", 0.2, 0.3])):
        with pytest.raises(ConfigError, match=field):
            DQNConfig.from_dict({field: value}, "config.toml")


def test_an_audit_asking_for_a_billion_samples_a_period_is_refused():
    from rlcr.audit import AuditConfig, AuditInputError

    with pytest.raises(AuditInputError, match="min_samples_per_period"):
        AuditConfig(min_samples_per_period=10**9)
