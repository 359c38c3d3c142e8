"""Training checkpoints: what a run saves to be resumed, and the checks a checkpoint passes before it is used.

A checkpoint (`torch.save` of a plain dict of tensors and plain data, read with `weights_only=True`, so no
code in it runs) holds the config, both networks' weights, Adam's moments, the run's counters and the states
of its generators; the replay buffer is not saved. `load_checkpoint` checks every entry against the run it is
to continue and raises CheckpointError naming the file and the problem.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from rlcr.rl.config import ConfigError, DQNConfig
from rlcr.rl.files import CHECKPOINT_FORMAT, MODEL_FORMAT, read_torch_file


@dataclass
class Progress:
    """The counters of a run, saved in checkpoints; `first_resolved` maps an evaluation scenario to
    (env_steps, wall_time) of its first greedy resolution."""

    env_steps: int = 0
    world_steps: int = 0
    gradient_steps: int = 0
    episodes: int = 0
    wall_time: float = 0.0
    next_eval: int = 0
    next_checkpoint: int = 0
    first_resolved: dict = field(default_factory=dict)


CHECKPOINT_FORMAT_VERSION = 1
"""Version 1: tensors and plain data only, read with weights_only=True. Older checkpoints (no format entry)
needed a full unpickler, which runs whatever code a file names, and are refused."""
CHECKPOINT_ENTRIES = ("format", "version", "config", "online", "target", "optimizer", "progress",
                      "explore_rng", "batch_rng", "env_rng", "torch_rng")
ADAM_STATE_KEYS = frozenset({"step", "exp_avg", "exp_avg_sq"})
"""What Adam (without amsgrad, as `train` builds it) keeps per parameter."""
RNG_INT_BOUND = 2 ** 128
"""The integers of a PCG64 state (state and increment) are 128-bit."""


class CheckpointError(ConfigError):
    """A checkpoint a run cannot resume from; the message names the file and the problem."""


@dataclass(frozen=True)
class Checkpoint:
    """The checked contents of a checkpoint: what resuming restores (the replay buffer is not saved)."""

    online: dict[str, torch.Tensor]
    target: dict[str, torch.Tensor]
    optimizer: dict  # for Optimizer.load_state_dict: the saved moments, the hyperparameters of the config
    progress: Progress
    explore_rng: dict  # numpy bit_generator states: dicts of strings and ints
    batch_rng: dict
    env_rng: dict
    torch_rng: torch.Tensor  # uint8, as torch.get_rng_state() gives it

    def restore(self, online: nn.Module, target: nn.Module, optimizer: torch.optim.Optimizer,
                explore_rng: np.random.Generator, batch_rng: np.random.Generator, env) -> Progress:
        """Load the saved state into a run's fresh networks, optimizer and generators (torch's, and `env.rng`
        of the vector env); returns the run's counters."""
        online.load_state_dict(self.online)
        target.load_state_dict(self.target)
        optimizer.load_state_dict(self.optimizer)
        explore_rng.bit_generator.state = self.explore_rng
        batch_rng.bit_generator.state = self.batch_rng
        torch.set_rng_state(self.torch_rng)
        env.rng.bit_generator.state = self.env_rng
        return self.progress


def save_checkpoint(path: Path, config: DQNConfig, online: nn.Module, target: nn.Module,
                    optimizer: torch.optim.Optimizer, state: Progress, explore_rng: np.random.Generator,
                    batch_rng: np.random.Generator, env) -> None:
    """Write the run's state as tensors and plain data (readable with weights_only=True); `env` is the vector
    env, whose generator `env.rng` is saved."""
    tmp = path.with_suffix(".tmp")
    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_FORMAT_VERSION, "config": config.to_dict(),
                "online": dict(online.state_dict()), "target": dict(target.state_dict()),
                "optimizer": optimizer.state_dict(), "progress": asdict(state),
                "explore_rng": explore_rng.bit_generator.state, "batch_rng": batch_rng.bit_generator.state,
                "env_rng": env.rng.bit_generator.state, "torch_rng": torch.get_rng_state()}, tmp)
    tmp.replace(path)  # a crash mid-write never leaves a broken checkpoint behind


