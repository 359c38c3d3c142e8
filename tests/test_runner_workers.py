"""Suite workers: a bounded worker count, and local worker processes that die with the process running
the suite.

The orphan test kills a real `rlcr eval` with SIGKILL while its worker runs and checks the worker goes too.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rlcr.cli import main
from rlcr.evaluation import runner
from rlcr.evaluation.runner import MAX_WORKERS, check_workers, run_suite
from rlcr.evaluation.suite import SuiteError, suite_from_toml

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

ROOT = Path(__file__).resolve().parents[1]
# one scenario with a long closed loop, so the worker is still running when its parent is killed
SLOW_SUITE = """
name = "slow"
[scenarios]
names = ["paper-4v"]
[run]
plant = "kinematic"
strategy = "search"
[closed_loop]
max_time = 60.0
"""
TINY_SUITE = """
name = "tiny"
[scenarios]
names = ["paper-2v"]
[run]
plant = "kinematic"
strategy = "search"
[mpc]
horizon = 8
[closed_loop]
max_time = 1.0
"""
LINUX_PROC = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux's /proc")


@pytest.mark.parametrize("workers", [0, -1, MAX_WORKERS + 1, 10 ** 9, True, 2.5, "2"])
def test_a_worker_count_out_of_range_is_refused_before_any_work(tmp_path, workers):
    suite = suite_from_toml(TINY_SUITE, "tiny.toml", base=None)
    for backend in ("local", "ray"):
        with pytest.raises(SuiteError, match=f"workers must be a whole number from 1 to {MAX_WORKERS}"):
            run_suite(suite, tmp_path / backend, workers=workers, backend=backend, progress=False)
        assert not (tmp_path / backend).exists()
    with pytest.raises(SuiteError, match="workers must be"):
        runner.run_local(list(suite.jobs), tmp_path, workers, False, lambda result: None)


def test_the_worker_limit_admits_its_own_bounds():
    assert check_workers(1) == 1 and check_workers(MAX_WORKERS) == MAX_WORKERS


@pytest.mark.parametrize("workers", ["0", "-3", "1000000000"])
def test_rlcr_eval_with_an_absurd_worker_count_is_a_one_line_error(tmp_path, capsys, workers):
    suite_file = tmp_path / "tiny.toml"
    suite_file.write_text(TINY_SUITE)
    assert main(["eval", str(suite_file), "--out", str(tmp_path / "out"), "--workers", workers,
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rlcr: error: workers must be a whole number from 1 to"), err
    assert not (tmp_path / "out" / "results").exists()


def test_a_worker_whose_parent_is_already_gone_ends_at_once():
    code = "from rlcr.evaluation.runner import die_with_parent; die_with_parent(1); print('still running')"
    # pid 1 is never this interpreter's parent here: it behaves as a worker whose parent died before the check
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          check=False)
    assert done.returncode == 1 and "still running" not in done.stdout


def watch_only(parent_pid: int, watch) -> None:
    """A worker that relies on the pipe alone (as on a system without Linux's parent-death signal)."""
    runner.sys.platform = "elsewhere"
    runner.die_with_parent(parent_pid, watch)
    time.sleep(120)


def test_a_worker_ends_when_the_write_end_of_its_parent_pipe_closes():
    ctx = mp.get_context("spawn")
    watch, alive = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=watch_only, args=(os.getpid(), watch), name="rlcr-eval-watch-test")
    proc.start()
    try:
        time.sleep(0.5)
        assert proc.is_alive()
        alive.close()  # as the parent's death would
        proc.join(timeout=30)
        assert proc.exitcode == 1
    finally:
        if proc.is_alive():
            proc.kill()
        watch.close()


def _children(pid: int) -> list[int]:
    """The live processes whose parent is `pid`, from /proc/*/stat."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def _is_worker(pid: int) -> bool:
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return False
    return b"multiprocessing" in cmdline and b"spawn_main" in cmdline


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


@LINUX_PROC
def test_killing_rlcr_eval_with_sigkill_takes_its_worker_with_it(tmp_path):
    suite_file = tmp_path / "slow.toml"
    suite_file.write_text(SLOW_SUITE)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    parent = subprocess.Popen([sys.executable, "-m", "rlcr.cli", "eval", str(suite_file), "--out",
                               str(tmp_path / "out"), "--no-progress"], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while not workers and parent.poll() is None and time.monotonic() < deadline:
            workers = [pid for pid in _children(parent.pid) if _is_worker(pid)]
            time.sleep(0.1)
        assert workers, f"no worker process appeared (rlcr eval exited with {parent.returncode})"
        time.sleep(1.0)  # past the worker's start-up, into the scenario
        assert parent.poll() is None and all(_running(pid) for pid in workers), "the scenario ended too soon"
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 10
        while any(_running(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_running(pid) for pid in workers), "the worker outlived the killed rlcr eval"
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid in workers:
            if _running(pid):
                os.kill(pid, signal.SIGKILL)
