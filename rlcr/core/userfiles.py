"""Reading the files a user hands rlcr (scenarios, suites, configs, models, checkpoints), within limits.

Every reader of a user's file goes through here, so that a FIFO, a device, a folder, a file that is too large,
bytes that are not UTF-8 or TOML nested too deep are one-line errors (`InputFileError`) before any work, not a
hang, a memory blow-up or a traceback.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from rlcr.core.errors import RlcrError

MAX_TEXT_BYTES = 1_000_000
"""The largest text file rlcr reads (scenario, suite, config TOML; strategy JSON): 1 MB is a hundred times the
largest lot or suite a user writes by hand, and small enough to parse in well under a second."""
MAX_BINARY_BYTES = 512_000_000
"""The largest binary file rlcr reads (a model or a training checkpoint with its replay buffer; run
arrays)."""
MAX_NESTING = 32
"""The deepest nesting of tables and arrays accepted in a TOML file; rlcr's own files nest at most 4 deep."""


class InputFileError(RlcrError):
    """A user's file that cannot be read as what it should be."""

    def __init__(self, path: str | Path, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path, self.problem = str(path), problem


def read_user_bytes(path: str | Path, what: str, max_bytes: int = MAX_BINARY_BYTES) -> bytes:
    """The bytes of a regular file of at most `max_bytes`; `what` names the file's role in errors."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise InputFileError(path, f"no such {what} file") from None
    except ValueError:  # a NUL byte in the path
        raise InputFileError(repr(str(path)), f"not a file name (it holds a NUL character), not a {what} "
                                              f"file") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot read the {what} file: {exc.strerror}") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputFileError(path, f"is a folder, not a {what} file")
    if not stat.S_ISREG(info.st_mode):
        raise InputFileError(path, f"is not a regular file (a pipe, device or socket), not a {what} file")
    if info.st_size > max_bytes:
        raise InputFileError(path, f"{info.st_size} bytes, larger than the {max_bytes} a {what} file may "
                                   f"have")
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)  # the file may grow after the stat
    except OSError as exc:
        raise InputFileError(path, f"cannot read the {what} file: {exc.strerror}") from None
    if len(data) > max_bytes:
        raise InputFileError(path, f"larger than the {max_bytes} bytes a {what} file may have")
    return data


def read_user_text(path: str | Path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a regular file of at most `max_bytes`."""
    data = read_user_bytes(path, what, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputFileError(path, f"not a UTF-8 text file (a {what} file is TOML or JSON text)") from None


def parse_user_toml(text: str, source: str | Path) -> dict[str, Any]:
    """Parse TOML text, refusing nesting deeper than MAX_NESTING; errors name `source`."""
    if len(text.encode("utf-8", errors="surrogatepass")) > MAX_TEXT_BYTES:
        raise InputFileError(source, f"larger than the {MAX_TEXT_BYTES} bytes a TOML file may have")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(source, f"invalid TOML: {exc}") from None
    except RecursionError:
        raise InputFileError(source, f"nested deeper than the {MAX_NESTING} levels a TOML file may "
                                     f"have") from None
    except ValueError as exc:  # Python's limit on the digits of an integer (4300)
        raise InputFileError(source, f"invalid TOML: {str(exc).splitlines()[0]}") from None
    if nesting_depth(data) > MAX_NESTING:
        raise InputFileError(source, f"nested deeper than the {MAX_NESTING} levels a TOML file may have")
    return data


def read_user_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Read and parse a user's TOML file within the limits above."""
    return parse_user_toml(read_user_text(path, what), path)


def nesting_depth(value: Any) -> int:
    """How deep dicts and lists nest in `value` (a scalar is 0), counted without recursion."""
    deepest, todo = 0, [(value, 0)]
    while todo:
        item, depth = todo.pop()
        if isinstance(item, dict | list | tuple):
            deepest = max(deepest, depth + 1)
            if depth + 1 > MAX_NESTING:
                return depth + 1
            todo.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


class RunFileError(ValueError, RlcrError):
    """A run file that is missing or malformed."""


# ---------------------------------------------------------------- JSON


def _strict(value: Any) -> Any:
    """`value` with numpy scalars and arrays as Python numbers and lists, and non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    if isinstance(value, np.ndarray):
        return _strict(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(data: Any) -> str:
    """Strict JSON (RFC 8259: no NaN or Infinity) of `data`, indented, with a final newline.

    A float that is not finite is written as null: rlcr uses infinity and NaN only for "no value" (no pair of
    that kind, no solve, never reached), and each file's documentation says what null means in it."""
    return json.dumps(_strict(data), indent=1, allow_nan=False) + "\n"


def write_json(data: Any, path: str | Path) -> Path:
    """Write `json_text(data)` to `path` atomically: a reader sees the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json_text(data), encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: str | Path, what: str) -> Any:
    """A strict JSON file of rlcr's (NaN and Infinity refused), read within the limits of
    `rlcr.core.userfiles`."""
    text = read_user_text(path, what)
    try:
        return json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:
        raise RunFileError(f"{path}: not a valid {what} JSON file ({str(exc).splitlines()[0]})") from None