def load_checkpoint(path: Path, config: DQNConfig, online: nn.Module,
                    optimizer: torch.optim.Optimizer) -> Checkpoint:
    """The checked checkpoint of a run of `config` training `online` with `optimizer` (both fresh).

    Read with weights_only=True (no code in the file runs), then every entry is checked against the run it
    is to continue: the config (only total_steps may differ), the weights' names, shapes and dtypes, Adam's
    moments, the counters and the generator states. Raises CheckpointError naming the problem.
    """
    if not path.exists():
        raise CheckpointError(f"cannot resume: {path} does not exist")

    def bad(problem: str) -> CheckpointError:
        return CheckpointError(f"{path}: {problem}")

    data = read_torch_file(path, "checkpoint", CheckpointError)
    if not isinstance(data, dict):
        raise bad(f"not an rlcr training checkpoint (it holds a {type(data).__name__})")
    if data.get("format") == MODEL_FORMAT:
        raise bad("a model file, not a training checkpoint (a run resumes from the checkpoint.pt it wrote)")
    if "format" not in data and {"online", "optimizer", "progress"} <= set(data):
        raise bad("a checkpoint of an older rlcr, which only a loader that may run code could read; it is "
                  "refused: start the run afresh (its model.pt still loads)")
    if data.get("format") != CHECKPOINT_FORMAT:
        raise bad(f"not an rlcr training checkpoint (no format {CHECKPOINT_FORMAT!r})")
    if data.get("version") != CHECKPOINT_FORMAT_VERSION:
        raise bad(f"checkpoint format version {data.get('version')!r}, this rlcr reads version "
                  f"{CHECKPOINT_FORMAT_VERSION}")
    if set(data) != set(CHECKPOINT_ENTRIES):
        missing = sorted(set(CHECKPOINT_ENTRIES) - set(data))
        extra = sorted(map(str, set(data) - set(CHECKPOINT_ENTRIES)))
        raise bad("entries " + "; ".join(f"{kind} {', '.join(names)}" for kind, names in
                                          (("missing", missing), ("unexpected", extra)) if names))

    raw = data["config"]
    if not isinstance(raw, dict) or not all(isinstance(k, str) for k in raw):
        raise bad("entry 'config' is not a table of DQNConfig fields")
    try:
        saved = DQNConfig.from_dict(raw, f"{path}: config")
    except ConfigError as exc:
        message = str(exc) if str(exc).startswith(str(path)) else f"{path}: config: {exc}"
        raise CheckpointError(message) from None
    changed = [f.name for f in fields(DQNConfig) if f.name != "total_steps"
               and getattr(saved, f.name) != getattr(config, f.name)]
    if changed:
        raise CheckpointError(f"cannot resume {path}: the config differs in {', '.join(changed)} (only "
                              "total_steps may change on resume)")

    expected = online.state_dict()
    weights = {name: _checked_weights(data[name], expected, bad, name) for name in ("online", "target")}
    rngs = [_checked_numpy_state(data[name], bad, name) for name in ("explore_rng", "batch_rng", "env_rng")]
    moments = _checked_optimizer(data["optimizer"], optimizer, bad)
    return Checkpoint(weights["online"], weights["target"], moments, _checked_progress(data["progress"], bad),
                      *rngs, _checked_torch_state(data["torch_rng"], bad))


Bad = Callable[[str], CheckpointError]


def _checked_tensor(value: object, like: torch.Tensor, bad: Bad, what: str) -> torch.Tensor:
    """`value` as a finite tensor of the shape and dtype of `like`."""
    if not isinstance(value, torch.Tensor) or value.layout != torch.strided:
        raise bad(f"{what} is a {type(value).__name__}, not a dense tensor")
    if value.shape != like.shape or value.dtype != like.dtype:
        raise bad(f"{what} is a {value.dtype} tensor of shape {tuple(value.shape)}, the network's is a "
                  f"{like.dtype} tensor of shape {tuple(like.shape)}")
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise bad(f"{what} is not finite (NaN or infinite)")
    return value


def _checked_weights(value: object, expected: dict[str, torch.Tensor], bad: Bad, name: str) -> dict:
    if not isinstance(value, dict):
        raise bad(f"entry {name!r} is a {type(value).__name__}, not the network's weights")
    if set(value) != set(expected):
        odd = sorted(map(str, set(value) ^ set(expected)))
        raise bad(f"the {name} weights do not fit the network (names {', '.join(odd[:4])}"
                  f"{', ...' if len(odd) > 4 else ''} differ)")
    return {k: _checked_tensor(value[k], like, bad, f"{name} weight {k!r}") for k, like in expected.items()}


