"""Files of a run folder that several stages read: trajectories, scenario, references and solve records.

`trajectories.npz` holds
- `t` (T,): sample times in s, increasing, control steps and the plant's sub-samples between them;
- `states` (V, T, 5): x, y, psi, v, delta of the plant at those times;
- `inputs` (V, T, 2): a, omega applied at those times (zero-order hold over the control period);
- `vehicles` (V,): vehicle ids, in the order of the first axis;
- `control_period` (): the control period in s;
- `contact_pairs` (K, 2) and `contact_counts` (K,): contacts the plant reported, per pair of bodies
  (for MuJoCo: physics steps in contact); K = 0 when there were none or the plant does not detect contacts.
The scenario is `scenario.toml` (`rlcr.scenario.save_scenario`).

`references.npz` holds every vehicle's reference exactly, as its collocation polynomials: for vehicle k (in the
order of `vehicles`) `ref{k}_state_breaks` (E+1,), `ref{k}_state_nodes` (n,), `ref{k}_state_values` (E, n, 5),
the same three for the inputs (`ref{k}_input_*`, dimension 2), and `ref{k}_step_times` (L+1,). For quick
plotting it also holds a dense sampling: `t_dense` (M,) from 0 to the longest duration, and `states_dense`
(V, M, 5) (a reference holds its final state after its end).

`solves.csv` holds one row per vehicle and control period: vehicle, step, time_s (start of the period),
wall_time_s, iterations, status (IPOPT's), fallback (1 when the braking plan was applied).
"""

from __future__ import annotations

import csv
import math
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rlcr.errors import RlcrError
from rlcr.planning.trajectory import PiecewisePolynomial, Reference
from rlcr.scenario import Scenario, load_scenario, save_scenario

if TYPE_CHECKING:  # only for the annotation: reading run files needs no optimiser
    from rlcr.control.dmpc import SolveRecord

TRAJECTORIES_FILE = "trajectories.npz"
SCENARIO_FILE = "scenario.toml"
REFERENCES_FILE = "references.npz"
SOLVES_FILE = "solves.csv"
DENSE_REFERENCE_DT = 0.05  # s, spacing of the dense reference sampling in references.npz
PAPER_CONTROL_PERIOD = 0.1  # s, the paper's tau: the default for the period start times in solves.csv


class RunFileError(ValueError, RlcrError):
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


@contextmanager
def _npz(path: Path) -> Iterator:
    """np.load of a run's .npz; a truncated or foreign file is a RunFileError, whenever it shows."""
    try:
        with np.load(path, allow_pickle=False) as data:
            yield data
    except RunFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        reason = str(exc).strip().split(". ")[0] or type(exc).__name__
        raise RunFileError(f"{path}: not a readable .npz file (corrupt or truncated: {reason})") from None


