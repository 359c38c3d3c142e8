"""Which code ran a result: the version, and the commit of rlcr's own git checkout."""

import shutil
import subprocess
from pathlib import Path

import rlcr
from rlcr.core.provenance import CodeVersion, code_version, label_of

ROOT = Path(rlcr.__file__).resolve().parents[1]


def test_the_commit_is_the_checkouts_head_and_local_changes_are_flagged():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        import pytest

        pytest.skip("rlcr does not run from a git checkout here")
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    changed = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                             capture_output=True, text=True, check=True).stdout.strip() != ""
    here = code_version()
    assert here == CodeVersion(rlcr.__version__, head, changed)
    assert here.label() == f"commit {head[:12]}" + (" + local changes" if changed else "")


def test_outside_a_checkout_only_the_version_is_known(monkeypatch, tmp_path):
    # rlcr installed inside someone else's repository: that repository's commit is not rlcr's
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    monkeypatch.setattr(rlcr, "__file__", str(tmp_path / "site-packages" / "rlcr" / "__init__.py"))
    (tmp_path / "site-packages" / "rlcr").mkdir(parents=True)
    assert code_version() == CodeVersion(rlcr.__version__, None, None)
    assert code_version().label() == f"version {rlcr.__version__} (no git checkout)"


def test_labels_of_stored_records():
    dirty = {"version": "1.0", "commit": "b" * 40, "dirty": True}
    assert label_of(dirty) == "commit bbbbbbbbbbbb + local changes"
    assert label_of(None) == label_of({"commit": "x"}) == "unrecorded"


def test_the_machine_record_names_the_cpu_and_the_numerical_libraries():
    import numpy

    from rlcr.core.provenance import MachineRecord, machine_label_of, machine_record

    here = machine_record()
    assert here.cpu.strip() and here.cores >= 1 and here.system
    assert here.libraries["numpy"] == numpy.__version__
    assert set(here.libraries) == {"numpy", "scipy", "casadi", "mujoco", "python-fcl"}
    assert machine_label_of(here.to_dict()) == here.label() == f"{here.cpu}, {here.cores} cores"
    assert MachineRecord(**here.to_dict()) == here  # a stored record reads back
    assert machine_label_of(None) == machine_label_of({"cpu": "x"}) == "unrecorded"  # older results
