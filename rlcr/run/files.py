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

`references.npz` holds every vehicle's reference exactly, as its collocation polynomials: for vehicle k (in
the order of `vehicles`) `ref{k}_state_breaks` (E+1,), `ref{k}_state_nodes` (n,), `ref{k}_state_values`
(E, n, 5), the same three for the inputs (`ref{k}_input_*`, dimension 2), and `ref{k}_step_times` (L+1,). For
quick plotting it also holds a dense sampling: `t_dense` (M,) from 0 to the longest duration, and
`states_dense` (V, M, 5) (a reference holds its final state after its end).

`solves.csv` holds one row per vehicle and control period: vehicle, step, time_s (start of the period),
wall_time_s, iterations, status (IPOPT's, or rlcr.control.harness's), fallback (1 when the braking plan was
applied), controller (its name), step_time_s (its step as the closed loop timed it), deadline_miss (1 when
longer than the control period), fault (the controller's fault, or empty), note (what the controller did
that period because its vehicle was stuck: a replan, giving way in a jam, making room, or empty). Older files
lack the last column, or the last five.

JSON files (`audit.json`, `metrics.json`, a suite's `summary.json`) are strict JSON (`json_text`): a number
that is not defined, such as the smallest vehicle-vehicle distance of a one-vehicle run, is `null`.

Writing a run folder (`RunFolderWriter`): everything goes into a hidden sibling `.NAME.rlcr-new-PID` that is
renamed to NAME once complete, under a lock on the sibling file `.NAME.lock`, so a crash never leaves a
half-written folder under the run's name and two runs into one folder never interleave. A run folder carries
the marker file `.rlcr-run`; a suite's report folder the marker `.rlcr-suite` (`SuiteFolder`).
"""

from __future__ import annotations

import csv
import fcntl
import io
import math
import os
import shutil
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Self

import numpy as np

from rlcr import __version__
from rlcr.audit import Audit, AuditConfig, AuditInputError, audit_trajectories
from rlcr.core.config import ConfigError, config_from_table, read_config_file
from rlcr.core.errors import RlcrError
from rlcr.core.trajectory import (
    PiecewisePolynomial,
    Reference,
    Trajectories,
)
from rlcr.core.userfiles import (
    MAX_BINARY_BYTES,
    InputFileError,
    RunFileError,
    parse_user_toml,
    read_user_text,
    read_user_toml,
    write_json,
)
from rlcr.scenario import Scenario, save_scenario, scenario_from_dict
from rlcr.sim.config import PlantConfig

if TYPE_CHECKING:  # only for the annotation: reading run files needs no optimiser
    from rlcr.control.output import SolveRecord

TRAJECTORIES_FILE = "trajectories.npz"
SCENARIO_FILE = "scenario.toml"
REFERENCES_FILE = "references.npz"
SOLVES_FILE = "solves.csv"
DENSE_REFERENCE_DT = 0.05  # s, spacing of the dense reference sampling in references.npz
PAPER_CONTROL_PERIOD = 0.1  # s, the paper's tau: the default for the period start times in solves.csv
MAX_NPZ_UNPACKED_BYTES = 2_000_000_000
"""Largest total size the arrays of a run's .npz may declare unpacked: 2 GB is a hundred times the arrays of a
long 4-vehicle run, and keeps a small file that unpacks to terabytes (a zip bomb) from being read."""
RUN_MARKER = ".rlcr-run"  # the file that marks a folder as a run folder written by rlcr
SUITE_MARKER = ".rlcr-suite"  # the file that marks a folder as a suite's report folder written by rlcr
LOCK_ATTEMPTS = 5
"""Times a lock is retried when its file was replaced between opening and locking it (the previous holder
removes its lock file on release); more than a couple means something else keeps replacing it."""


class RunFolderError(RlcrError):
    """An output folder rlcr may not write (not empty and not rlcr's, in use, or not writable)."""


def save_trajectories(trajectories: Trajectories, path: str | Path) -> Path:
    """Write `trajectories.npz` (into `path` if it is a folder)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAJECTORIES_FILE
    pairs = sorted(trajectories.contacts)
    np.savez_compressed(
        path, t=np.asarray(trajectories.t, dtype=float), states=np.asarray(trajectories.states, dtype=float),
        inputs=np.asarray(trajectories.inputs, dtype=float),
        vehicles=np.array(trajectories.vehicles, dtype=str),
        control_period=np.float64(trajectories.control_period),
        contact_pairs=np.array(pairs, dtype=str).reshape(len(pairs), 2),
        contact_counts=np.array([trajectories.contacts[p] for p in pairs], dtype=np.int64),
    )
    return path


@contextmanager
def _npz(path: Path, what: str) -> Iterator:
    """np.load of a run's .npz, read within the limits of `rlcr.core.userfiles`; a truncated or foreign file,
    or one that unpacks too large, is a RunFileError, whenever it shows."""
    from rlcr.core.userfiles import read_user_bytes

    raw = read_user_bytes(path, what, MAX_BINARY_BYTES)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            unpacked = sum(member.file_size for member in archive.infolist())
        if unpacked > MAX_NPZ_UNPACKED_BYTES:
            raise RunFileError(f"{path}: its arrays unpack to {unpacked} bytes, more than the "
                               f"{MAX_NPZ_UNPACKED_BYTES} a run file may hold")
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            yield data
    except (RunFileError, InputFileError):
        raise
    except MemoryError:
        raise RunFileError(f"{path}: an array declares a shape too large to hold in memory") from None
    except (OSError, ValueError, TypeError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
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
    with _npz(path, "trajectories") as data:
        missing = [k for k in required if k not in data]
        if missing:
            raise RunFileError(f"{path}: missing arrays {missing}")
        pairs, counts = data["contact_pairs"], data["contact_counts"]
        if pairs.ndim != 2 or pairs.shape[1:] != (2,) or counts.shape != (pairs.shape[0],):
            raise RunFileError(f"{path}: contact_pairs must be (K, 2) and contact_counts (K,)")
        if not np.issubdtype(counts.dtype, np.integer) or (counts.size and counts.min() < 0):
            raise RunFileError(f"{path}: contact_counts must be counts (integers >= 0)")
        vehicles, period = data["vehicles"], data["control_period"]
        if vehicles.ndim != 1 or period.shape != () or not np.issubdtype(period.dtype, np.floating):
            raise RunFileError(f"{path}: vehicles must be (V,) and control_period a number")
        try:
            return Trajectories(
                t=data["t"], states=data["states"], inputs=data["inputs"],
                vehicles=tuple(str(v) for v in vehicles), control_period=float(period),
                contacts={(str(a), str(b)): int(c) for (a, b), c in zip(pairs, counts)},
            )
        except RunFileError as exc:
            raise RunFileError(f"{path}: {exc}") from None


def save_run_scenario(scenario: Scenario, run_dir: str | Path) -> Path:
    return save_scenario(scenario, Path(run_dir) / SCENARIO_FILE)


def load_run_scenario(run_dir: str | Path) -> Scenario:
    """The scenario of a run folder (`scenario.toml`), read within the limits of `rlcr.core.userfiles`."""
    path = Path(run_dir) / SCENARIO_FILE
    if not path.exists():
        raise RunFileError(f"{path}: no such file (a run folder holds the scenario as {SCENARIO_FILE})")
    return scenario_from_dict(parse_user_toml(read_user_text(path, "scenario"), path), str(path))


# ---------------------------------------------------------------- references


_POLYNOMIAL_PARTS = ("breaks", "nodes", "values")


def _file_in(path: str | Path, default_name: str) -> Path:
    path = Path(path)
    return path / default_name if path.is_dir() else path


def save_references(references: Mapping[str, Reference], path: str | Path,
                    dense_dt: float = DENSE_REFERENCE_DT) -> Path:
    """Write `references.npz` (into `path` if it is a folder): the polynomials, and a sampling every
    `dense_dt` s."""
    if not references:
        raise RunFileError("save_references: no references given")
    if not dense_dt > 0:
        raise RunFileError(f"save_references: dense_dt must be > 0, got {dense_dt}")
    for vid, ref in references.items():
        if ref.vehicle_id != vid:
            raise RunFileError(f"save_references: the reference under {vid!r} is vehicle "
                               f"{ref.vehicle_id!r}'s")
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
    """Read `references.npz` (from `path` or the folder `path`): the references, exactly as saved, in file
    order."""
    path = _file_in(path, REFERENCES_FILE)
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    with _npz(path, "references") as data:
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
                states, inputs = (PiecewisePolynomial(*(data[f"ref{k}_{kind}_{part}"]
                                                        for part in _POLYNOMIAL_PARTS))
                                  for kind in ("state", "input"))
            except ValueError as exc:
                raise RunFileError(f"{path}: vehicle {vid!r}: {exc}") from None
            if states.dim != 5 or inputs.dim != 2:
                raise RunFileError(f"{path}: vehicle {vid!r}: states must have 5 and inputs 2 components, "
                                   f"got {states.dim} and {inputs.dim}")
            references[vid] = Reference(vid, states, inputs,
                                        np.array(data[f"ref{k}_step_times"], dtype=float))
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
    controller: str = ""  # the name of the controller that drove the vehicle
    step_time_s: float = 0.0  # the controller's step, as the closed loop timed it around the call
    deadline_miss: bool = False  # the step took longer than the control period
    fault: str = ""  # the controller's fault (the braking plan was applied), empty when none
    note: str = ""  # what the controller did because the vehicle was stuck (SolveRecord.unstuck), or empty


_SOLVE_COLUMNS = tuple(f.name for f in fields(SolveEntry))
_LEGACY_SOLVE_COLUMNS = (_SOLVE_COLUMNS[:7],  # solves.csv before the controller interface
                         _SOLVE_COLUMNS[:11])  # before the stuck notes


def solve_entries(records: Iterable[SolveRecord],
                  control_period: float = PAPER_CONTROL_PERIOD) -> tuple[SolveEntry, ...]:
    """The rows of `solves.csv` for the closed loop's solve records."""
    if not control_period > 0:
        raise RunFileError(f"control_period must be > 0, got {control_period}")
    return tuple(SolveEntry(vehicle=r.vehicle_id, step=int(r.step), time_s=r.step * control_period,
                            wall_time_s=float(r.wall_time), iterations=int(r.iterations),
                            status=str(r.status), fallback=bool(r.fallback), controller=str(r.controller),
                            step_time_s=float(r.step_time), deadline_miss=bool(r.deadline_miss),
                            fault=str(r.fault), note=str(r.unstuck)) for r in records)


def save_solves(entries: Iterable[SolveEntry], path: str | Path) -> Path:
    """Write `solves.csv` (into `path` if it is a folder); floats in their shortest exact form."""
    path = _file_in(path, SOLVES_FILE)
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(_SOLVE_COLUMNS)
        for e in entries:
            writer.writerow([e.vehicle, e.step, repr(e.time_s), repr(e.wall_time_s), e.iterations, e.status,
                             int(e.fallback), e.controller, repr(e.step_time_s), int(e.deadline_miss),
                             e.fault, e.note])
    return path


def save_solve_records(records: Iterable[SolveRecord], path: str | Path,
                       control_period: float = PAPER_CONTROL_PERIOD) -> Path:
    """Write the closed loop's solve records as `solves.csv`; pass the run's control period
    (MpcConfig.tau)."""
    return save_solves(solve_entries(records, control_period), path)


def load_solves(path: str | Path) -> tuple[SolveEntry, ...]:
    """Read `solves.csv` (from `path` or the folder `path`)."""
    path = _file_in(path, SOLVES_FILE)
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    try:
        rows = list(csv.reader(io.StringIO(read_user_text(path, "solve records"), newline="")))
    except csv.Error as exc:
        raise RunFileError(f"{path}: not a CSV file ({exc})") from None
    if not rows or tuple(rows[0]) not in (_SOLVE_COLUMNS, *_LEGACY_SOLVE_COLUMNS):
        raise RunFileError(f"{path}: the header must be {','.join(_SOLVE_COLUMNS)}")
    columns = len(rows[0])
    entries = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != columns:
            raise RunFileError(f"{path}:{line}: {len(row)} fields, expected {columns}")
        vehicle, step, time_s, wall, iterations, status, fallback = row[:7]
        controller, step_time, late, fault = row[7:11] or ("", "0.0", "0", "")
        note = row[11] if columns > 11 else ""
        try:
            for name, flag in (("fallback", fallback), ("deadline_miss", late)):
                if flag not in ("0", "1"):
                    raise ValueError(f"{name} must be 0 or 1, got {flag!r}")
            entries.append(SolveEntry(vehicle, int(step), float(time_s), float(wall), int(iterations), status,
                                      fallback == "1", controller, float(step_time), late == "1", fault,
                                      note))
        except ValueError as exc:
            raise RunFileError(f"{path}:{line}: {exc}") from None
    return tuple(entries)


# ---------------------------------------------------------------- output folders


def _output_path(path: str | Path) -> Path:
    """The absolute path an output folder names, symbolic links followed (so the lock and the temporary
    sibling sit next to the folder that is written)."""
    folder = Path(os.path.realpath(path))
    if not folder.name:
        raise RunFolderError(f"{path}: cannot write an output folder at the file system's root")
    return folder


def _make_parent(folder: Path) -> None:
    """Make the folder that holds output folder `folder` (and its lock and temporary sibling)."""
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = "Not a directory" if isinstance(exc, FileExistsError) else exc.strerror
        raise RunFolderError(f"cannot write to output folder {folder}: {reason}") from None


def folder_kind(path: str | Path) -> str:
    """What `path` is to rlcr: "missing", "empty", "run" (a run folder of rlcr's), "suite" (a suite's report
    folder), "other" (a folder with other files) or "file" (not a folder)."""
    path = Path(path)
    if not path.exists():
        return "missing"
    if not path.is_dir():
        return "file"
    if not any(path.iterdir()):
        return "empty"
    if (path / RUN_MARKER).is_file() or _is_legacy_run(path):
        return "run"
    if (path / SUITE_MARKER).is_file() or _is_legacy_suite(path):
        return "suite"
    return "other"


def _is_legacy_run(path: Path) -> bool:
    """A run folder written before the marker existed: its config.toml is rlcr's (version and scenario)."""
    config = path / "config.toml"
    if not config.is_file():
        return False
    try:
        document = read_user_toml(config, "run config")
    except InputFileError:
        return False
    return "rlcr_version" in document and isinstance(document.get("scenario_definition"), dict)


def _is_legacy_suite(path: Path) -> bool:
    """A suite folder written before the marker existed: its suite.toml and results/ (JSON files only)."""
    results = path / "results"
    if not results.is_dir() or not (path / "suite.toml").is_file():
        return False
    return all(f.suffix in (".json", ".tmp") for f in results.iterdir())


class FolderLock:
    """An exclusive lock on an output folder, held while rlcr writes it: `fcntl.flock` on the sibling file
    `.NAME.lock`, which names the holder (pid and command). Not blocking: a second writer gets a one-line
    `RunFolderError` at once. The lock file is removed on release; the kernel releases the lock of a process
    that dies, and a lock file left behind by one is taken over."""

    def __init__(self, folder: str | Path, command: str):
        self.folder, self.command = _output_path(folder), command
        self.path = self.folder.with_name(f".{self.folder.name}.lock")
        self._fd: int | None = None

    def __enter__(self) -> Self:
        for _ in range(LOCK_ATTEMPTS):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise RunFolderError(f"cannot write to output folder {self.folder} (its lock file "
                                     f"{self.path.name}): {exc.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
                os.close(fd)
                pid, command = (holder + ["?", "run"])[:2] if holder else ("?", "run")
                raise RunFolderError(f"{self.folder} is being written by another rlcr {command} "
                                     f"(pid {pid})") from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:  # the previous holder removed it after we opened it
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()} {self.command}\n".encode(), 0)
                self._fd = fd
                return self
            os.close(fd)
        raise RunFolderError(f"cannot lock {self.folder}: its lock file {self.path} keeps being replaced")

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # while still holding it: a waiting opener then retries
            os.close(self._fd)
            self._fd = None


def _lock_and_prepare(folder: Path, lock: FolderLock, prepare: Callable[[], None]) -> None:
    """Make the parent of output folder `folder`, take its `lock` and run `prepare` under it. When `prepare`
    fails the lock is released again; an OSError becomes a one-line RunFolderError."""
    _make_parent(folder)
    lock.__enter__()
    try:
        prepare()
    except OSError as exc:
        lock.__exit__()
        raise RunFolderError(f"cannot write to output folder {folder}: {exc.strerror}") from None
    except BaseException:
        lock.__exit__()
        raise


class RunFolderWriter:
    """Writes run folder `target` whole or not at all.

    On entry: the folder is locked (`FolderLock`), checked (missing or empty: written; an rlcr run folder:
    refused unless `overwrite`, then replaced as a whole; anything else: refused), and an empty temporary
    sibling `.NAME.rlcr-new-PID` is made: write the run's files into `folder`. `commit()` (or a clean exit
    from the `with` block) writes the marker `.rlcr-run` and renames the temporary folder to `target`; an old
    run folder is moved aside first and deleted after. Leaving the block with an exception before `commit()`
    deletes the temporary folder and leaves `target` as it was. A process killed mid-way leaves only the
    hidden sibling, which the next writer of `target` deletes (or, killed between the two renames, moves
    back).
    """

    def __init__(self, target: str | Path, overwrite: bool = False):
        self.target, self.overwrite = _output_path(target), overwrite
        self._lock = FolderLock(self.target, "run")
        self.folder = self.target.with_name(f".{self.target.name}.rlcr-new-{os.getpid()}")
        self.committed = False

    def _siblings(self, kind: str) -> list[Path]:
        prefix = f".{self.target.name}.rlcr-{kind}-"
        return [p for p in self.target.parent.iterdir()
                if p.name.startswith(prefix) and p.name[len(prefix):].isdigit()]

    def __enter__(self) -> Self:
        _lock_and_prepare(self.target, self._lock, self._prepare)
        return self

    def _prepare(self) -> None:
        """Under the lock: clear what an interrupted writer left, check `target` and make the temporary
        folder."""
        self._recover()
        kind = folder_kind(self.target)
        if kind == "file":
            raise RunFolderError(f"{self.target} is a file, not a run folder")
        if kind == "run" and not self.overwrite:
            raise RunFolderError(f"{self.target} holds a run already; pass --overwrite to replace it "
                                 "as a whole")
        if kind in ("suite", "other"):
            what = "a suite's report folder" if kind == "suite" else "not an rlcr run folder"
            raise RunFolderError(f"{self.target} is not empty and {what}; a run is written into a new or "
                                 f"empty folder, or replaces a run folder (--overwrite)")
        self.folder.mkdir()

    def _recover(self) -> None:
        """Clear what an interrupted writer left: its temporary folder, and an old run it had moved aside
        (moved back when the new one never arrived)."""
        for leftover in self._siblings("new"):
            shutil.rmtree(leftover, ignore_errors=True)
        for old in self._siblings("old"):
            if not self.target.exists():
                os.rename(old, self.target)
            else:
                shutil.rmtree(old, ignore_errors=True)

    def commit(self) -> Path:
        """Put the written folder in place of `target` (idempotent)."""
        if self.committed:
            return self.target
        write_json({"rlcr_version": __version__, "kind": "run"}, self.folder / RUN_MARKER)
        old = None
        if self.target.is_dir() and any(self.target.iterdir()):
            old = self.target.with_name(f".{self.target.name}.rlcr-old-{os.getpid()}")
            os.rename(self.target, old)
        try:
            os.replace(self.folder, self.target)  # an empty folder is replaced in one step
        except OSError:
            if old is not None:
                os.rename(old, self.target)
            raise
        self.committed = True
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.target

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        try:
            if exc_type is None:
                self.commit()
        finally:
            if not self.committed:
                shutil.rmtree(self.folder, ignore_errors=True)
            self._lock.__exit__()


class SuiteFolder:
    """A suite's report folder, locked while `rlcr eval` writes it (`FolderLock`). Missing or empty: made and
    marked `.rlcr-suite`; a suite folder of rlcr's: kept, so that its results/ make the rerun resume; anything
    else (a run folder, a folder of other files, a file): refused."""

    def __init__(self, folder: str | Path):
        self.folder = _output_path(folder)
        self._lock = FolderLock(self.folder, "eval")

    def __enter__(self) -> Path:
        _lock_and_prepare(self.folder, self._lock, self._prepare)
        return self.folder

    def _prepare(self) -> None:
        """Under the lock: check the folder, make it and mark it a suite's."""
        kind = folder_kind(self.folder)
        if kind == "file":
            raise RunFolderError(f"{self.folder} is a file, not a report folder")
        if kind in ("run", "other"):
            what = "a run folder" if kind == "run" else "not an rlcr suite folder"
            raise RunFolderError(f"{self.folder} is not empty and {what}; a suite is written into a new or "
                                 f"empty folder, or resumed in its own")
        self.folder.mkdir(exist_ok=True)
        if not (self.folder / SUITE_MARKER).is_file():
            write_json({"rlcr_version": __version__, "kind": "suite"}, self.folder / SUITE_MARKER)

    def __exit__(self, *exc: object) -> None:
        self._lock.__exit__()


def audit_run_dir(run_dir: str | Path, config: AuditConfig | None = None) -> Audit:
    """Recompute the audit of a saved run folder (`trajectories.npz` and `scenario.toml`) with the run's own
    `[audit]` and `[physics]` settings from its `config.toml` (defaults where it has none; `config` replaces
    the `[audit]` ones); files that do not fit each other raise RunFileError."""
    trajectories, scenario = load_trajectories(run_dir), load_run_scenario(run_dir)
    run_audit, physics = _run_audit_settings(Path(run_dir))
    try:
        return audit_trajectories(trajectories, scenario, config or run_audit, physics)
    except AuditInputError as exc:
        raise RunFileError(f"{Path(run_dir)}: cannot audit trajectories.npz in scenario.toml: "
                           f"{exc}") from None


def _run_audit_settings(run_dir: Path) -> tuple[AuditConfig, PlantConfig]:
    """The `[audit]` and `[physics]` tables of a run folder's `config.toml`, read by the one settings reader;
    the defaults for a folder without the file (or a table)."""
    path = run_dir / "config.toml"
    if not path.is_file():
        return AuditConfig(), PlantConfig()
    try:
        document = read_config_file(path, "run config")
        return (config_from_table(AuditConfig(), document.get("audit", {}), f"{path}: [audit]"),
                config_from_table(PlantConfig(), document.get("physics", {}), f"{path}: [physics]"))
    except ConfigError as exc:
        raise RunFileError(str(exc)) from None
