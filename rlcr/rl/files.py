"""The torch files of rl, model files and training checkpoints: their format tags and their one reader.

Both tags live here so that each reader can name the other kind of file when it is given one by mistake.
Both kinds are read by `read_torch_file`: the bytes through rlcr.core.userfiles (a regular file within the
size limit), unpickled with `weights_only=True`, so no code in a file runs.
"""

from __future__ import annotations

import io
import pickle
import re
import warnings
from pathlib import Path

import torch

from rlcr.core.errors import RlcrError
from rlcr.core.userfiles import InputFileError, read_user_bytes

MODEL_FORMAT = "rlcr-dqn"
"""The format tag of a model file (rlcr.rl.policy)."""
CHECKPOINT_FORMAT = "rlcr-dqn-checkpoint"
"""The format tag of a training checkpoint (rlcr.rl.checkpoint)."""


def read_torch_file(path: str | Path, what: str, error: type[RlcrError]) -> object:
    """The contents of a torch file of the user's (a `what` file), tensors and plain data only.

    Unpickled with `weights_only=True`, so a file naming any other class or function is refused before
    anything in it runs. Every problem (missing, a folder or a pipe, too large, empty, truncated, not a torch
    file, code inside) is raised as `error` with a one-line message naming the file.
    """
    try:
        data = read_user_bytes(path, what)
    except InputFileError as exc:
        raise error(str(exc)) from None
    try:
        with warnings.catch_warnings():  # torch warns about odd pickle protocols: the error below says it all
            warnings.simplefilter("ignore")
            return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch.load of a foreign file fails in many ways, all one error
        raise error(f"{path}: not a readable {what} file ({_load_failure(exc)})") from None


def _load_failure(exc: Exception) -> str:
    """One line on why torch.load failed, without torch's advice to load the file with weights_only=False."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    if lines and lines[0].startswith("Weights only load failed"):
        advice = ("Please file an issue", "Check the documentation")
        lines = [line for line in lines[1:] if not line.startswith(advice)]
        if any("GLOBAL" in line for line in lines):
            return f"it names code, not only tensors and plain data, and is refused unread: {lines[0]}"
    reason = re.sub(r"^\[enforce fail at [^\]]*\]\s*\.?\s*", "", lines[0]) if lines else ""
    if not isinstance(exc, RuntimeError | pickle.UnpicklingError):
        reason = f"{type(exc).__name__} {reason}".strip()
    return f"corrupt, truncated or not a torch file: {reason.split('. ')[0]}"
