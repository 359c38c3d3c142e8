"""Files of a run folder that several stages read: the sampled trajectories and the scenario.

`trajectories.npz` holds
- `t` (T,): sample times in s, increasing, control steps and the plant's sub-samples between them;
- `states` (V, T, 5): x, y, psi, v, delta of the plant at those times;
- `inputs` (V, T, 2): a, omega applied at those times (zero-order hold over the control period);
- `vehicles` (V,): vehicle ids, in the order of the first axis;
- `control_period` (): the control period in s;
- `contact_pairs` (K, 2) and `contact_counts` (K,): contacts the plant reported, per pair of bodies
  (for MuJoCo: physics steps in contact); K = 0 when there were none or the plant does not detect contacts.
The scenario is `scenario.toml` (`rlcr.scenario.save_scenario`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rlcr.scenario import Scenario, load_scenario, save_scenario

TRAJECTORIES_FILE = "trajectories.npz"
SCENARIO_FILE = "scenario.toml"


class RunFileError(ValueError):
    """A run file that is missing or malformed."""


@dataclass(frozen=True)
class Trajectories:
    t: np.ndarray  # (T,)
    states: np.ndarray  # (V, T, 5)
    inputs: np.ndarray  # (V, T, 2)
    vehicles: tuple[str, ...]
    control_period: float
    contacts: dict[tuple[str, str], int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = trajectory_problems(self)
        if problems:
            raise RunFileError("trajectories: " + "; ".join(problems))


def trajectory_problems(tr: Trajectories) -> list[str]:
    t, states, inputs = np.asarray(tr.t), np.asarray(tr.states), np.asarray(tr.inputs)
    problems = []
    if t.ndim != 1 or t.size < 2:
        problems.append(f"t must have shape (T,) with T >= 2, got {t.shape}")
    elif not np.all(np.diff(t) > 0):
        problems.append("t must be strictly increasing")
    V, T = len(tr.vehicles), t.shape[0] if t.ndim == 1 else -1
    if states.shape != (V, T, 5):
        problems.append(f"states must have shape (V, T, 5) = ({V}, {T}, 5), got {states.shape}")
    if inputs.shape != (V, T, 2):
        problems.append(f"inputs must have shape (V, T, 2) = ({V}, {T}, 2), got {inputs.shape}")
    if len(set(tr.vehicles)) != V:
        problems.append(f"vehicle ids must be unique, got {list(tr.vehicles)}")
    if not np.isfinite(states).all() or not np.isfinite(inputs).all():
        problems.append("states and inputs must be finite")
    if not (np.isfinite(tr.control_period) and tr.control_period > 0):
        problems.append(f"control_period must be > 0, got {tr.control_period}")
    return problems


def interpolate_states(t: np.ndarray, states: np.ndarray, times: np.ndarray) -> np.ndarray:
    """States (V, T, n) sampled at t, linearly interpolated at `times` (clamped to [t0, tT]); the heading
    (column 2) is interpolated along the shorter way round. Returns (V, len(times), n)."""
    unwrapped = np.array(states, dtype=float)
    unwrapped[..., 2] = np.unwrap(unwrapped[..., 2], axis=1)
    return np.stack([np.stack([np.interp(times, t, unwrapped[v, :, j]) for j in range(unwrapped.shape[2])], -1)
                     for v in range(unwrapped.shape[0])])


def save_trajectories(trajectories: Trajectories, path: str | Path) -> Path:
    """Write `trajectories.npz` (into `path` if it is a folder)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAJECTORIES_FILE
    pairs = sorted(trajectories.contacts)
    np.savez_compressed(
        path, t=np.asarray(trajectories.t, dtype=float), states=np.asarray(trajectories.states, dtype=float),
        inputs=np.asarray(trajectories.inputs, dtype=float), vehicles=np.array(trajectories.vehicles, dtype=str),
        control_period=np.float64(trajectories.control_period),
        contact_pairs=np.array(pairs, dtype=str).reshape(len(pairs), 2),
        contact_counts=np.array([trajectories.contacts[p] for p in pairs], dtype=np.int64),
    )
    return path


def load_trajectories(path: str | Path) -> Trajectories:
    """Read `trajectories.npz` (from `path` or from the folder `path`)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAJECTORIES_FILE
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    required = ("t", "states", "inputs", "vehicles", "control_period", "contact_pairs", "contact_counts")
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in required if k not in data]
        if missing:
            raise RunFileError(f"{path}: missing arrays {missing}")
        pairs, counts = data["contact_pairs"], data["contact_counts"]
        if pairs.ndim != 2 or pairs.shape[1:] != (2,) or counts.shape != (pairs.shape[0],):
            raise RunFileError(f"{path}: contact_pairs must be (K, 2) and contact_counts (K,)")
        try:
            return Trajectories(
                t=data["t"], states=data["states"], inputs=data["inputs"],
                vehicles=tuple(str(v) for v in data["vehicles"]), control_period=float(data["control_period"]),
                contacts={(str(a), str(b)): int(c) for (a, b), c in zip(pairs, counts)},
            )
        except RunFileError as exc:
            raise RunFileError(f"{path}: {exc}") from None


def save_run_scenario(scenario: Scenario, run_dir: str | Path) -> Path:
    return save_scenario(scenario, Path(run_dir) / SCENARIO_FILE)


def load_run_scenario(run_dir: str | Path) -> Scenario:
    path = Path(run_dir) / SCENARIO_FILE
    if not path.exists():
        raise RunFileError(f"{path}: no such file (a run folder holds the scenario as {SCENARIO_FILE})")
    return load_scenario(path)
