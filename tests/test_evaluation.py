"""rlcr eval: suite files, crash isolation, resume, determinism, the report, and Ray against the local
backend.

The runs are short (kinematic plant, exact search, horizon 8, 2 s of closed loop): what is checked is the
machinery around a run, not whether the MPC reaches the goals.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from rlcr.cli import main
from rlcr.core.provenance import code_version, machine_record
from rlcr.evaluation import runner
from rlcr.evaluation.report import write_report
from rlcr.evaluation.runner import execute_job, load_result, result_path, run_local, run_suite, store_result
from rlcr.evaluation.suite import BUILTIN_SUITES, SuiteError, load_suite, suite_from_toml
from rlcr.rl.config import HELD_OUT_SEED_START, TRAIN_SEED_BOUND

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

SHORT = """
name = "short"
[scenarios]
names = ["paper-2v"]
random_first_seed = 20000000
random_count = 1
random_vehicles = [2]
[run]
plant = "kinematic"
strategy = "search"
[mpc]
horizon = 8
[closed_loop]
max_time = 2.0
"""


def short_suite(extra: str = ""):
    return suite_from_toml(SHORT + extra, "short.toml", base=None)


def comparable(result: dict) -> dict:
    """A result without its wall times (the only thing allowed to differ between identical runs) and the
    records of the code and machine that ran it (a commit made between two runs changes the first)."""
    result = json.loads(json.dumps(result))
    for key in ("wall_s", "solve_times_s", "code", "machine"):
        result.pop(key, None)
    m = result["metrics"]
    for key in ("timings_s", "real_time_factor", "deadline_misses"):  # wall times, and what follows from them
        m.pop(key)
    m["solve_time_s"] = m["solve_time_s"]["count"]
    for v in m["vehicles"].values():
        v.pop("reference_solve_s")
        v.pop("deadline_misses")
    return result


def test_builtin_suites_load_and_random_seeds_are_disjoint_from_training_and_policy_evaluation():
    paper = load_suite("paper")
    assert [j.key for j in paper.jobs] == ["paper-2v", "paper-3v", "paper-4v"]
    random = load_suite("random-100")
    assert len(random.jobs) == 100
    seeds = [int(j.key.rsplit("seed", 1)[1]) for j in random.jobs]
    assert len(set(seeds)) == 100 and min(seeds) >= TRAIN_SEED_BOUND
    assert min(seeds) > HELD_OUT_SEED_START + 1_000_000  # far from eval/eval_policy.py's held-out seeds
    assert {j.key.split("-")[1] for j in random.jobs} == {"2v", "3v", "4v"}
    large = load_suite("random-1000")
    large_seeds = [int(j.key.rsplit("seed", 1)[1]) for j in large.jobs]
    assert large_seeds == list(range(60_000_000, 60_001_000))  # disjoint from every other range, below 70e6
    assert {j.key.split("-")[1] for j in large.jobs} == {"2v", "3v", "4v"}
    for suite in (paper, random, large):
        assert all(not j.config.video and not j.config.figures for j in suite.jobs)
    assert set(BUILTIN_SUITES) == {"paper", "random-100", "random-1000", "compare-paper"}
    compare = load_suite("compare-paper")
    assert compare.controllers == ("dmpc", "tracking", "replay", "centralized")
    assert [j.key for j in compare.jobs][:4] == [f"paper-2v@{c}" for c in compare.controllers]
    assert len(compare.jobs) == 12 and {j.config.plant for j in compare.jobs} == {"mujoco"}


@pytest.mark.parametrize("extra, message", [
    ("\n[mpc]\nhorizont = 3\n", "unknown key 'horizont' in [mpc]"),
    ("\nbogus = 1\n", "unknown key 'bogus'"),
    ("\n[faults]\ndrop_probability = nan\n", "drop_probability must be a finite number"),
    ("\n[faults]\ndrop_probability = 1.5\n", "drop_probability must be in [0, 1]"),
    ("\n[faults]\ndelay_periods = \"two\"\n", "delay_periods must be a whole number"),
    ("\n[faults]\nactuation_noise = [0.1]\n", "actuation_noise must have 2 entries"),
    ("\n[physics]\nmass = inf\n", "mass must be a finite number"),
    ("\n[faults]\nsilent_vehicle = 3\n", "silent_vehicle must be a string"),
    # settings that would make unbounded work are refused before any
    ("\n[mpc]\nhorizon = 4611686018427387904\n", "horizon must be 1..300"),
    ("\n[reference]\nelements_per_step = 1000000\n", "elements_per_step must be 1..20"),
    ("\n[mpc]\ntau = 1e-300\n", "tau in [0.01, 1] s"),
    ("\n[reference.solver]\nmax_iter = 1000000000\n", "max_iter must be 1..100000"),
])
def test_suite_settings_are_checked_key_by_key(extra, message):
    # SHORT + extra would repeat its [mpc] / [faults] tables (a TOML error): put extra settings in fresh
    # tables
    text = SHORT.replace("[mpc]\nhorizon = 8\n", "") + extra if "[mpc]" in extra else SHORT + extra
    with pytest.raises(SuiteError, match=message.replace("[", r"\[").replace("]", r"\]")):
        suite_from_toml(text, "short.toml", base=None)


def test_suite_file_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \"x\"\n[scenarios\n")
    with pytest.raises(SuiteError, match="invalid TOML"):
        load_suite(bad)
    with pytest.raises(SuiteError, match="no built-in suite or suite file"):
        load_suite(tmp_path / "missing.toml")
    with pytest.raises(SuiteError, match="no built-in scenario or file named 'paper-9v'"):
        suite_from_toml('[scenarios]\nnames = ["paper-9v"]\n', "s.toml", base=None)
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'b'\nlot = 'paper'\n[[vehicles]]\nid = 3\n")
    with pytest.raises(SuiteError, match=r"names\[0\]: .*broken.toml"):
        load_suite(_suite_file(tmp_path, '[scenarios]\nnames = ["broken.toml"]\n'))
    assert load_suite(_suite_file(tmp_path, '[scenarios]\nnames = ["../good.toml"]\n', "sub", good=True)).jobs
    with pytest.raises(SuiteError, match="listed twice"):
        suite_from_toml('[scenarios]\nnames = ["paper-2v", "paper-2v"]\n', "s.toml", base=None)
    with pytest.raises(SuiteError, match="no scenarios"):
        suite_from_toml('name = "empty"\n', "s.toml", base=None)
    with pytest.raises(SuiteError, match="random_vehicles"):
        suite_from_toml('[scenarios]\nrandom_count = 2\nrandom_vehicles = [9]\n', "s.toml", base=None)
    with pytest.raises(SuiteError, match="unknown plant"):
        suite_from_toml('[scenarios]\nnames = ["paper-2v"]\n[run]\nplant = "lego"\n', "s.toml", base=None)
    shielded = suite_from_toml('[scenarios]\nnames = ["paper-2v"]\n[run]\nshielded = true\n', "s.toml",
                               base=None)
    assert shielded.jobs[0].config.shielded
    with pytest.raises(SuiteError, match="shielded"):
        suite_from_toml('[scenarios]\nnames = ["paper-2v"]\n[run]\nshielded = "yes"\n', "s.toml", base=None)


def _suite_file(folder: Path, text: str, sub: str = "", good: bool = False) -> Path:
    """A suite file in folder/sub; scenario files are found relative to it."""
    if good:
        builtin = Path(__file__).parents[1] / "rlcr/scenario/builtin/paper-2v.toml"
        (folder / "good.toml").write_text(builtin.read_text())
    (folder / sub).mkdir(exist_ok=True)
    path = folder / sub / "suite.toml"
    path.write_text(text)
    return path


def test_a_crash_is_recorded_with_its_traceback_and_the_others_go_on(monkeypatch, tmp_path):
    suite = short_suite()
    job = suite.jobs[0]

    def explode(config, progress=None):
        raise ZeroDivisionError("boom in the pipeline")

    monkeypatch.setattr("rlcr.run.run", explode)
    result = execute_job(job, str(tmp_path), keep_run=False, stamp=runner.fingerprint(job))
    assert result["outcome"] == "crashed" and "ZeroDivisionError: boom" in result["error"]
    assert "Traceback" in result["traceback"] and "explode" in result["traceback"]


def test_a_scenario_the_method_cannot_solve_is_recorded_as_failed_and_counted_as_a_strategy_failure(tmp_path):
    from rlcr.evaluation.report import summarize
    from rlcr.scenario import Placement, Scenario, paper_lot, save_scenario, task_from_placements

    lot = paper_lot()  # crosswise at the west aisle end: this car can never move
    stuck = task_from_placements("v1", lot, Placement((1, 6), (1, 7)), Placement((6, 3), (6, 4)))
    save_scenario(Scenario("stuck", lot, (stuck,)), tmp_path / "stuck.toml")
    suite_file = tmp_path / "suite.toml"
    suite_file.write_text('[scenarios]\nnames = ["stuck.toml"]\n'
                          '[run]\nstrategy = "search"\nplant = "kinematic"\n')
    suite = load_suite(suite_file)
    job = suite.jobs[0]
    result = execute_job(job, str(tmp_path), keep_run=False, stamp=runner.fingerprint(job))
    assert result["outcome"] == "failed" and "cannot reach their goals" in result["error"]
    summary = summarize(suite, [result])
    assert summary["success_rate"] == 0.0 and summary["strategy_failures"] == ["stuck"]


def die_on_random(job, out_dir, keep_run, stamp):
    """A worker that dies hard (no Python exception) on the random scenario, as a segfault would."""
    if job.key.startswith("random"):
        os._exit(7)
    runner._child(job, out_dir, keep_run, stamp)


def test_a_worker_process_that_dies_is_recorded_as_crashed_and_the_suite_goes_on(tmp_path):
    suite = short_suite()
    seen = []
    run_local(list(suite.jobs), tmp_path, workers=2, keep_runs=False, done=seen.append, worker=die_on_random)
    by_key = {r["key"]: r for r in seen}
    assert by_key["paper-2v"]["outcome"] == "completed"
    assert by_key["random-2v-seed20000000"]["outcome"] == "crashed"
    assert "exit code 7" in by_key["random-2v-seed20000000"]["error"]
    # both are on disk; a rerun retries the crash only
    assert load_result(tmp_path, suite.jobs[1])["outcome"] == "crashed"


def finish_paper_hang_on_random(job, out_dir, keep_run, stamp):
    """A quick worker: a `failed` result for paper-2v at once; the random scenario never finishes."""
    if job.key.startswith("random"):
        import time

        time.sleep(600)
    store_result(out_dir, {**runner.crashed_result(job, "StrategyError: made up"), "outcome": "failed"})


def test_an_interrupted_suite_keeps_the_results_written_so_far_and_stops_its_workers(tmp_path):
    suite = short_suite()

    def interrupt(result):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_local(list(suite.jobs), tmp_path, workers=2, keep_runs=False, done=interrupt,
                  worker=finish_paper_hang_on_random)
    assert load_result(tmp_path, suite.jobs[0])["outcome"] == "failed"
    assert load_result(tmp_path, suite.jobs[1]) is None
    import multiprocessing

    assert not [p for p in multiprocessing.active_children() if p.name.startswith("rlcr-eval-")]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    suite = short_suite("\n[faults]\ndrop_probability = 0.3\nseed = 4\n")
    results = run_suite(suite, out, workers=2, progress=False)
    return suite, out, results


def test_suite_run_writes_results_and_report(local_run):
    suite, out, results = local_run
    assert [r["key"] for r in results] == ["paper-2v", "random-2v-seed20000000"]
    assert all(r["outcome"] == "completed" for r in results)
    summary = write_report(suite, results, out)
    for key in ("success_rate", "collisions", "contacts", "fallbacks"):
        assert key in summary
    assert set(summary["solve_time_s"]) >= {"median", "p95", "p99", "max", "count"}
    assert summary["solve_time_s"]["count"] == sum(len(r["solve_times_s"]) for r in results) > 0
    times = [t for r in results for t in r["solve_times_s"]]
    assert summary["slow_solves"] == {"over_0_5_s": sum(t > 0.5 for t in times),
                                      "over_1_s": sum(t > 1.0 for t in times)}
    # the suite's fault reached the runs
    assert summary["messages"]["dropped"] > 0 and summary["stale_solves"] > 0
    assert json.loads((out / "summary.json").read_text()) == summary
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["key"] for r in rows] == ["paper-2v", "random-2v-seed20000000"]
    text = (out / "summary.md").read_text()
    assert "success rate" in text and "collisions" in text and "solve time" in text
    assert "| MPC solves over 0.5 s / over 1 s (periods) |" in text
    # where the worker time went: the stages' sums, and the references' time per step duration
    worker = summary["worker_time_s"]
    stages = sum(worker[k] for k in ("strategy", "references", "closed_loop", "audit"))
    assert 0 < stages <= summary["wall_s"]
    per_duration = worker["references_by_step_duration"]
    assert sum(row["scenarios"] for row in per_duration.values()) == len(results)
    assert sum(row["references_s"] for row in per_duration.values()) == pytest.approx(worker["references"])
    assert all(0 < row["kept_s"] <= row["references_s"] for row in per_duration.values())
    assert "| worker time: strategies / references / closed loops / audits (sum) |" in text
    for name in ("margins", "time_to_goal", "solve_times"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 1000
    # which code ran each scenario is recorded, and the report says so
    here = code_version()
    assert all(r["code"] == here.to_dict() for r in results)
    assert summary["code"] == {here.label(): 2}
    assert f"| code that ran the scenarios | {here.label()}: 2 |" in text
    machine = machine_record()
    assert all(r["machine"] == machine.to_dict() for r in results)
    assert summary["machines"] == {machine.label(): 2}
    assert f"| machines that ran them | {machine.label()}: 2 |" in text


def test_the_report_says_which_commits_ran_which_scenarios_and_why_each_unsuccessful_one_failed(local_run,
                                                                                                 tmp_path):
    suite, _, results = local_run
    mixed = [dict(results[0], code={"version": "0.1", "commit": "a" * 40, "dirty": False}),
             {k: v for k, v in results[1].items() if k != "code"}]  # an older result without a record
    mixed[0]["metrics"] = dict(mixed[0]["metrics"], success=True, status="success")
    vehicles = {v: dict(row, reached=v != "v1") for v, row in mixed[1]["metrics"]["vehicles"].items()}
    mixed[1]["metrics"] = dict(mixed[1]["metrics"], success=False, status="timeout", vehicles=vehicles)
    summary = write_report(suite, mixed, tmp_path)
    assert summary["code"] == {"commit aaaaaaaaaaaa": 1, "unrecorded": 1}
    assert summary["unsuccessful_causes"] == {"random-2v-seed20000000": "status timeout; not at the goal: v1"}
    text = (tmp_path / "summary.md").read_text()
    assert "commit aaaaaaaaaaaa: 1; unrecorded: 1" in text
    assert "## Unsuccessful\n\n- `random-2v-seed20000000`: status timeout; not at the goal: v1" in text


def test_rerun_skips_finished_scenarios_and_redoes_broken_or_outdated_results(local_run, tmp_path):
    suite, _, results = local_run
    for r in results:
        store_result(tmp_path, r)
    stamps = {j.key: result_path(tmp_path, j.key).stat().st_mtime_ns for j in suite.jobs}
    again = run_suite(suite, tmp_path, workers=2, progress=False)
    assert [r["wall_s"] for r in again] == [r["wall_s"] for r in results]  # read back, not rerun
    assert {j.key: result_path(tmp_path, j.key).stat().st_mtime_ns for j in suite.jobs} == stamps
    # a truncated result file and a result of other settings are run again
    result_path(tmp_path, "paper-2v").write_text('{"key": "paper-2v", "outco')
    assert load_result(tmp_path, suite.jobs[0]) is None  # unfinished: the next run redoes it
    changed = short_suite("\n[faults]\ndrop_probability = 0.3\nseed = 5\n")
    assert load_result(tmp_path, changed.jobs[1]) is None


def test_settings_added_later_leave_the_fingerprint_alone_at_their_neutral_value():
    """A suite begun before a setting existed resumes: the fingerprint is the one the older code computed
    (its settings document without the setting), unless the setting is given another value."""
    job = short_suite().jobs[0]
    mpc = job.config.mpc
    job = replace(job, config=replace(job.config, reference=replace(job.config.reference, yield_reorders=0),
                                      mpc=replace(mpc, recovery=replace(mpc.recovery, stuck_off_goal=False,
                                                                        period_max_iter=None),
                                                  solver=replace(mpc.solver, warm_max_iter=None))))
    older = asdict(job.config)  # the settings document of the code before these settings
    del older["controller"], older["reference"]["solver"]["warm_max_iter"]
    del older["mpc"]["solver"]["warm_max_iter"], older["mpc"]["recovery"]["cold_after_warm_failure"]
    del older["mpc"]["fence_reach"], older["mpc"]["recovery"]["stuck_off_goal"]
    del older["reference"]["yield_reorders"], older["mpc"]["recovery"]["period_max_iter"]
    del older["reference"]["solver"]["expect_infeasible"], older["mpc"]["solver"]["expect_infeasible"]
    del older["mpc"]["jam"]["min_room"]
    del older["search"]["fallback_weight"]  # an UNUSED_SETTINGS one: see the next test
    text = json.dumps({"key": job.key, "config": older}, sort_keys=True, default=str)
    older_stamp = hashlib.sha256(text.encode()).hexdigest()[:16]
    assert runner.fingerprint(job, (("search", "fallback_weight"),)) == older_stamp
    mpc = job.config.mpc
    for config in (replace(job.config, controller="tracking"),
                   replace(job.config, reference=replace(job.config.reference, yield_reorders=3)),
                   replace(job.config, mpc=replace(mpc, solver=replace(mpc.solver, warm_max_iter=40))),
                   replace(job.config, mpc=replace(mpc, recovery=replace(mpc.recovery,
                                                                         cold_after_warm_failure=3))),
                   replace(job.config, mpc=replace(mpc, fence_reach=0.5)),
                   replace(job.config, mpc=replace(mpc, recovery=replace(mpc.recovery,
                                                                         stuck_off_goal=True))),
                   replace(job.config, mpc=replace(mpc, recovery=replace(mpc.recovery,
                                                                         period_max_iter=150))),
                   replace(job.config, reference=replace(job.config.reference, solver=replace(
                       job.config.reference.solver, expect_infeasible=True))),
                   replace(job.config, mpc=replace(mpc, jam=replace(mpc.jam, min_room=1.0)))):
        assert runner.fingerprint(replace(job, config=config)) != runner.fingerprint(job)


def test_a_result_stored_before_the_fallback_search_existed_counts_unless_its_search_failed(tmp_path):
    """SearchConfig.fallback_weight acts only when the exact search runs out of budget: a run stored before
    the setting existed whose strategy came from the exact search counts; a failed one is run again."""
    job = short_suite().jobs[0]
    stamp = runner.fingerprint(job, (("search", "fallback_weight"),))  # the older code's (test above)
    assert stamp != runner.fingerprint(job)
    exact = {"key": job.key, "fingerprint": stamp, "outcome": "completed",
             "metrics": {"strategy_source": "exact joint search"}}
    store_result(tmp_path, exact)
    assert load_result(tmp_path, job) == exact
    store_result(tmp_path, {**exact, "outcome": "failed", "metrics": None})
    assert load_result(tmp_path, job) is None
    store_result(tmp_path, {**exact, "metrics": {"strategy_source": "weighted joint search (w 2, ...)"}})
    assert load_result(tmp_path, job) is None
    other = replace(job, config=replace(job.config, search=replace(job.config.search, max_steps=50)))
    store_result(tmp_path, exact)
    assert load_result(tmp_path, other) is None  # the other settings still count


def test_same_job_same_metrics_in_this_process_as_in_a_fresh_worker(local_run, tmp_path):
    suite, _, results = local_run
    job = suite.jobs[0]
    again = execute_job(job, str(tmp_path), keep_run=False, stamp=runner.fingerprint(job))
    assert comparable(again) == comparable(results[0])


def test_same_suite_same_metrics_and_ray_agrees_with_local(local_run, tmp_path):
    """The CI check: the suite on a local Ray instance gives the local backend's metrics (wall times
    aside)."""
    pytest.importorskip("ray", reason="ray is not installed (pip install 'rlcr[ray]')")
    suite, _, results = local_run
    on_ray = run_suite(suite, tmp_path, workers=2, backend="ray", progress=False)
    assert [comparable(r) for r in on_ray] == [comparable(r) for r in results]


def test_rlcr_eval_command_runs_a_suite_file_and_rejects_bad_ones(tmp_path, capsys):
    suite_file = tmp_path / "one.toml"
    suite_file.write_text("keep_runs = true\n" + SHORT.replace("random_count = 1", "random_count = 0"))
    assert main(["eval", str(suite_file), "--out", str(tmp_path / "report"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "suite short: 1 scenarios" in out and (tmp_path / "report" / "summary.md").exists()
    kept = tmp_path / "report" / "runs" / "paper-2v"
    assert (kept / "metrics.json").exists() and (kept / "trajectories.npz").exists()
    assert not (kept / "video.mp4").exists()  # videos are off in suites
    assert main(["eval", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rlcr: error: no built-in suite") and "Traceback" not in err
    assert main(["eval", str(suite_file), "--out", str(tmp_path / "r3"), "--workers", "0"]) == 2
    assert "workers must be" in capsys.readouterr().err


def test_suite_sections_start_from_the_run_defaults_and_optional_settings_take_values():
    from rlcr.run import RunConfig

    search = short_suite("[search]\nmax_steps = 40\n").jobs[0].config.search
    assert search.max_steps == 40
    assert search.body_gap == RunConfig().search.body_gap is not None  # a run's default, kept
    assert short_suite("[search]\nbody_gap = 0.2\n").jobs[0].config.search.body_gap == 0.2
    with pytest.raises(SuiteError, match=r"\[search\].*body_gap"):
        short_suite("[search]\nbody_gap = -1.0\n")


def test_the_cause_of_an_unsuccessful_scenario_names_any_breach_of_the_audit():
    from rlcr.evaluation.report import unsuccessful_cause

    metrics = {"status": "success", "vehicles": {"v0": {"reached": True}, "v1": {"reached": True}},
               "intervals_below_d_min": 2, "contacts": 0}
    assert unsuccessful_cause({"outcome": "completed", "metrics": metrics, "collision_pairs": 0}) == (
        "status success; every vehicle reached its goal; 2 intervals below d_min")
    metrics |= {"status": "timeout", "vehicles": {"v0": {"reached": False}}, "intervals_below_d_min": 0,
                "contacts": 3}
    assert unsuccessful_cause({"outcome": "completed", "metrics": metrics, "collision_pairs": 1}) == (
        "status timeout; not at the goal: v0; 1 FCL collision pairs; 3 contacts")
    metrics |= {"status": "deadlock", "contacts": 0, "vehicles": {
        "v0": {"reached": False, "fallbacks": 0}, "v1": {"reached": False, "fallbacks": 95},
        "v2": {"reached": True, "fallbacks": 4}}}
    assert unsuccessful_cause({"outcome": "completed", "metrics": metrics, "collision_pairs": 0}) == (
        "status deadlock; not at the goal: v0, v1 (95 fallbacks)")


def test_the_cause_of_a_scenario_that_did_not_complete_is_its_error():
    from rlcr.evaluation.report import unsuccessful_cause

    error = "StrategyError: search gave up on vehicles ['v0']: node budget used up\nmore"
    assert unsuccessful_cause({"outcome": "failed", "error": error}) == (
        "failed: StrategyError: search gave up on vehicles ['v0']: node budget used up")
    assert unsuccessful_cause({"outcome": "crashed", "error": None}) == "crashed: no error recorded"
