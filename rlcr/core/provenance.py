"""Which code produced a result: rlcr's version and, when rlcr runs from a git checkout, the commit and
whether the checkout had uncommitted changes to tracked files; and on which machine (its CPU and the
numerical libraries' versions: a fragile solve can come out differently on another CPU, whose BLAS kernels
round differently).

Suites record both in every scenario's result, so a report that was run over several sittings (resume) or
machines (Ray) says which commit ran which scenarios where.
"""

from __future__ import annotations

import os
import platform
import subprocess
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import rlcr

GIT_TIMEOUT_S = 10.0
"""Longest wait for one git command; past it the commit is reported as unknown."""


@dataclass(frozen=True)
class CodeVersion:
    """rlcr's version, and its git commit and local changes when it runs from a checkout (else None)."""

    version: str
    """rlcr.__version__."""
    commit: str | None
    """The checkout's HEAD commit (40 hex digits), or None when rlcr is not run from a git checkout."""
    dirty: bool | None
    """Whether tracked files differed from that commit (None without a checkout)."""

    def label(self) -> str:
        """A short name for reports: `commit 1a2b3c4d5e6f`, `+ local changes` when dirty, or the version."""
        if self.commit is None:
            return f"version {self.version} (no git checkout)"
        return f"commit {self.commit[:12]}" + (" + local changes" if self.dirty else "")

    def to_dict(self) -> dict:
        return asdict(self)


def _git(folder: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True,
                              timeout=GIT_TIMEOUT_S, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version() -> CodeVersion:
    """The running rlcr's CodeVersion. The commit is read only when the git work tree around the package is
    rlcr's own (its top level holds this very package), never that of some other repository rlcr happens to
    be installed inside."""
    package = Path(rlcr.__file__).resolve().parent
    top = _git(package, "rev-parse", "--show-toplevel")
    if top is None or (Path(top) / "rlcr").resolve() != package:
        return CodeVersion(rlcr.__version__, None, None)
    commit = _git(package, "rev-parse", "HEAD")
    changes = _git(package, "status", "--porcelain", "--untracked-files=no")
    if commit is None:
        return CodeVersion(rlcr.__version__, None, None)
    return CodeVersion(rlcr.__version__, commit, None if changes is None else bool(changes))


@dataclass(frozen=True)
class MachineRecord:
    """The machine a result was computed on, as far as it can change the numbers."""

    cpu: str
    """The CPU's model name (/proc/cpuinfo), else platform.processor() or platform.machine()."""
    cores: int
    """os.cpu_count()."""
    system: str
    """platform.platform()."""
    libraries: dict[str, str]
    """Versions of the numerical libraries whose floating point the results rest on ("-": not installed)."""

    def label(self) -> str:
        """A short name for reports: the CPU model and core count."""
        return _machine_label(self.cpu, self.cores)

    def to_dict(self) -> dict:
        return asdict(self)


NUMERICAL_LIBRARIES = ("numpy", "scipy", "casadi", "mujoco", "python-fcl")


def machine_record() -> MachineRecord:
    """This machine's MachineRecord."""
    return MachineRecord(_cpu_model(), os.cpu_count() or 0, platform.platform(),
                         {name: _version(name) for name in NUMERICAL_LIBRARIES})


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith("model name") and ":" in line:
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _version(distribution: str) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "-"


def machine_label_of(recorded: object) -> str:
    """The label of a MachineRecord stored as a dict in a result (`unrecorded` for older results)."""
    if not isinstance(recorded, dict) or not {"cpu", "cores"} <= recorded.keys():
        return "unrecorded"
    return _machine_label(recorded["cpu"], recorded["cores"])


def _machine_label(cpu: object, cores: object) -> str:
    return f"{cpu}, {cores} cores"


def label_of(recorded: object) -> str:
    """The label of a CodeVersion stored as a dict in a result (`unrecorded` for older results)."""
    if not isinstance(recorded, dict):
        return "unrecorded"
    try:
        return CodeVersion(str(recorded["version"]), recorded.get("commit"), recorded.get("dirty")).label()
    except KeyError:
        return "unrecorded"
