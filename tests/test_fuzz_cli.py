"""The command line against hostile files: the fast profile of eval/fuzz_cli.py, and checks of its harness.

Each fuzz input runs `rlcr` in a subprocess on mutated scenario, suite, model, checkpoint, config or
run-folder files (drawn by hypothesis from a fixed seed) and must end with exit 0, 1 or 2, no traceback, a
one-line error, within its timeout and memory limit, touching no file outside its outputs. The long profile is
`eval/fuzz_cli.py --examples 300`.
"""

from __future__ import annotations

import textwrap

import pytest
from conftest import load_eval_script

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

FAST_INPUTS = 24  # with the set-up (a real run and a tiny training, ~30 s): 2-3 minutes on 2 shared cores
FAST_SEED = 0


def _load_fuzz():
    return load_eval_script("fuzz_cli")


fuzz = _load_fuzz()


def _completed(code, stdout="", stderr="", timed_out=False, sig=None, leftover=False):
    return fuzz.Completed(code, sig, timed_out, leftover, 1.0, 1000, stdout, stderr)


def _input(command: str = "scenario check") -> object:
    cmd = next(c for c in (*fuzz.SCENARIO_COMMANDS, *fuzz.AUDIT_COMMANDS) if c.name == command)
    return fuzz.FuzzInput("scenario", "copy", "test", cmd, cmd.argv, ())


def _kinds(problems) -> set[str]:
    return {p.kind for p in problems}


def test_judge_accepts_the_documented_endings():
    assert fuzz.output_problems(_input(), _completed(0, "ok\n")) == []
    assert fuzz.output_problems(_input(), _completed(2, "", "rlcr: error: in.toml: invalid TOML\n")) == []
    assert fuzz.output_problems(_input(), _completed(1, "in.toml: 1 problem\n  - x\n", "")) == []


def test_judge_flags_tracebacks_bad_exits_and_chatty_errors():
    trace = "Traceback (most recent call last):\n  File x\nKeyError: 'v9'\n"
    assert "traceback" in _kinds(fuzz.output_problems(_input(), _completed(1, "", trace)))
    assert "bad_exit_code" in _kinds(fuzz.output_problems(_input(), _completed(3, "", "rlcr: error: x\n")))
    show = _input("scenario show")
    assert "bad_exit_code" in _kinds(fuzz.output_problems(show, _completed(1, "", "rlcr: error: x")))
    two_lines = "rlcr: error: in.toml: bad\nsecond line\n"
    assert "bad_output" in _kinds(fuzz.output_problems(_input(), _completed(2, "", two_lines)))
    assert "bad_output" in _kinds(fuzz.output_problems(_input(), _completed(2, "", "")))
    assert "memory" in _kinds(fuzz.output_problems(_input(), _completed(2, "", "rlcr: error: MemoryError")))
    assert "timeout" in _kinds(fuzz.output_problems(_input(), _completed(None, timed_out=True)))
    assert "crash" in _kinds(fuzz.output_problems(_input(), _completed(None, sig=11)))
    assert "leftover_process" in _kinds(fuzz.output_problems(_input(), _completed(0, "ok", leftover=True)))


def test_file_changes_outside_the_outputs_are_flagged(tmp_path):
    (tmp_path / "work" / "R").mkdir(parents=True)
    (tmp_path / "work" / "R" / "audit.json").write_text("{}")
    (tmp_path / "work" / "R" / "trajectories.npz").write_bytes(b"x")
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "notes.txt").write_text("keep")
    before = fuzz.snapshot(tmp_path)
    (tmp_path / "work" / "R" / "audit.json").write_text('{"new": 1}')
    outputs = ["work/R/audit.json"]
    assert fuzz.file_changes(before, fuzz.snapshot(tmp_path), outputs, refused=False) == []
    refused = fuzz.file_changes(before, fuzz.snapshot(tmp_path), outputs, refused=True)
    assert refused == ["changed work/R/audit.json"]  # a refused input leaves even its outputs as they were
    (tmp_path / "precious" / "notes.txt").write_text("KEEP")  # same size, other content
    (tmp_path / "work" / "x").write_text("")
    (tmp_path / "work" / "R" / "trajectories.npz").unlink()
    assert fuzz.file_changes(before, fuzz.snapshot(tmp_path), outputs, refused=False) == [
        "changed precious/notes.txt", "removed work/R/trajectories.npz", "created work/x"]