def load_trajectories(path: str | Path) -> Trajectories:
    """Read `trajectories.npz` (from `path` or from the folder `path`)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAJECTORIES_FILE
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    required = ("t", "states", "inputs", "vehicles", "control_period", "contact_pairs", "contact_counts")
    with _npz(path) as data:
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


# ---------------------------------------------------------------- references


_POLYNOMIAL_PARTS = ("breaks", "nodes", "values")


def _file_in(path: str | Path, default_name: str) -> Path:
    path = Path(path)
    return path / default_name if path.is_dir() else path


def save_references(references: Mapping[str, Reference], path: str | Path,
                    dense_dt: float = DENSE_REFERENCE_DT) -> Path:
    """Write `references.npz` (into `path` if it is a folder): the polynomials, and a sampling every `dense_dt` s."""
    if not references:
        raise RunFileError("save_references: no references given")
    if not dense_dt > 0:
        raise RunFileError(f"save_references: dense_dt must be > 0, got {dense_dt}")
    for vid, ref in references.items():
        if ref.vehicle_id != vid:
            raise RunFileError(f"save_references: the reference under {vid!r} is vehicle {ref.vehicle_id!r}'s")
    ids = tuple(references)
    end = max(ref.duration for ref in references.values())
    t_dense = np.linspace(0.0, end, max(2, math.ceil(end / dense_dt - 1e-9) + 1))
    arrays: dict[str, np.ndarray] = {
        "vehicles": np.array(ids, dtype=str),
        "t_dense": t_dense,
        "states_dense": np.stack([references[v].sample(t_dense) for v in ids]),
    }
    for k, vid in enumerate(ids):
        ref = references[vid]
        for kind, poly in (("state", ref.states), ("input", ref.inputs)):
            for part in _POLYNOMIAL_PARTS:
                arrays[f"ref{k}_{kind}_{part}"] = getattr(poly, part)
        arrays[f"ref{k}_step_times"] = np.asarray(ref.step_times, dtype=float)
    path = _file_in(path, REFERENCES_FILE)
    np.savez_compressed(path, **arrays)
    return path


def load_references(path: str | Path) -> dict[str, Reference]:
    """Read `references.npz` (from `path` or the folder `path`): the references, exactly as saved, in file order."""
    path = _file_in(path, REFERENCES_FILE)
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    with _npz(path) as data:
        if "vehicles" not in data:
            raise RunFileError(f"{path}: missing array 'vehicles'")
        ids = tuple(str(v) for v in data["vehicles"])
        references = {}
        for k, vid in enumerate(ids):
            keys = [f"ref{k}_{kind}_{part}" for kind in ("state", "input") for part in _POLYNOMIAL_PARTS]
            keys.append(f"ref{k}_step_times")
            missing = [key for key in keys if key not in data]
            if missing:
                raise RunFileError(f"{path}: vehicle {vid!r} lacks arrays {missing}")
            try:
                states, inputs = (PiecewisePolynomial(*(data[f"ref{k}_{kind}_{part}"] for part in _POLYNOMIAL_PARTS))
                                  for kind in ("state", "input"))
            except ValueError as exc:
                raise RunFileError(f"{path}: vehicle {vid!r}: {exc}") from None
            if states.dim != 5 or inputs.dim != 2:
                raise RunFileError(f"{path}: vehicle {vid!r}: states must have 5 and inputs 2 components, "
                                   f"got {states.dim} and {inputs.dim}")
            references[vid] = Reference(vid, states, inputs, np.array(data[f"ref{k}_step_times"], dtype=float))
    return references


# ---------------------------------------------------------------- solve records


@dataclass(frozen=True)
class SolveEntry:
    """One control period of one vehicle, as a row of `solves.csv`."""

    vehicle: str
    step: int  # control period index
    time_s: float  # start of the period, step * control period
    wall_time_s: float  # measured state to input and message
    iterations: int  # IPOPT iterations
    status: str  # IPOPT's return status
    fallback: bool  # the braking plan was applied instead of the MPC solution


_SOLVE_COLUMNS = tuple(f.name for f in fields(SolveEntry))


def solve_entries(records: Iterable[SolveRecord], control_period: float = PAPER_CONTROL_PERIOD) -> tuple[SolveEntry, ...]:
    """The rows of `solves.csv` for the closed loop's solve records."""
    if not control_period > 0:
        raise RunFileError(f"control_period must be > 0, got {control_period}")
    return tuple(SolveEntry(vehicle=r.vehicle_id, step=int(r.step), time_s=r.step * control_period,
                            wall_time_s=float(r.wall_time), iterations=int(r.iterations), status=str(r.status),
                            fallback=bool(r.fallback)) for r in records)


def save_solves(entries: Iterable[SolveEntry], path: str | Path) -> Path:
    """Write `solves.csv` (into `path` if it is a folder); floats in their shortest exact form."""
    path = _file_in(path, SOLVES_FILE)
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(_SOLVE_COLUMNS)
        for e in entries:
            writer.writerow([e.vehicle, e.step, repr(e.time_s), repr(e.wall_time_s), e.iterations, e.status,
                             int(e.fallback)])
    return path


def save_solve_records(records: Iterable[SolveRecord], path: str | Path,
                       control_period: float = PAPER_CONTROL_PERIOD) -> Path:
    """Write the closed loop's solve records as `solves.csv`; pass the run's control period (MpcConfig.tau)."""
    return save_solves(solve_entries(records, control_period), path)


def load_solves(path: str | Path) -> tuple[SolveEntry, ...]:
    """Read `solves.csv` (from `path` or the folder `path`)."""
    path = _file_in(path, SOLVES_FILE)
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != _SOLVE_COLUMNS:
        raise RunFileError(f"{path}: the header must be {','.join(_SOLVE_COLUMNS)}")
    entries = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(_SOLVE_COLUMNS):
            raise RunFileError(f"{path}:{line}: {len(row)} fields, expected {len(_SOLVE_COLUMNS)}")
        vehicle, step, time_s, wall, iterations, status, fallback = row
        try:
            if fallback not in ("0", "1"):
                raise ValueError(f"fallback must be 0 or 1, got {fallback!r}")
            entries.append(SolveEntry(vehicle, int(step), float(time_s), float(wall), int(iterations), status,
                                      fallback == "1"))
        except ValueError as exc:
            raise RunFileError(f"{path}:{line}: {exc}") from None
    return tuple(entries)
