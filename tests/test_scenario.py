import math
import subprocess
import sys

import numpy as np
import pytest

from rlcr.cli import main as cli_main
from rlcr.core.geometry import body_polytope, polytope_distance
from rlcr.scenario import (
    Placement,
    ScenarioError,
    drivable_placements,
    load_scenario,
    paper_lot,
    random_scenario,
    save_scenario,
    scenario_problems,
)

PAPER_TABLE_I = {
    # id: start (x, y, psi), target x, target y, target psi, grid start front/back, grid goal front/back
    "v0": ((16.25, 18.75, math.pi / 2), (27.5, 30), (15, 17.5), 0.0, ((6, 8), (6, 7)), ((12, 6), (11, 6))),
    "v1": ((23.75, 18.75, math.pi), (15, 17.5), (10, 12.5), -math.pi / 2, ((8, 7), (9, 7)), ((6, 3), (6, 4))),
    "v2": ((16.25, 11.25, math.pi / 2), (5, 7.5), (17.5, 20), math.pi, ((6, 5), (6, 4)), ((1, 7), (2, 7))),
    "v3": ((11.25, 16.25, 0.0), (15, 17.5), (22.5, 25), math.pi / 2, ((5, 6), (4, 6)), ((6, 10), (6, 9))),
}

FREE_CELLS = (
    {(x, y) for x in range(1, 13) for y in (6, 7)}
    | {(6, y) for y in (8, 9, 10)} | {(9, y) for y in (8, 9, 10)}
    | {(6, y) for y in (3, 4, 5)} | {(8, y) for y in (3, 4, 5)}
)


def test_paper_4v_is_table_one_exactly():
    s = load_scenario("paper-4v")
    assert s.vehicle_ids == ("v0", "v1", "v2", "v3")
    for v in s.vehicles:
        start, tx, ty, tpsi, gs, gg = PAPER_TABLE_I[v.id]
        assert (v.start.x, v.start.y) == start[:2]
        assert v.start.psi == pytest.approx(start[2], abs=1e-15)
        assert v.target.x_range == tx and v.target.y_range == ty
        assert v.target.psi == pytest.approx(tpsi, abs=1e-15)
        assert (v.grid_start.front, v.grid_start.back) == gs
        assert (v.grid_goal.front, v.grid_goal.back) == gg
    assert s.safety_distance == 0.05
    assert s.vehicle.length == pytest.approx(3.9) and s.vehicle.width == 1.8 and s.vehicle.wheelbase == 2.5


def test_sub_scenarios_are_subsets_that_still_swap():
    full = load_scenario("paper-4v")
    for name, ids in (("paper-3v", ("v0", "v1", "v2")), ("paper-2v", ("v1", "v2"))):
        s = load_scenario(name)
        assert s.vehicle_ids == ids
        assert all(s.task(i) == full.task(i) for i in ids)
        # v2 starts in the spot v1 must park in: v2 has to leave before v1 can arrive
        starts = set(s.task("v2").grid_start.cells)
        assert starts & set(s.task("v1").grid_goal.cells)


def test_grid_has_exactly_the_36_free_cells():
    assert set(paper_lot().free_cells) == FREE_CELLS


def test_grid_walls_agree_with_obstacles_and_geofence():
    lot = paper_lot()
    for i in range(14):
        for j in range(14):
            box = lot.grid.cell_box((i, j))
            inside = all(lot.geofence.contains(p) for p in box.vertices)
            touched = any(polytope_distance(box, o.polytope) < 0 for o in lot.obstacles)
            assert lot.walls[i, j] == (not inside or touched), (i, j)
    # every free spot of facts.md is a free column of cells, and no obstacle reaches into the aisle cells
    for cell in FREE_CELLS:
        assert all(polytope_distance(lot.grid.cell_box(cell), o.polytope) >= 0 for o in lot.obstacles)


@pytest.mark.parametrize("name", ["paper-4v", "paper-3v", "paper-2v"])
def test_toml_round_trip_builtin(tmp_path, name):
    s = load_scenario(name)
    path = save_scenario(s, tmp_path / "s.toml")
    assert load_scenario(path) == s


def test_toml_round_trip_custom_lot(tmp_path):
    s = load_scenario("paper-2v")
    text = save_scenario(s, tmp_path / "a.toml").read_text()
    custom = text.replace('lot = "paper"', "")
    custom += ("\n[lot]\ncell_size = 2.5\ngrid_shape = [14, 14]\n"
               "geofence = { x = [2.5, 32.5], y = [7.5, 27.5] }\n")
    for o in paper_lot().obstacles:
        (x0, x1), (y0, y1) = o.polytope.bounds()
        custom += f'[[lot.obstacles]]\nname = "{o.name}"\nx = [{x0}, {x1}]\ny = [{y0}, {y1}]\n'
    (tmp_path / "b.toml").write_text(custom)
    loaded = load_scenario(tmp_path / "b.toml")
    assert loaded.lot == paper_lot()
    assert load_scenario(save_scenario(loaded, tmp_path / "c.toml")) == loaded


