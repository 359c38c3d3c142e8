"""Running a suite: each scenario in its own worker, its result written atomically, a progress bar over all.

- Crash isolation: `execute_job` never raises. An rlcr error (the method could not deliver, e.g. no strategy)
  is recorded as `failed`; any other exception as `crashed`, with its traceback. On the local backend every
  scenario runs in a fresh spawned process, so even a worker that dies (a segfault, the OOM killer) is
  recorded as `crashed` with its exit code, and no scenario inherits another's solver caches.
- Resume: the result of a scenario is `results/KEY.json`, written by rename once complete. A rerun skips the
  scenarios whose result exists with the same settings (a fingerprint of the RunConfig); crashed ones are run
  again (a crash may be a lack of memory; the failed ones are deterministic and kept).
- Determinism: a scenario's metrics depend only on its RunConfig (seeded faults, deterministic solvers), the
  same on either backend and any number of workers; wall times excepted.
- Threads: one per worker (OMP, MKL, OpenBLAS and torch), so N workers use N cores.
- Orphans: a local worker dies with the process that runs the suite, even one killed with SIGKILL (Linux's
  parent-death signal, and a pipe each worker watches), so a killed `rlcr eval` leaves no scenario running
  beside the one a resumed suite starts.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, replace
from pathlib import Path

from rlcr.control.controllers import DEFAULT_CONTROLLER
from rlcr.core.errors import RlcrError
from rlcr.core.provenance import code_version, machine_record
from rlcr.evaluation import BACKENDS
from rlcr.evaluation.suite import Suite, SuiteError, SuiteJob
from rlcr.strategy.search import WEIGHTED_SEARCH

RESULTS_DIR = "results"
RUNS_DIR = "runs"
OUTCOMES = ("completed", "failed", "crashed")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")
MAX_WORKERS = 64
"""The most scenarios run at once (local processes or Ray CPUs). Each local worker is a Python process of a
few hundred MB with one thread; 64 fills a large machine, and a count beyond it is a typo, not a plan."""
PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal the kernel sends this process when its parent dies (Linux)."""


NEUTRAL_SETTINGS: tuple[tuple[tuple[str, ...], object], ...] = (
    (("controller",), DEFAULT_CONTROLLER),  # before RunConfig named controllers
    (("reference", "solver", "warm_max_iter"), None),  # before 0d56d24
    (("mpc", "solver", "warm_max_iter"), None),
    (("mpc", "recovery", "cold_after_warm_failure"), 0),
    (("mpc", "fence_reach"), None),  # before 1cc77be
    (("mpc", "recovery", "stuck_off_goal"), False),
    (("reference", "yield_reorders"), 0),  # before the reordered references
    (("mpc", "recovery", "period_max_iter"), None),  # before the period's iteration budget
    (("reference", "solver", "expect_infeasible"), False),  # before IPOPT's infeasibility heuristics
    (("mpc", "solver", "expect_infeasible"), False),
    (("mpc", "jam", "min_room"), None),  # before cornered vehicles
)
"""Settings added after results were stored, each with the value at which the code solves exactly as before
the setting existed: at that value a setting is left out of the fingerprint, so a suite begun before it was
added resumes instead of running every scenario again. At any other value it counts, as every setting does."""


def _solved_without_fallback_search(result: dict) -> bool:
    metrics = result.get("metrics")
    return (result.get("outcome") == "completed" and isinstance(metrics, dict)
            and WEIGHTED_SEARCH not in str(metrics.get("strategy_source")))


UNUSED_SETTINGS: tuple[tuple[tuple[str, ...], Callable[[dict], bool]], ...] = (
    (("search", "fallback_weight"), _solved_without_fallback_search),  # before the weighted fallback search
)
"""Settings added after results were stored that act only in some runs, each with the test that a stored
result's run did not use it: such a result, stored before the setting existed, still counts (see
load_result). A failed strategy search is not such a run: it is run again."""