def test_seed_guard_keeps_random_scenarios_below_the_reserved_range():
    def suite(text: str) -> object:
        return fuzz.FuzzInput("suite", "t", "t", fuzz.EVAL, fuzz.EVAL.argv, (("suite.toml", text.encode()),))

    reserved = fuzz.FORBIDDEN_SEED_START
    def seeds(first: int, count: int) -> object:
        return suite(f"[scenarios]\nrandom_first_seed = {first}\nrandom_count = {count}\n")

    assert fuzz.uses_forbidden_seeds(seeds(reserved, 1))
    assert fuzz.uses_forbidden_seeds(seeds(reserved - 1, 2))
    assert fuzz.uses_forbidden_seeds(suite(f'[scenarios]\nnames = ["random-2v-seed{reserved + 5}"]\n'))
    assert not fuzz.uses_forbidden_seeds(seeds(20_000_000, 100))
    assert not fuzz.uses_forbidden_seeds(seeds(1, fuzz.SUITE_SEED_LIMIT))  # refused by rlcr's seed range


PROBE = textwrap.dedent("""\
    import subprocess, sys, time
    what = sys.argv[1]
    if what == "sleep":
        time.sleep(600)
    elif what == "alloc":
        block = bytearray(8 * 2**30)
    elif what == "orphan":
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    """)


@pytest.fixture()
def bare_session(tmp_path) -> object:
    (tmp_path / "probe_module.py").write_text(PROBE)
    return fuzz.Session(tmp_path, tmp_path / "home", fuzz.Assets({}, "", "", "", "", (), (), (), ()))


def test_harness_ends_a_hang_at_its_timeout(bare_session, tmp_path):
    r = bare_session.run_command(["sleep"], tmp_path, 2.0, module="probe_module",
                                 extra_env={"PYTHONPATH": str(tmp_path)})
    assert r.timed_out and r.exit_code is None and r.wall_s < 10


def test_harness_bounds_memory(bare_session, tmp_path):
    r = bare_session.run_command(["alloc"], tmp_path, 30.0, module="probe_module",
                                 extra_env={"PYTHONPATH": str(tmp_path)})
    assert r.exit_code == 1 and "MemoryError" in r.stderr


def test_harness_finds_processes_left_behind(bare_session, tmp_path):
    r = bare_session.run_command(["orphan"], tmp_path, 30.0, module="probe_module",
                                 extra_env={"PYTHONPATH": str(tmp_path)})
    assert r.exit_code == 0 and r.leftover


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> object:
    return fuzz.Session.prepare(tmp_path_factory.mktemp("fuzz"), log=lambda message: None)


def test_fuzz_inputs_cover_every_family_and_are_reproducible(session):
    first = fuzz.draw_profile(session.assets, 12, FAST_SEED)
    assert {inp.family for inp in first} == set(fuzz.FAMILIES)
    assert fuzz.draw_profile(session.assets, 12, FAST_SEED) == first


def test_fast_profile_hostile_files_give_clear_errors(session, tmp_path):
    inputs = fuzz.draw_profile(session.assets, FAST_INPUTS, FAST_SEED)
    failures = tmp_path / "failures"

    def keep(k: int, outcome) -> None:
        if outcome.failed:
            fuzz.save_failure(failures, k, outcome, session.assets)

    outcomes = fuzz.run_inputs(inputs, session, workers=2, report=keep)
    failed = [o for o in outcomes if o.failed]
    if failed:  # the report, not the outcomes' repr
        pytest.fail(f"{len(failed)} of {len(outcomes)} hostile inputs mishandled (inputs and output saved in "
                    f"{failures}):\n{fuzz.failure_report(failed)}", pytrace=False)
