"""Model files: save/load round trip, and a clear ModelError for every kind of bad file."""

import numpy as np
import pytest
import torch

from rlcr.grid.env import ParkingGridEnv
from rlcr.rl.dqn import build_network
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
    with pytest.raises(ModelError, match="corrupt or truncated"):
        load_policy(tmp_path / "cut.pt")


def test_garbage_file(tmp_path):
    (tmp_path / "g.pt").write_bytes(b"not a model at all")
    with pytest.raises(ModelError, match="corrupt or truncated"):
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