def fingerprint(job: SuiteJob, leave_out: tuple[tuple[str, ...], ...] = ()) -> str:
    """Identifies the settings of a job: a stored result with another fingerprint is out of date.

    Computed by the process that runs the suite and handed to the workers: a worker importing a newer rlcr
    (a settings class with a new field) must not file its result under other settings. The NEUTRAL_SETTINGS
    at their neutral values are left out, and the settings of `leave_out` (paths as in UNUSED_SETTINGS)."""
    config = asdict(job.config)

    def table_of(path: tuple[str, ...]) -> dict:
        table = config
        for parent in path[:-1]:
            table = table[parent]
        return table

    dropped = [path for path, neutral in NEUTRAL_SETTINGS if table_of(path)[path[-1]] == neutral]
    for path in (*dropped, *leave_out):
        del table_of(path)[path[-1]]
    text = json.dumps({"key": job.key, "config": config}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def result_path(out_dir: str | Path, key: str) -> Path:
    return Path(out_dir) / RESULTS_DIR / f"{key}.json"


def store_result(out_dir: str | Path, result: dict) -> Path:
    """Write a scenario's result atomically (a reader sees the whole file or none)."""
    path = result_path(out_dir, result["key"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(result, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def load_result(out_dir: str | Path, job: SuiteJob) -> dict | None:
    """The stored result of `job`, or None when there is none, it is unreadable, or its settings differ."""
    path = result_path(out_dir, job.key)
    try:
        result = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(result, dict):
        return None
    stamp = result.get("fingerprint")
    if stamp == fingerprint(job):
        return result
    unused = tuple(path for path, unused_by in UNUSED_SETTINGS if unused_by(result))
    if unused and stamp == fingerprint(job, unused):
        return result
    return None


def is_finished(result: dict | None) -> bool:
    return result is not None and result.get("outcome") in ("completed", "failed")


def finished_part(suite: Suite, out_dir: str | Path) -> tuple[Suite, list[dict]]:
    """The suite cut to its scenarios whose result in `out_dir` is finished with today's settings, and those
    results, in suite order: what a resume skips, and what a report of a suite not yet finished covers."""
    done = [(job, r) for job in suite.jobs if is_finished(r := load_result(out_dir, job))]
    return replace(suite, jobs=tuple(job for job, _ in done)), [r for _, r in done]


def _limit_threads() -> None:
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def execute_job(job: SuiteJob, out_dir: str, keep_run: bool, stamp: str) -> dict:
    """Run one scenario and return its result, filed under the fingerprint `stamp`; never raises (failures
    and crashes are results)."""
    from rlcr.run import metrics, run, write_run

    _limit_threads()
    start = time.perf_counter()
    result: dict = {"key": job.key, "fingerprint": stamp, "scenario": job.config.scenario,
                    "controller": job.config.controller, "code": code_version().to_dict(),
                    "machine": machine_record().to_dict()}
    try:
        outcome = run(job.config)
        _limit_threads()  # the policy imports torch
        result |= {"outcome": "completed", "metrics": metrics(outcome),
                   "d_min": outcome.scenario.safety_distance,
                   "collision_pairs": sum(p.min_distance < 0 for p in outcome.audit.pairs),
                   "solve_times_s": [round(float(t), 6) for t in outcome.closed_loop.solve_times()],
                   "stale_solves": sum(bool(r.stale) for r in outcome.closed_loop.records)}
        if keep_run:
            try:
                write_run(outcome, Path(out_dir) / RUNS_DIR / job.key, overwrite=True)  # a rerun replaces it
            except Exception as exc:  # noqa: BLE001 - any failure: the metrics stand, the folder is reported missing
                result["run_folder_error"] = f"{type(exc).__name__}: {exc}"
    except RlcrError as exc:
        result |= {"outcome": "failed", "error": f"{type(exc).__name__}: {exc}"}
    except Exception as exc:  # noqa: BLE001 - a worker never raises: any other exception is a crash, reported
        result |= {"outcome": "crashed", "error": f"{type(exc).__name__}: {exc}",
                   "traceback": traceback.format_exc()}
    result["wall_s"] = time.perf_counter() - start
    return result


def crashed_result(job: SuiteJob, error: str, trace: str = "") -> dict:
    return {"key": job.key, "fingerprint": fingerprint(job), "scenario": job.config.scenario,
            "controller": job.config.controller, "outcome": "crashed", "error": error, "traceback": trace,
            "wall_s": None, "code": code_version().to_dict()}  # no machine: a lost worker's is unknown


def _child(job: SuiteJob, out_dir: str, keep_run: bool, stamp: str) -> None:
    store_result(out_dir, execute_job(job, out_dir, keep_run, stamp))


def check_workers(workers: object) -> int:
    """`workers` if it is a whole number from 1 to MAX_WORKERS; SuiteError otherwise."""
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS:
        raise SuiteError(f"workers must be a whole number from 1 to {MAX_WORKERS}, got {workers!r}")
    return workers


def die_with_parent(parent_pid: int, watch: mp.connection.Connection | None = None) -> None:
    """Make this worker process end when the process `parent_pid` that started it ends, however it ends.

    On Linux the kernel sends SIGKILL at the parent's death (PR_SET_PDEATHSIG); a parent that died before that
    was set shows as a changed parent pid. `watch`, the read end of a pipe whose write end only the parent
    holds, reports end-of-file at its death on any system; a daemon thread then ends the process.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)  # orphaned before any of this was in place
    if watch is not None:
        def end_when_parent_ends() -> None:
            with contextlib.suppress(OSError, EOFError):
                mp.connection.wait([watch])  # the parent never writes: readable means it is gone
            os._exit(1)

        threading.Thread(target=end_when_parent_ends, name="rlcr-parent-watch", daemon=True).start()


def _worker_main(worker: Callable[[SuiteJob, str, bool, str], None], parent_pid: int,
                 watch: mp.connection.Connection, *args) -> None:
    """The entry of a local worker process: tie its life to the parent's, then run `worker(*args)`."""
    die_with_parent(parent_pid, watch)
    worker(*args)


@contextlib.contextmanager
def one_thread_per_process() -> Iterator[None]:
    """Children inherit one-thread settings for the native libraries; the parent's environment is restored."""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update(dict.fromkeys(THREAD_VARIABLES, "1"))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


Done = Callable[[dict], None]


def run_local(jobs: list[SuiteJob], out_dir: Path, workers: int, keep_runs: bool, done: Done,
              worker: Callable[[SuiteJob, str, bool, str], None] = _child) -> None:
    """Each job in a fresh spawned process running `worker(job, out_dir, keep_runs, fingerprint)`, at most
    `workers` at a time; the processes die with this one (`die_with_parent`)."""
    check_workers(workers)
    ctx = mp.get_context("spawn")
    pending = list(jobs)
    running: dict[int, tuple[mp.process.BaseProcess, SuiteJob]] = {}
    watch, alive = ctx.Pipe(duplex=False)  # this process holds the only write end, `alive`, until it ends
    try:
        with one_thread_per_process():
            while pending or running:
                while pending and len(running) < workers:
                    job = pending.pop(0)
                    args = (worker, os.getpid(), watch, job, str(out_dir), keep_runs, fingerprint(job))
                    proc = ctx.Process(target=_worker_main, args=args, name=f"rlcr-eval-{job.key}")
                    proc.start()
                    running[proc.sentinel] = (proc, job)
                for sentinel in mp.connection.wait(list(running)):
                    proc, job = running.pop(sentinel)
                    proc.join()
                    result = load_result(out_dir, job)
                    if result is None or proc.exitcode != 0:
                        result = crashed_result(job, f"worker process ended with exit code {proc.exitcode} "
                                                     "before writing a result")
                        store_result(out_dir, result)
                    done(result)
    finally:
        for proc, _ in running.values():
            proc.terminate()
            proc.join(timeout=10)
        watch.close()
        alive.close()


def run_ray(jobs: list[SuiteJob], out_dir: Path, workers: int, keep_runs: bool, done: Done,
            address: str | None) -> None:
    """The same jobs as Ray tasks (one CPU each); the driver writes the results.

    With `address` None a local Ray instance with `workers` CPUs is started (or the cluster in RAY_ADDRESS is
    used). On a cluster of several machines, `keep_runs` writes run folders on the machine that ran the task.
    """
    check_workers(workers)
    ray = _ray(address)
    started = not ray.is_initialized()
    with one_thread_per_process():
        if started:
            local = address is None and not os.environ.get("RAY_ADDRESS")
            # a local instance listens on the loopback interface only
            options = {"num_cpus": workers, "_node_ip_address": "127.0.0.1"} if local else {}
            try:
                ray.init(address=address, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                         **options)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise SuiteError(f"cannot start or reach Ray{f' at {address}' if address else ''}: "
                                 f"{exc}") from None
        try:
            task = ray.remote(num_cpus=1, max_retries=0)(execute_job)
            refs = {task.remote(job, str(out_dir), keep_runs, fingerprint(job)): job for job in jobs}
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    job = refs.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - the worker died or Ray failed the task: a crash
                        result = crashed_result(job, f"Ray task failed: {type(exc).__name__}: {exc}",
                                                traceback.format_exc())
                    store_result(out_dir, result)
                    done(result)
        finally:
            if started:
                ray.shutdown()


def _ray(address: str | None):
    """The ray module, after failing fast on a HOST:PORT nobody listens on (Ray itself retries for
    minutes)."""
    import socket

    try:
        import ray
    except ImportError:
        raise SuiteError("--backend ray needs Ray: pip install 'rlcr[ray]'") from None
    host, sep, port = (address or "").rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return ray  # no address, "auto", ray:// client addresses: left to Ray
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise SuiteError(f"cannot reach Ray at {address}: {exc.strerror or exc}") from None
    return ray


def run_suite(suite: Suite, out_dir: str | Path, workers: int = 1, backend: str = "local",
              ray_address: str | None = None, progress: bool = True) -> list[dict]:
    """Run the suite's unfinished scenarios into `out_dir` and return every scenario's result, in suite
    order."""
    if backend not in BACKENDS:
        raise SuiteError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    check_workers(workers)
    if backend == "ray":
        _ray(ray_address)  # before the progress bar: a missing Ray is a one-line error
    out = Path(out_dir)
    part, finished = finished_part(suite, out)
    skipped = {j.key for j in part.jobs}
    todo = [j for j in suite.jobs if j.key not in skipped]
    counts = dict.fromkeys(OUTCOMES, 0)
    for r in finished:
        counts[r["outcome"]] += 1
    bar = None
    if progress:
        from tqdm import tqdm

        # off a terminal (CI logs, pipes) a line every half minute is enough
        bar = tqdm(total=len(suite.jobs), initial=len(finished), desc=f"suite {suite.name}", unit="scenario",
                   dynamic_ncols=True, mininterval=0.1 if sys.stderr.isatty() else 30)
        bar.set_postfix(counts)

    def done(result: dict) -> None:
        counts[result["outcome"]] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(counts)

    try:
        if todo and backend == "local":
            run_local(todo, out, workers, suite.keep_runs, done)
        elif todo:
            run_ray(todo, out, workers, suite.keep_runs, done, ray_address)
    finally:
        if bar is not None:
            bar.close()
    results = []
    for job in suite.jobs:
        result = load_result(out, job)
        results.append(result if result is not None else crashed_result(job, "no result was written"))
    return results
