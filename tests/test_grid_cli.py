"""`rlcr grid render` and `rlcr grid play`."""

import imageio.v3 as iio
import pytest

from rlcr.cli import main
from rlcr.grid.render import VEHICLE_COLOURS


def test_render_writes_the_initial_picture(tmp_path, capsys):
    out = tmp_path / "paper-4v.png"
    assert main(["grid", "render", "paper-4v", "--out", str(out), "--pixels-per-cell", "30"]) == 0
    picture = iio.imread(out)
    assert picture.shape == (420, 420, 3)
    x, y = 6, 8  # v0's front, orange
    assert tuple(picture[(13 - y) * 30 + 15, x * 30 + 15]) == VEHICLE_COLOURS[0][0]
    assert "wrote" in capsys.readouterr().out


def test_play_writes_a_picture_per_step_and_a_strip(tmp_path, capsys):
    assert main(["grid", "play", "paper-2v", "--out", str(tmp_path / "run"), "--steps", "5", "--seed", "1",
                 "--pixels-per-cell", "8", "--strip", "3"]) == 0
    names = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert names == [f"step_{t:04d}.png" for t in range(6)] + ["strip.png"]
    assert iio.imread(tmp_path / "run" / "strip.png").shape == (112, 3 * 112 + 2 * 2, 3)
    printed = capsys.readouterr().out
    assert "5 steps of random actions (seed 1)" in printed and "v1: return" in printed


@pytest.mark.parametrize("argv, message", [
    (["grid", "render", "no-such", "--out", "x.png"], "no built-in scenario"),
    (["grid", "render", "paper-2v", "--out", "x.jpg"], "must be a .png"),
    (["grid", "render", "paper-2v", "--out", "missing/x.png"], "does not exist"),
    (["grid", "play", "paper-2v", "--out", "d", "--steps", "0"], "--steps must be at least 1"),
    (["grid", "play", "paper-2v", "--out", "d", "--pixels-per-cell", "0"], "--pixels-per-cell"),
])
def test_bad_input_is_one_line_error(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