def _checked_optimizer(value: object, optimizer: torch.optim.Optimizer, bad: Bad) -> dict:
    """Adam's saved moments for `optimizer` (fresh), with its own hyperparameters (those of the config)."""
    fresh = optimizer.state_dict()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if not isinstance(value, dict) or set(value) != {"state", "param_groups"}:
        raise bad("entry 'optimizer' is not an optimizer state (state and param_groups)")
    groups = value["param_groups"]
    if (not isinstance(groups, list) or len(groups) != len(fresh["param_groups"])
            or any(not isinstance(g, dict) or g.get("params") != f["params"]
                   for g, f in zip(groups, fresh["param_groups"]))):
        raise bad(f"the optimizer's parameter groups do not fit the network's {len(params)} parameters")
    state = value["state"]
    if not isinstance(state, dict):
        raise bad("the optimizer's state is not a table of parameters")
    checked = {}
    for index, moments in state.items():
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(params):
            raise bad(f"the optimizer's state names parameter {index!r}; the network has {len(params)}")
        if not isinstance(moments, dict) or set(moments) != ADAM_STATE_KEYS:
            raise bad(f"the optimizer's state of parameter {index} is not Adam's "
                      f"({', '.join(sorted(ADAM_STATE_KEYS))})")
        step = moments["step"]
        if (not isinstance(step, torch.Tensor) or step.layout != torch.strided or step.dim() != 0
                or not step.is_floating_point() or not bool(torch.isfinite(step)) or float(step) < 0):
            raise bad(f"the optimizer's step count of parameter {index} is not a number >= 0")
        like = params[index].detach()
        mean = _checked_tensor(moments["exp_avg"], like, bad, f"Adam's exp_avg of parameter {index}")
        squares = _checked_tensor(moments["exp_avg_sq"], like, bad, f"Adam's exp_avg_sq of parameter {index}")
        if bool((squares < 0).any()):
            raise bad(f"Adam's exp_avg_sq of parameter {index} has negative entries")
        checked[index] = {"step": step, "exp_avg": mean, "exp_avg_sq": squares}
    return {"state": checked, "param_groups": fresh["param_groups"]}


def _count(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _seconds(value: object) -> bool:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    return number and math.isfinite(value) and value >= 0


def _checked_progress(value: object, bad: Bad) -> Progress:
    names = [f.name for f in fields(Progress)]
    if not isinstance(value, dict) or set(value) != set(names):
        raise bad(f"entry 'progress' does not hold the counters {', '.join(names)}")
    for name in names:
        if name == "wall_time" and not _seconds(value[name]):
            raise bad(f"progress wall_time {value[name]!r} is not a number of seconds >= 0")
        if name not in ("wall_time", "first_resolved") and not _count(value[name]):
            raise bad(f"progress counter {name} {value[name]!r} is not a whole number >= 0")
    first = value["first_resolved"]
    if not isinstance(first, dict) or not all(
            isinstance(k, str) and isinstance(v, list | tuple) and len(v) == 2 and _count(v[0])
            and _seconds(v[1]) for k, v in first.items()):
        raise bad("progress first_resolved is not a table of scenario -> (env steps, seconds)")
    return Progress(**{**value, "wall_time": float(value["wall_time"]),
                        "first_resolved": {k: (v[0], float(v[1])) for k, v in first.items()}})


def _checked_numpy_state(value: object, bad: Bad, name: str) -> dict:
    """A numpy PCG64 bit_generator state: of the form np.random.default_rng gives, and accepted by numpy."""
    template = np.random.default_rng(0).bit_generator.state

    def same_form(v: object, t: object) -> bool:
        if isinstance(t, dict):
            return isinstance(v, dict) and set(v) == set(t) and all(same_form(v[k], t[k]) for k in t)
        if isinstance(t, str):
            return v == t
        return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < RNG_INT_BOUND

    if not same_form(value, template):
        raise bad(f"entry {name!r} is not a numpy {template['bit_generator']} generator state")
    try:
        np.random.default_rng(0).bit_generator.state = value
    except (ValueError, TypeError, KeyError, OverflowError) as exc:
        raise bad(f"entry {name!r} is not a valid generator state: {exc}") from None
    return value


def _checked_torch_state(value: object, bad: Bad) -> torch.Tensor:
    like = torch.get_rng_state()
    if (not isinstance(value, torch.Tensor) or value.layout != torch.strided or value.dtype != like.dtype
            or value.shape != like.shape):
        raise bad(f"entry 'torch_rng' is not torch's generator state ({like.numel()} values of {like.dtype})")
    try:
        torch.Generator().set_state(value)
    except RuntimeError as exc:
        raise bad(f"entry 'torch_rng' is not a valid generator state: {str(exc).splitlines()[0]}") from None
    return value
