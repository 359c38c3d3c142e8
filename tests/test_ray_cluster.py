"""A suite on a real local Ray cluster loses nothing when a Ray worker is killed mid-suite.

The cluster is started with `ray start --head` in its own processes, as on a real machine; `rlcr eval
--backend ray --ray-address` joins it from a subprocess. One worker running a scenario is killed with SIGKILL:
that scenario is recorded as crashed, the others finish, and a rerun (the resume) runs it again, so every
scenario ends completed with the local backend's metrics (wall times aside).

The cluster's processes are found by a token in their environment (the raylet hands its environment to the
workers), so the test kills only its own processes, never another Ray on the machine (`ray stop` would stop
every Ray of the user).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest
from test_evaluation import comparable

from rlcr.evaluation.runner import run_suite
from rlcr.evaluation.suite import suite_from_toml

pytestmark = [pytest.mark.slow,  # a Ray cluster and three suite runs: about a minute
              pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs Linux's /proc")]

ROOT = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).with_name("ray")
TOKEN_VARIABLE = "RLCR_TEST_RAY_CLUSTER"
# paper-2v and three random 2-vehicle scenarios (training-range seeds: this checks the machinery, not the
# method); a few seconds each, so a worker is still running when it is killed
SUITE = """
name = "ray-cluster"
[scenarios]
names = ["paper-2v"]
random_first_seed = 500000
random_count = 3
random_vehicles = [2]
[run]
plant = "kinematic"
strategy = "search"
video = false
figures = false
[mpc]
horizon = 8
[closed_loop]
max_time = 2.0
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cluster_processes(token: str, temp: str) -> dict[int, str]:
    """The processes (pid: command line) whose environment carries `token` or that hold a file in the
    cluster's `temp` folder (Ray's agents overwrite their environment with their process title)."""
    found = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            ours = f"{TOKEN_VARIABLE}={token}".encode() in (proc / "environ").read_bytes().split(b"\0")
            ours = ours or any(os.readlink(fd).startswith(temp + "/") for fd in (proc / "fd").iterdir())
            if ours:
                found[int(proc.name)] = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
        except OSError:  # gone, or not ours
            continue
    return found


def kill_all(pids) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def eval_command(suite_file: Path, out: Path, address: str) -> list[str]:
    return [sys.executable, "-m", "rlcr.cli", "eval", str(suite_file), "--out", str(out), "--backend", "ray",
            "--ray-address", address, "--workers", "2", "--no-progress"]


def results_of(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "results").glob("*.json"))}


@pytest.fixture
def ray_cluster():
    """A head node with 2 CPUs on the loopback interface: (its address, the environment token of its
    processes, its temp folder)."""
    pytest.importorskip("ray", reason="ray is not installed (pip install 'rlcr[ray]')")
    token = uuid.uuid4().hex
    temp = tempfile.mkdtemp(prefix="rr", dir="/tmp")  # short: Ray's socket paths must fit in 107 bytes
    port = free_port()
    env = os.environ | {TOKEN_VARIABLE: token, "OMP_NUM_THREADS": "1"}
    try:
        subprocess.run([str(RAY), "start", "--head", "--num-cpus", "2", "--port", str(port),
                        "--node-ip-address", "127.0.0.1", "--include-dashboard=false", "--temp-dir", temp,
                        "--disable-usage-stats"],
                       env=env, check=True, capture_output=True, timeout=120)
        yield f"127.0.0.1:{port}", token, temp
    finally:
        kill_all(cluster_processes(token, temp))
        time.sleep(1)
        kill_all(cluster_processes(token, temp))  # any started meanwhile
        subprocess.run(["rm", "-rf", temp], check=False)


def test_a_killed_ray_worker_loses_nothing_the_rerun_finishes_the_suite_as_the_local_backend(ray_cluster,
                                                                                            tmp_path):
    address, token, temp = ray_cluster
    suite_file = tmp_path / "suite.toml"
    suite_file.write_text(SUITE)
    keys = [j.key for j in suite_from_toml(SUITE, "suite.toml", base=None).jobs]
    out = tmp_path / "ray"
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    first = subprocess.Popen(eval_command(suite_file, out, address), cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        victim = None
        deadline = time.monotonic() + 120
        while victim is None and first.poll() is None and time.monotonic() < deadline:
            running = [pid for pid, cmd in cluster_processes(token, temp).items()
                       if cmd.startswith("ray::execute_job")]  # Ray's title for a worker running the task
            if running:
                victim = min(running)
                os.kill(victim, signal.SIGKILL)
            else:
                time.sleep(0.1)
        assert victim is not None, "no Ray worker ran a scenario"
        log, _ = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 1, log  # a scenario crashed: the exit code says so
    stored = results_of(out)
    assert sorted(stored) == sorted(keys), log
    crashed = [k for k, r in stored.items() if r["outcome"] == "crashed"]
    assert len(crashed) == 1 and "Ray task failed" in stored[crashed[0]]["error"], log
    assert all(r["outcome"] == "completed" for k, r in stored.items() if k not in crashed), log
    before = {k: r["wall_s"] for k, r in stored.items() if k not in crashed}

    # the resume: the same command reruns the crashed scenario only
    again = subprocess.run(eval_command(suite_file, out, address), cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=300, check=False)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "4 completed, 0 failed, 0 crashed" in again.stdout
    resumed = results_of(out)
    assert {k: r["wall_s"] for k, r in resumed.items() if k not in crashed} == before  # kept, not rerun

    local = run_suite(suite_from_toml(SUITE, "suite.toml", base=None), tmp_path / "local", workers=2,
                      progress=False)
    assert [r["outcome"] for r in local] == ["completed"] * 4
    assert [comparable(resumed[k]) for k in keys] == [comparable(r) for r in local]
