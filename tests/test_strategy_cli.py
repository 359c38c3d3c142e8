"""`rlcr strategy`: JSON and picture of a scenario's strategy."""

import imageio.v3 as iio
import numpy as np
import pytest

from rlcr.cli import main
from rlcr.grid.render import VEHICLE_COLOURS
from rlcr.scenario import load_scenario
from rlcr.strategy.core import Strategy
from rlcr.strategy.replay import replay_strategy


def test_search_strategy_of_paper_2v_is_written_with_its_picture(tmp_path, capsys):
    out = tmp_path / "paper-2v.json"
    assert main(["strategy", "paper-2v", "--out", str(out), "--source", "search", "--grid-rule"]) == 0
    strategy = Strategy.load(out)
    assert strategy.source == "search" and strategy.lengths == {"v1": 4, "v2": 5}
    replay_strategy(load_scenario("paper-2v"), strategy)
    picture = iio.imread(tmp_path / "paper-2v.png")[..., :3]
    for front, back in VEHICLE_COLOURS[:2]:  # both vehicles drawn, front and back
        assert np.all(picture == front, axis=-1).any() and np.all(picture == back, axis=-1).any()
    printed = capsys.readouterr().out
    assert "makespan 5, total 9 steps" in printed and "v1: L = 4" in printed and "v2: L = 5" in printed


@pytest.mark.parametrize("argv, message", [
    (["strategy", "paper-2v", "--out", "s.txt", "--source", "search"], "must be a .json file"),
    (["strategy", "paper-2v", "--out", "missing/s.json", "--source", "search"], "does not exist"),
    (["strategy", "paper-2v", "--out", "s.json", "--source", "search", "--model", "m.pt"],
     "--source policy only"),
    (["strategy", "paper-2v", "--out", "s.json", "--source", "policy", "--model", "nothere.pt"],
     "no such model file"),
    (["strategy", "no-such", "--out", "s.json", "--source", "search"], "no built-in scenario"),
    (["strategy", "paper-2v", "--out", "s.json", "--source", "search", "--shielded"], "--source policy only"),
    (["run", "paper-2v", "--out", "r", "--strategy", "search", "--shielded"], "--strategy policy only"),
])
def test_bad_input_is_one_line_error(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("rlcr: error:") and message in err and err.count("\n") == 1


def test_policy_source_rolls_out_the_given_model(tmp_path, capsys):
    import torch

    from rlcr.grid.observe import Observer
    from rlcr.rl.config import NETWORKS
    from rlcr.rl.networks import build_network
    from rlcr.rl.policy import save_model

    shape = Observer("grid").shape(load_scenario("paper-2v").lot.walls)
    torch.manual_seed(0)
    model = save_model(tmp_path / "untrained.pt", build_network(NETWORKS[0], shape), {},
                       "untrained, for a test", obs_mode="grid", obs_shape=shape, network=NETWORKS[0])
    code = main(["strategy", "paper-2v", "--out", str(tmp_path / "s.json"), "--model", str(model)])
    captured = capsys.readouterr()
    # An untrained network most likely gets stuck; either way the roll-out ran and reported in the right form.
    if code == 0:
        assert f"strategy from the policy {model}" in captured.out
        assert Strategy.load(tmp_path / "s.json").source == "policy"
    else:
        assert code == 2 and "policy roll-out in scenario 'paper-2v': vehicles [" in captured.err


def test_strategy_command_reports_close_bodies_and_searches_with_bodies_apart_unless_told(tmp_path, capsys):
    from rlcr.cli import main

    assert main(["strategy", "paper-4v", "--source", "search", "--out", str(tmp_path / "a.json")]) == 0
    out = capsys.readouterr().out
    assert "bodies kept 0.3 m apart" in out and "nominal bodies closer than 0.3 m: 0 times" in out
    assert main(["strategy", "paper-4v", "--source", "search", "--grid-rule",
                 "--out", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "grid rule only" in out and "makespan 7, total 23 steps" in out
    assert "nominal bodies closer than 0.3 m: 11 times (11 overlapping)" in out
    assert main(["strategy", "paper-4v", "--grid-rule", "--out", str(tmp_path / "c.json")]) == 2
    assert "--grid-rule goes with --source search only" in capsys.readouterr().err


def test_shielded_policy_source_resolves_where_the_greedy_one_loops(tmp_path, capsys):
    from rlcr.rl.policy import GENERALIST_MODEL

    out = tmp_path / "s.json"
    argv = ["strategy", "random-4v-seed900000", "--out", str(out), "--model", str(GENERALIST_MODEL)]
    assert main(argv) == 2 and "greedy policy would loop forever" in capsys.readouterr().err
    assert main([*argv, "--shielded"]) == 0
    assert f"strategy from the policy {GENERALIST_MODEL}, shielded" in capsys.readouterr().out
    Strategy.load(out).check_against(load_scenario("random-4v-seed900000"))
