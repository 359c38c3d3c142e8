"""Model files: save/load round trip, and a clear ModelError for every kind of bad file."""

import os

import numpy as np
import pytest
import torch

from rlcr.cli import main as cli_main
from rlcr.core.userfiles import MAX_BINARY_BYTES
from rlcr.grid.env import ParkingGridEnv
from rlcr.rl.networks import build_network
from rlcr.rl.policy import MODEL_FORMAT_VERSION, ModelError, load_policy, save_model

GRID_SHAPE = (10, 14, 14)


def _save(path, **overrides):
    torch.manual_seed(0)
    net = build_network("grid-cnn", GRID_SHAPE)
    kw = {"obs_mode": "grid", "obs_shape": GRID_SHAPE, "network": "grid-cnn", **overrides}
    save_model(path, net, {"seed": 0}, "# card", **kw)
    return net


def test_round_trip_gives_the_same_greedy_actions(tmp_path):
    net = _save(tmp_path / "m.pt")
    policy = load_policy(tmp_path / "m.pt")
    env = ParkingGridEnv("paper-4v", obs_mode="grid")
    obs, _ = env.reset()
    batch = np.stack(list(obs.values()))
    with torch.no_grad():
        expected = net(torch.from_numpy(batch)).argmax(1).numpy()
    assert policy.obs_mode == "grid"
    assert (policy.act(batch) == expected).all()
    with pytest.raises(ValueError, match="shape"):
        policy.act(batch[:, :3])


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match="no such model file"):
        load_policy(tmp_path / "nothing.pt")


def test_truncated_file(tmp_path):
    _save(tmp_path / "m.pt")
    data = (tmp_path / "m.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="corrupt, truncated"):
        load_policy(tmp_path / "cut.pt")


def test_garbage_file(tmp_path):
    (tmp_path / "g.pt").write_bytes(b"not a model at all")
    with pytest.raises(ModelError, match="corrupt, truncated"):
        load_policy(tmp_path / "g.pt")


def test_foreign_torch_file(tmp_path):
    torch.save({"weights": torch.zeros(3)}, tmp_path / "f.pt")
    with pytest.raises(ModelError, match="not an rlcr DQN model file"):
        load_policy(tmp_path / "f.pt")


def test_wrong_version(tmp_path):
    _save(tmp_path / "m.pt")
    data = torch.load(tmp_path / "m.pt", weights_only=True)
    data["version"] = MODEL_FORMAT_VERSION + 1
    torch.save(data, tmp_path / "v.pt")
    with pytest.raises(ModelError, match=f"version {MODEL_FORMAT_VERSION + 1}"):
        load_policy(tmp_path / "v.pt")


def test_wrong_observation_shape(tmp_path):
    _save(tmp_path / "m.pt", obs_shape=(7, 14, 14))
    with pytest.raises(ModelError, match=r"shape \(7, 14, 14\)"):
        load_policy(tmp_path / "m.pt")


def test_weights_that_do_not_fit_the_network(tmp_path):
    _save(tmp_path / "m.pt")
    data = torch.load(tmp_path / "m.pt", weights_only=True)
    data["state_dict"] = {k: v[..., :1] for k, v in data["state_dict"].items()}
    torch.save(data, tmp_path / "w.pt")
    with pytest.raises(ModelError, match="weights do not fit"):
        load_policy(tmp_path / "w.pt")


def test_rgb_model_on_grid_shape_is_rejected(tmp_path):
    _save(tmp_path / "m.pt", obs_mode="rgb")
    with pytest.raises(ModelError, match="rgb observations"):
        load_policy(tmp_path / "m.pt")


class CreatesAFile:
    """Unpickled by a full unpickler, this opens (creates) the file `path`."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return open, (str(self.path), "w")


def test_a_model_whose_pickle_would_run_code_is_refused_and_the_code_does_not_run(tmp_path):
    marker = tmp_path / "ran"
    torch.save(CreatesAFile(marker), tmp_path / "evil.pt")
    with pytest.raises(ModelError, match="names code"):
        load_policy(tmp_path / "evil.pt")
    assert not marker.exists()


def _network_for_another_grid(path):
    data = torch.load(path, weights_only=True)
    data["state_dict"] = build_network("grid-cnn", (10, 20, 20)).state_dict()
    torch.save(data, path)


def _nan_weights(path):
    data = torch.load(path, weights_only=True)
    name = next(iter(data["state_dict"]))
    data["state_dict"][name] = torch.full_like(data["state_dict"][name], float("nan"))
    torch.save(data, path)


def _network_of_another_kind(path):
    data = torch.load(path, weights_only=True)
    data["network"] = "nature-cnn"  # whose kernels do not fit a 14 x 14 grid
    torch.save(data, path)


@pytest.mark.parametrize("damage, phrase", [
    (lambda p: p.write_text("weights = [1, 2, 3]\n"), "corrupt, truncated or not a torch file"),
    (lambda p: p.write_bytes(b""), "corrupt, truncated or not a torch file"),
    (lambda p: (p.unlink(), p.mkdir()), "is a folder"),
    (lambda p: (p.unlink(), os.mkfifo(p)), "not a regular file"),
    (lambda p: os.truncate(p, MAX_BINARY_BYTES + 1), "larger than"),
    (_network_for_another_grid, "weights do not fit"),
    (_network_of_another_kind, "does not take grid observations"),
    (_nan_weights, "not finite"),
])
def test_a_bad_model_file_is_a_model_error_and_a_one_line_cli_error(tmp_path, capsys, damage, phrase):
    _save(tmp_path / "m.pt")
    damage(tmp_path / "m.pt")
    with pytest.raises(ModelError, match=phrase):
        load_policy(tmp_path / "m.pt")
    code = cli_main(["strategy", "paper-2v", "--out", str(tmp_path / "s.json"), "--model",
                     str(tmp_path / "m.pt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("rlcr: error: ") and phrase in err[0], err


def test_a_training_checkpoint_given_as_a_model_is_named_as_such(tmp_path):
    from types import SimpleNamespace

    from rlcr.rl.checkpoint import Progress, save_checkpoint
    from rlcr.rl.config import DQNConfig

    net = build_network("grid-cnn", GRID_SHAPE)
    rng = np.random.default_rng(0)
    save_checkpoint(tmp_path / "checkpoint.pt", DQNConfig(), net, net, torch.optim.Adam(net.parameters()),
                    Progress(), rng, rng, SimpleNamespace(rng=rng))
    with pytest.raises(ModelError, match="a training checkpoint, not a model file"):
        load_policy(tmp_path / "checkpoint.pt")