@pytest.mark.slow
def test_random_scenario_is_seeded_and_valid():
    for n in (1, 2, 3, 4, 6):
        for seed in range(5):
            a, b = random_scenario(n, seed), random_scenario(n, seed)
            assert a == b
            assert len(a.vehicles) == n
            assert scenario_problems(a) == []
            starts = [c for v in a.vehicles for c in v.grid_start.cells]
            goals = [c for v in a.vehicles for c in v.grid_goal.cells]
            assert len(set(starts)) == 2 * n and len(set(goals)) == 2 * n
            assert all(v.grid_start.is_axis_aligned and v.grid_goal.is_axis_aligned for v in a.vehicles)
            for v in a.vehicles:
                body = body_polytope(v.start.as_state(), a.vehicle)
                assert all(polytope_distance(body, o.polytope) >= a.safety_distance for o in a.lot.obstacles)
    assert random_scenario(4, 1) != random_scenario(4, 2)


def test_random_scenarios_are_solvable():
    from rlcr.strategy.search import search_strategy

    drivable = set(drivable_placements(paper_lot()))
    assert len(drivable) == 80  # the 92 clear axis-aligned placements less the 12 crosswise in the aisle ends
    for n in (2, 3, 4):
        for seed in range(6):
            s = random_scenario(n, seed)
            assert all(v.grid_start in drivable and v.grid_goal in drivable for v in s.vehicles)
            strategy = search_strategy(s).strategy
            assert strategy.vehicle_ids == s.vehicle_ids


def test_random_scenario_rejects_bad_counts():
    with pytest.raises(ScenarioError, match="positive integer"):
        random_scenario(0, 1)
    with pytest.raises(ScenarioError, match="at most 8"):
        random_scenario(18, 1)
    with pytest.raises(ScenarioError, match="could not place"):
        random_scenario(8, 1, max_tries=20)


def _write_variant(tmp_path, old, new, name="paper-4v"):
    text = save_scenario(load_scenario(name), tmp_path / "base.toml").read_text()
    assert old in text, old
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("front = [\n    6,\n    8,\n]", "front = [\n    14,\n    8,\n]",
         "vehicle 'v0': grid_start.front (14, 8) is off the 14 x 14 grid"),
        ("front = [\n    6,\n    8,\n]", "front = [\n    7,\n    8,\n]",
         "vehicle 'v0': grid_start.front (7, 8) is a wall cell"),
        ("front = [\n    12,\n    6,\n]", "front = [\n    9,\n    6,\n]",
         "vehicle 'v0': grid_goal: front (9, 6) and back (11, 6) are not adjacent"),
        ("x = 16.25\ny = 18.75", "x = 16.25\ny = 17.25",
         "start rear axle (16.25, 17.25) is not in grid_start.back (6, 7)"),
        ("heading_deg = 0.0\n\n[vehicles.grid_start]", "\n[vehicles.grid_start]",
         "vehicle 'v0'.target: missing 'heading_deg'"),
        ("id = \"v0\"", "id = \"v0\"\ncolour = \"red\"", "unknown key 'colour'"),
        ("safety_distance = 0.05", "safety_distance = \"small\"",
         "scenario.safety_distance must be a number"),
        ("safety_distance = 0.05", "safety_distance = nan",
         "scenario.safety_distance must be a finite number"),
        ("x = 16.25\ny = 18.75", "x = inf\ny = 18.75", "vehicle 'v0'.start.x must be a finite number"),
        ("wheelbase = 2.5", "wheelbase = -1.0", "vehicle.wheelbase must be > 0"),
    ],
)
def test_validation_names_vehicle_and_field(tmp_path, old, new, message):
    path = _write_variant(tmp_path, old, new)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert any(message in p for p in info.value.problems), info.value.problems


def test_two_vehicles_on_one_cell_and_colliding_goals(tmp_path):
    text = save_scenario(load_scenario("paper-2v"), tmp_path / "a.toml").read_text()
    # v2's goal moved onto v1's goal cells
    text = text.replace("front = [\n    1,\n    7,\n]\nback = [\n    2,\n    7,\n]",
                        "front = [\n    6,\n    3,\n]\nback = [\n    6,\n    4,\n]")
    (tmp_path / "b.toml").write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "b.toml")
    assert any("goals collide" in p and "vehicle 'v2'" in p for p in info.value.problems), info.value.problems


def test_malformed_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[vehicles]\n")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="no built-in scenario or file named 'nope'"):
        load_scenario("nope")
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.raises(ScenarioError, match="missing 'vehicles'"):
        load_scenario(empty)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError, match="not a UTF-8"):
        load_scenario(binary)


def test_cli_scenario_check(tmp_path, capsys):
    assert cli_main(["scenario", "check", "paper-4v"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ok\n") and "4 vehicles" in out
    path = _write_variant(tmp_path, "id = \"v0\"", "id = \"v0\"\ncolour = \"red\"")
    assert cli_main(["scenario", "check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "1 problem" in out and "unknown key 'colour'" in out
    assert cli_main(["scenario", "show", "nope"]) == 2
    assert "rlcr: error:" in capsys.readouterr().err


def test_cli_entry_point_runs_without_traceback(tmp_path):
    result = subprocess.run([sys.executable, "-m", "rlcr.cli", "scenario", "check",
                             str(tmp_path / "missing.toml")], capture_output=True, text=True, check=False)
    assert result.returncode == 1
    assert "Traceback" not in result.stderr and "no built-in scenario or file" in result.stdout


def test_placement_heading():
    assert Placement((6, 8), (6, 7)).heading == pytest.approx(math.pi / 2)
    assert Placement((7, 8), (6, 7)).heading == pytest.approx(math.pi / 4)
    assert not Placement((6, 9), (6, 7)).is_adjacent
    np.testing.assert_allclose(paper_lot().grid.cell_center((6, 7)), [16.25, 18.75])
