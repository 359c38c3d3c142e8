"""`rlcr train` end to end on a tiny budget: logs, curve, checkpoint, model, config, and --resume."""

import csv

import pytest

from rlcr.cli import main as cli_main
from rlcr.rl.config import load_config
from rlcr.rl.policy import load_policy

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

TINY = ["--total-steps", "300", "--n-worlds", "2", "--learning-starts", "100", "--batch-size", "16",
        "--buffer-size", "1000", "--eval-period", "150", "--eval-max-steps", "5", "--max-episode-steps", "20",
        "--no-progress"]


def test_smoke_training_writes_its_files_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli_main(["train", "--out", str(out), *TINY]) == 0
    for name in ("train.csv", "eval.csv", "learning_curve.png", "checkpoint.pt", "config.toml", "model.pt",
                 "model.md"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "train.csv").read_text(encoding="utf-8").splitlines()))
    columns = {"episode_return", "success", "length", "epsilon", "loss", "env_steps", "wall_time"}
    assert rows and columns <= set(rows[0])
    assert load_config(out / "config.toml").total_steps == 300
    assert load_policy(out / "model.pt").obs_mode == "grid"

    assert cli_main(["train", "--out", str(out), "--resume", "--total-steps", "500", "--no-progress"]) == 0
    assert "resumed from" in capsys.readouterr().out
    steps = [int(r["env_steps"])
             for r in csv.DictReader((out / "train.csv").read_text(encoding="utf-8").splitlines())]
    assert steps == sorted(steps) and steps[-1] > 300 and len(steps) > len(rows)


def test_resume_with_a_changed_config_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli_main(["train", "--out", str(out), *TINY]) == 0
    assert cli_main(["train", "--out", str(out), "--resume", "--gamma", "0.5", "--no-progress"]) == 2
    assert "gamma" in capsys.readouterr().err


@pytest.mark.parametrize("flags, word", [(["--gamma", "2"], "gamma"), (["--resume"], "checkpoint")])
def test_bad_training_requests_fail_cleanly(tmp_path, capsys, flags, word):
    assert cli_main(["train", "--out", str(tmp_path / "fresh"), *flags]) == 2
    assert word in capsys.readouterr().err
