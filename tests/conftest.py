"""Helpers shared by the test modules: the command line run in-process, the one-line error it promises, and
the scripts of eval/ loaded as modules."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from rlcr.cli import main

EVAL_DIR = Path(__file__).resolve().parents[1] / "eval"


def load_eval_script(name: str) -> ModuleType:
    """eval/NAME.py as a module named NAME (registered in sys.modules: dataclasses look their module up while
    a class is made, and one script may import another by name)."""
    spec = importlib.util.spec_from_file_location(name, EVAL_DIR / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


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
