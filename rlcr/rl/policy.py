"""A trained Q-network as a greedy policy, and the model file that ships it.

A model file (`torch.save` of a plain dict, loaded with `weights_only=True`, so no code runs on load) holds:

    format          "rlcr-dqn"
    version         MODEL_FORMAT_VERSION
    obs_mode        "grid", "grid-paired" or "rgb" (rlcr.grid.observe.OBS_MODES)
    obs_shape       (C, H, W) the network was trained on
    n_actions       7
    network         a name of rlcr.rl.config.NETWORKS (rlcr.rl.networks)
    config          the DQNConfig of the training run, as a dict
    card            the model card (markdown)
    state_dict      the network's weights

`load_policy` checks every entry and raises ModelError naming the problem for a missing, corrupt, truncated
or incompatible file, read by `rlcr.rl.files.read_torch_file`: the bytes through rlcr.core.userfiles (a
regular file within the size limit), unpickled with `weights_only=True`.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

import numpy as np
import torch
from torch import nn

from rlcr.core.errors import RlcrError
from rlcr.grid.observe import Observer
from rlcr.grid.world import N_ACTIONS
from rlcr.rl.config import NETWORKS
from rlcr.rl.files import CHECKPOINT_FORMAT, MODEL_FORMAT, read_torch_file
from rlcr.rl.networks import build_network
from rlcr.scenario import paper_lot

MODEL_FORMAT_VERSION = 1
# The shipped models are package data (rlcr/models: a link to the repository's models/ in a source checkout,
# real files in a wheel), named by their real place.
MODELS_DIR = Path(str(files("rlcr") / "models")).resolve()
PAPER_MODEL = MODELS_DIR / "paper-4v.pt"  # trained on paper-4v and its sub-scenarios
GENERALIST_MODEL = MODELS_DIR / "generalist.pt"  # trained on random 1-4 vehicle scenarios
_REQUIRED = {"format": str, "version": int, "obs_mode": str, "obs_shape": (list, tuple), "n_actions": int,
             "network": str, "config": dict, "card": str, "state_dict": dict}


class ModelError(ValueError, RlcrError):
    """A model file that cannot be used; the message names the file and the problem."""


@dataclass
class GreedyPolicy:
    """argmax_a Q(o, a) for a batch of observations of one mode (the roll-out's policy protocol)."""

    net: nn.Module
    obs_mode: str
    obs_shape: tuple[int, int, int]

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.ndim != 4 or tuple(obs.shape[1:]) != self.obs_shape:
            shape = ", ".join(map(str, self.obs_shape))
            raise ValueError(f"expected a batch of {self.obs_mode} observations of shape (B, {shape}), got "
                             f"{obs.shape}")
        with torch.no_grad():
            return self.net(torch.from_numpy(np.ascontiguousarray(obs))).numpy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The greedy action (int64) of each observation of the batch."""
        return self.q_values(obs).argmax(axis=1)


def save_model(path: str | Path, net: nn.Module, config: dict, card: str, *, obs_mode: str,
               obs_shape: tuple[int, int, int], network: str) -> Path:
    """Write a model file (see the module docstring) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        "format": MODEL_FORMAT, "version": MODEL_FORMAT_VERSION, "obs_mode": obs_mode,
        "obs_shape": [int(s) for s in obs_shape], "n_actions": N_ACTIONS, "network": network,
        "config": dict(config), "card": card,
        "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
    }, path)
    return path


def read_model_file(path: str | Path) -> dict:
    """The checked contents of a model file; raises ModelError naming the problem."""
    path = Path(path)
    data = read_torch_file(path, "model", ModelError)
    if isinstance(data, dict) and data.get("format") == CHECKPOINT_FORMAT:
        raise ModelError(f"{path}: a training checkpoint, not a model file (training writes its model to "
                         "model.pt)")
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: not an rlcr DQN model file (no format {MODEL_FORMAT!r})")
    if data.get("version") != MODEL_FORMAT_VERSION:
        raise ModelError(f"{path}: model format version {data.get('version')!r}, this rlcr reads version "
                         f"{MODEL_FORMAT_VERSION}; retrain or convert the model")
    for key, kind in _REQUIRED.items():
        if not isinstance(data.get(key), kind) or isinstance(data.get(key), bool):
            raise ModelError(f"{path}: entry {key!r} is missing or not a {_kind_name(kind)}")
    if data["n_actions"] != N_ACTIONS:
        raise ModelError(f"{path}: model has {data['n_actions']} actions, the grid world has {N_ACTIONS}")
    if data["network"] not in NETWORKS:
        raise ModelError(f"{path}: unknown network {data['network']!r} (known: {', '.join(NETWORKS)})")
    try:
        expected = Observer(data["obs_mode"]).shape(paper_lot().walls)
    except ValueError as exc:
        raise ModelError(f"{path}: {exc}") from None
    if tuple(data["obs_shape"]) != expected:
        raise ModelError(f"{path}: model takes {data['obs_mode']} observations of shape "
                         f"{tuple(data['obs_shape'])}, the grid world gives {expected}")
    for name, value in data["state_dict"].items():
        if not isinstance(name, str) or not isinstance(value, torch.Tensor) or value.layout != torch.strided:
            raise ModelError(f"{path}: the weights hold {name!r}, not a named dense tensor")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ModelError(f"{path}: weight {name!r} is not finite (NaN or infinite)")
    return data


def _kind_name(kind: type | tuple[type, ...]) -> str:
    return " or ".join(k.__name__ for k in kind) if isinstance(kind, tuple) else kind.__name__


def load_policy(path: str | Path = PAPER_MODEL) -> GreedyPolicy:
    """The greedy policy of a model file; raises ModelError for a missing, corrupt or incompatible file."""
    data = read_model_file(path)
    shape = tuple(int(s) for s in data["obs_shape"])
    try:
        net = build_network(data["network"], shape, data["n_actions"])
    except (RuntimeError, ValueError) as exc:  # e.g. nature-cnn's kernels are larger than a grid observation
        raise ModelError(f"{path}: the {data['network']} network does not take {data['obs_mode']} "
                         f"observations of shape {shape}: {str(exc).splitlines()[0]}") from None
    try:
        net.load_state_dict(data["state_dict"])
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{path}: weights do not fit the {data['network']} network for {shape}: "
                         f"{str(exc).splitlines()[0]}") from None
    net.eval()
    return GreedyPolicy(net, data["obs_mode"], shape)
