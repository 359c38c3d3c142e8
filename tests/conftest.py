"""Helpers shared by the test modules: the command line run in-process, and the one-line error it promises."""

from __future__ import annotations

from rlcr.cli import main


def run_cli(argv, capsys) -> tuple[int, str, str]:
    """`rlcr ARGV` in this process: (exit code, stdout, stderr). An exception escaping main fails the test."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, *phrases: str, exit_code: int | None = None) -> None:
    """A failure (exit `exit_code`, or any non-zero) told in one line `rlcr...: error: ...` holding every
    phrase, with no traceback."""
    assert code != 0 if exit_code is None else code == exit_code, (code, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rlcr"), err
    for phrase in phrases:
        assert phrase in lines[0], (phrase, lines[0])
