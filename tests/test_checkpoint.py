"""Training checkpoints: tensors and plain data only, checked on resume; a bad one is a one-line error,
exit 2, and nothing in it runs."""

from __future__ import annotations

import os
import pickle
import shutil
import zipfile
from pathlib import Path

import pytest
import torch
from conftest import assert_one_line_error

from rlcr.cli import main
from rlcr.rl import checkpoint, dqn, networks
from rlcr.rl.config import load_config

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

TINY = ["--total-steps", "120", "--n-worlds", "2", "--learning-starts", "40", "--batch-size", "16",
        "--buffer-size", "1000", "--eval-period", "0", "--eval-max-steps", "3", "--max-episode-steps", "20",
        "--no-progress"]


class CreatesAFile:
    """Unpickled by a full unpickler, this opens (creates) the file `path`."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return open, (str(self.path), "w")


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("trained")
    (folder / "quick.toml").write_text('eval_scenarios = ["paper-2v"]\n')
    assert main(["train", "--out", str(folder / "run"), "--config", str(folder / "quick.toml"), *TINY]) == 0
    return folder / "run"


@pytest.fixture
def run(trained, tmp_path) -> Path:
    """A copy of the trained run's folder, to damage."""
    return Path(shutil.copytree(trained, tmp_path / "run"))


def resume(run: Path, capsys) -> tuple[int, str]:
    code = main(["train", "--out", str(run), "--resume", "--total-steps", "160", "--no-progress"])
    return code, capsys.readouterr().err


def test_the_checkpoint_is_plain_data_and_loads_back_as_it_was_saved(trained):
    data = torch.load(trained / "checkpoint.pt", weights_only=True)  # raises on anything but plain data
    assert data["format"] == checkpoint.CHECKPOINT_FORMAT
    assert data["version"] == checkpoint.CHECKPOINT_FORMAT_VERSION
    config = load_config(trained / "config.toml")
    online = networks.build_network(config.network, (10, 14, 14))
    optimizer = torch.optim.Adam(online.parameters(), lr=config.learning_rate)
    ckpt = checkpoint.load_checkpoint(trained / "checkpoint.pt", config, online, optimizer)
    assert all(torch.equal(ckpt.online[k], v) for k, v in data["online"].items())
    assert ckpt.progress.env_steps == data["progress"]["env_steps"] > 0
    assert ckpt.explore_rng == data["explore_rng"] and torch.equal(ckpt.torch_rng, data["torch_rng"])
    optimizer.load_state_dict(ckpt.optimizer)
    assert optimizer.state_dict()["state"][0]["exp_avg"].equal(data["optimizer"]["state"][0]["exp_avg"])


def test_a_checkpoint_whose_pickle_would_run_code_is_refused_and_the_code_does_not_run(run, tmp_path, capsys):
    marker = tmp_path / "ran"
    for write in (lambda p: torch.save(CreatesAFile(marker), p),
                  lambda p: p.write_bytes(pickle.dumps(CreatesAFile(marker), protocol=2)),
                  lambda p: p.write_bytes(pickle.dumps({"online": CreatesAFile(marker)}))):
        write(run / "checkpoint.pt")
        code, err = resume(run, capsys)
        assert_one_line_error(code, err, "not a readable checkpoint file", exit_code=2)
        assert not marker.exists()


def _zip_of_text(path: Path) -> None:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("notes.txt", "hello")


@pytest.mark.parametrize("damage, phrase", [
    (lambda p: p.write_bytes(b""), "not a readable checkpoint file"),
    (lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), "not a readable checkpoint file"),
    (lambda p: p.write_text("step = 3\nweights = [1, 2]\n"), "not a readable checkpoint file"),
    (_zip_of_text, "not a readable checkpoint file"),
    (lambda p: shutil.copy(p.parent / "model.pt", p), "a model file, not a training checkpoint"),
    (lambda p: torch.save({"weights": torch.zeros(3)}, p), "not an rlcr training checkpoint"),
    (lambda p: torch.save([1, 2, 3], p), "not an rlcr training checkpoint"),
    (lambda p: (p.unlink(), p.mkdir()), "is a folder"),
    (lambda p: (p.unlink(), os.mkfifo(p)), "not a regular file"),
])
def test_a_file_that_is_not_a_checkpoint_is_a_one_line_error(run, capsys, damage, phrase):
    damage(run / "checkpoint.pt")
    code, err = resume(run, capsys)
    assert_one_line_error(code, err, phrase, exit_code=2)


def _edited(path: Path, edit) -> None:
    data = torch.load(path, weights_only=True)
    edit(data)
    torch.save(data, path)


def _set(*keys_and_value):
    *keys, value = keys_and_value

    def edit(data):
        for key in keys[:-1]:
            data = data[key]
        data[keys[-1]] = value
    return edit


def _first_weight(data) -> str:
    return next(iter(data["online"]))


def _old_format(data) -> None:
    del data["format"], data["version"]


@pytest.mark.parametrize("edit, phrase", [
    (_old_format, "older rlcr"),
    (_set("version", 2), "checkpoint format version 2"),
    (lambda d: d.pop("torch_rng"), "missing torch_rng"),
    (_set("surprise", 1), "unexpected surprise"),
    (_set("config", "gamma = 0.5"), "entry 'config'"),
    (_set("config", "gamma", 0.5), "the config differs in gamma"),
    (_set("config", "gamma", "high"), "config"),
    (lambda d: d["online"].update({_first_weight(d): torch.zeros(3)}), "shape (3,)"),
    (lambda d: d["target"][_first_weight(d)].fill_(float("nan")), "not finite"),
    (lambda d: d["online"].pop(_first_weight(d)), "weights do not fit"),
    (lambda d: d["online"].update({_first_weight(d): [1.0]}), "not a dense tensor"),
    (lambda d: d["optimizer"]["state"][0].update(exp_avg=torch.zeros(2)), "exp_avg of parameter 0"),
    (lambda d: d["optimizer"]["state"][0]["exp_avg_sq"].fill_(-1.0), "negative"),
    (lambda d: d["optimizer"]["state"].update({99: {}}), "parameter 99"),
    (lambda d: d["optimizer"]["state"][0].update(step=torch.tensor(-1.0)), "step count"),
    (lambda d: d["optimizer"]["param_groups"][0].update(params=[0]), "parameter groups"),
    (_set("progress", "env_steps", -5), "env_steps -5"),
    (_set("progress", "episodes", True), "episodes True"),
    (_set("progress", "wall_time", float("nan")), "wall_time"),
    (_set("progress", "first_resolved", {"paper-2v": ("soon", 1.0)}), "first_resolved"),
    (lambda d: d["progress"].pop("world_steps"), "entry 'progress'"),
    (_set("explore_rng", "state", "state", -1), "entry 'explore_rng'"),
    (_set("batch_rng", "bit_generator", "MT19937"), "entry 'batch_rng'"),
    (_set("env_rng", "state", "inc", "1"), "entry 'env_rng'"),
    (_set("torch_rng", torch.zeros(10, dtype=torch.uint8)), "entry 'torch_rng'"),
])
def test_a_checkpoint_with_a_bad_entry_is_a_one_line_error_naming_it(run, capsys, edit, phrase):
    _edited(run / "checkpoint.pt", edit)
    code, err = resume(run, capsys)
    assert_one_line_error(code, err, phrase, exit_code=2)


def test_an_untouched_checkpoint_still_resumes(run, capsys):
    code = main(["train", "--out", str(run), "--resume", "--total-steps", "160", "--no-progress"])
    assert code == 0 and "resumed from" in capsys.readouterr().out


def test_the_library_raises_a_checkpoint_error_that_is_an_rlcr_error(run):
    from rlcr.core.errors import RlcrError

    (run / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(checkpoint.CheckpointError) as caught:
        dqn.train(load_config(run / "config.toml"), run, resume=True, progress_bar=False, log=lambda m: None)
    assert isinstance(caught.value, RlcrError) and caught.value.exit_code == 2
