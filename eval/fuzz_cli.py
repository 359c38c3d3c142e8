"""Fuzzing the command line with hostile files: scenarios, suites, models, checkpoints and run folders.

Every input is one `rlcr` command on files made from rlcr's own (the built-in scenario paper-2v, a
one-scenario suite, the shipped model, a checkpoint and a run folder made at the start) by a hypothesis
strategy: byte flips, truncations, deleted lines, numbers swapped for NaN, infinities or 400-digit integers,
hostile strings (`../x`, NUL, 100 000 characters), nesting 10 000 deep, huge grids, thousands of obstacles,
pickles that run code, lying array headers, FIFOs, folders and devices in place of files. Each command runs in
a subprocess in a fresh sandbox folder, and every input must give:

- exit code 0, 1 or 2 (0 success; 1 valid input the method could not deliver, or a check that found problems;
  2 bad input), and 0 or 2 for commands that only read and convert (`scenario show`, `sim export`, ...);
- no traceback, and a failure explained in one line `rlcr: error: ...` on stderr (or, with exit 1, a report
  on stdout and nothing on stderr);
- an end within the timeout and within MEMORY_LIMIT_BYTES of address space, no process left behind;
- no file created, removed or changed outside the command's outputs (its --out, the picture `strategy` writes
  next to it, `audit`'s RUN_DIR/audit.json, `train`'s folder), no pre-existing file changed at all when the
  input was refused (exit 2), and no code run from a pickle (the marker file it would create never appears).

The test tests/test_fuzz_cli.py runs a fast profile of this; this script is the long profile:

    .venv/bin/python eval/fuzz_cli.py --examples 300 --seed 1 --out /tmp/fuzz

It prints a line per failing input, the failures grouped by class, and ends with one JSON line:
{"inputs", "tracebacks", "timeouts", "files_changed", "memory_exceeded", "bad_exit_codes", "wall_s", ...}.
The failing inputs (files, command, output) are saved under OUT/failures/.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import os
import pickle
import random
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_FILE = ROOT / "rlcr" / "scenario" / "builtin" / "paper-2v.toml"
MODEL_FILE = ROOT / "models" / "paper-4v.pt"

MEMORY_LIMIT_BYTES = 6 * 2**30
"""Address space of one command (RLIMIT_AS): ten times what the largest legitimate command here needs (torch,
CasADi and MuJoCo loaded, about 0.5 GB resident), so a blow-up shows as a failed allocation, not a swapped
machine."""
FILE_SIZE_LIMIT_BYTES = 2**30
"""Largest file one command may write (RLIMIT_FSIZE): bounds the disk a runaway writer can fill."""
TIMEOUT_S = 30.0
"""Seconds a command that reads a file and answers (check, show, export, render, audit) gets: it takes 1-3 s
alone on the machine, 2-4 times that with the machine's two cores shared. Commands that load torch or search
(`strategy`, `train --resume` of a finished run: 6-20 s) get TORCH_FACTOR times this, `run` and `eval`, which
simulate (15-40 s), SLOW_FACTOR times."""
TORCH_FACTOR = 2
SLOW_FACTOR = 6
LEFTOVER_GRACE_S = 3.0
"""Seconds a command's helper processes (multiprocessing's resource tracker, say) get to end after it did."""
FORBIDDEN_SEED_START = 70_000_000
"""Random-scenario seeds from here on are reserved and never run: the fuzzer's suites keep their seeds below,
or so far beyond 1e18 that a suite is refused by its documented seed range."""
SUITE_SEED_LIMIT = 10**18
"""rlcr's documented bound on random_first_seed + random_count (rlcr.evaluation.suite)."""
SETUP_TIMEOUT_S = 900.0
"""Seconds for making the session's real run folder and checkpoint (about 30 s on an idle machine)."""
MARKER = "PWNED-MARKER"
"""The folder a malicious pickle creates (relative to the command's working folder) if rlcr unpickles it."""
SANDBOX_TOKEN = "@SANDBOX@"
"""Stands for the sandbox's absolute path in input files and arguments (absolute-path attacks)."""
MAX_HASHED_BYTES = 64 * 2**20
"""Files up to this size are compared by content; larger ones (outputs, not inputs) by size and mtime."""
MAX_OUTPUT_READ = 2**20
"""Bytes of a command's stdout or stderr kept (its head and tail)."""
DRAW_ATTEMPTS = 4
"""Rounds of drawing for n distinct inputs of a family (distinct draws may give equal inputs)."""
POLL_S = 0.02
"""Interval at which a running command is checked for its end."""
READ_ONLY_COMMANDS = ("scenario show", "scenario export", "sim export", "grid render")
"""Commands with no method that can fail: their only exit codes are 0 and 2."""
MEMORY_SIGNS = ("MemoryError", "bad_alloc", "Unable to allocate", "Cannot allocate memory", "out of memory")
"""Words in a command's output that say it ran out of its address space."""
PROBLEM_KINDS = ("traceback", "timeout", "memory", "crash", "bad_exit_code", "bad_output", "files_changed",
                 "code_executed", "leftover_process")

# The child sets its own limits before importing anything: a preexec_fn would do the same in the forked child,
# but is unsafe with the parent's worker threads. -P keeps the sandbox (cwd) off sys.path.
CHILD_CODE = """\
import resource, runpy, sys
resource.setrlimit(resource.RLIMIT_AS, ({mem}, {mem}))
resource.setrlimit(resource.RLIMIT_FSIZE, ({fsize}, {fsize}))
runpy.run_module({module!r}, run_name="__main__", alter_sys=True)
"""


class FuzzSetupError(RuntimeError):
    """The session's real files (run folder, checkpoint) could not be made: rlcr itself is broken."""


# ---------------------------------------------------------------- inputs


@dataclass(frozen=True)
class Derived:
    """A file made when the sandbox is filled, from a session asset (large files are not copied per input).

    op: "copy"; "truncate" (args: bytes kept); "flip" (args: position, xor mask); "garbage" (args: length,
    seed: random bytes)."""

    asset: str
    op: str = "copy"
    args: tuple[int, ...] = ()

    def render(self, assets: Assets) -> bytes:
        data = assets.blobs[self.asset]
        if self.op == "copy":
            return data
        if self.op == "truncate":
            return data[:self.args[0]]
        if self.op == "flip":
            pos = self.args[0] % max(1, len(data))
            return data[:pos] + bytes([data[pos] ^ self.args[1]]) + data[pos + 1:] if data else data
        if self.op == "garbage":
            return random.Random(self.args[1]).randbytes(self.args[0])
        raise ValueError(f"unknown op {self.op!r}")

    def __str__(self) -> str:
        return f"{self.asset} {self.op}{list(self.args) if self.args else ''}"


@dataclass(frozen=True)
class Special:
    """Something other than a regular file where a file is expected: "folder", "fifo" or "symlink"."""

    kind: str
    target: str = ""

    def __str__(self) -> str:
        return f"<{self.kind}{' -> ' + self.target if self.target else ''}>"


FileContent = bytes | Derived | Special


@dataclass(frozen=True)
class Command:
    """One way of feeding a file to rlcr: argv ("{F}" is the input file), the paths it may write."""

    name: str
    argv: tuple[str, ...]
    may_change: tuple[str, ...] = ()
    slow: bool = False  # run and eval: they simulate
    heavy: bool = False  # loads torch or searches

    def timeout(self, base: float) -> float:
        return base * (SLOW_FACTOR if self.slow else TORCH_FACTOR if self.heavy else 1)

    @property
    def exit_codes(self) -> tuple[int, ...]:
        return (0, 2) if self.name in READ_ONLY_COMMANDS else (0, 1, 2)


@dataclass(frozen=True)
class FuzzInput:
    family: str  # scenario, suite, model, checkpoint, config, rundir
    mutation: str  # the class of the mutation, for grouping failures
    detail: str  # what exactly was done
    command: Command
    argv: tuple[str, ...]  # after `rlcr`, relative to the working folder
    files: tuple[tuple[str, FileContent], ...]  # relative path -> content, made in order
    expect: tuple[int, ...] | None = None  # narrower exit codes (an unchanged valid input must succeed)

    @property
    def exit_codes(self) -> tuple[int, ...]:
        return self.expect or self.command.exit_codes

    def describe(self) -> str:
        files = ", ".join(f"{_shell_word(p)}: {_content_summary(c)}" for p, c in self.files)
        argv = " ".join(map(_shell_word, self.argv))
        return f"{self.family}/{self.mutation} ({self.detail}): rlcr {argv} [{files}]"


def _content_summary(content: FileContent) -> str:
    if isinstance(content, bytes):
        return f"{len(content)} bytes"
    return str(content)


def _shell_word(word: str) -> str:
    return word if re.fullmatch(r"[\w@./=:+-]+", word) else repr(word)


@dataclass(repr=False)
class Assets:
    """The real files inputs are made from, as bytes, and the texts they start from."""

    blobs: dict[str, bytes]
    scenario_text: str
    lot_scenario_text: str
    suite_text: str
    config_text: str
    run_files: tuple[str, ...]
    model_variants: tuple[str, ...]
    checkpoint_variants: tuple[str, ...]
    trajectory_variants: tuple[str, ...]

    def __repr__(self) -> str:  # hypothesis prints its strategies' arguments; the bytes would be megabytes
        return f"Assets({len(self.blobs)} files)"


# ---------------------------------------------------------------- hostile values

BIG_INT = "1" + "0" * 400
NUMBER_SWAPS = ("nan", "inf", "-inf", "1e300", "-1e300", BIG_INT, "-" + BIG_INT, "9223372036854775808", '"x"',
                "[]", "{}", "[1, 2, 3]", "true", "0", "-1", "1e-300", "-0.0", "2.5e-9", "1000001", "1e6")
HOSTILE_STRINGS = ("../x", "../../x", "a/b", "a\nb", "\u00e9", "", " ", "x" * 500, "\0", "a\0b",
                   SANDBOX_TOKEN + "/precious/notes.txt", ".", "..", "a\\b", "\t", "\u202e", "%s%n{0}", "v1",
                   "x" * 100_000, "-", "/")
NESTINGS = (33, 1000, 10_000)
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")
STRING = re.compile(r'"(?:[^"\\\n]|\\.)*"')
FILE_NAMES = ("in.toml", "in.toml", "in.toml", "in.toml", "a b \u00e9.toml", "new\nline.toml",
              "x" * 200 + ".toml")


def toml_string(text: str) -> str:
    """A TOML basic string of `text` (JSON's escapes are TOML's)."""
    return json.dumps(text, ensure_ascii=False)


def nested(kind: str, depth: int) -> str:
    """A TOML line nesting arrays, inline tables or dotted keys `depth` deep."""
    if kind == "array":
        return "x = " + "[" * depth + "]" * depth
    if kind == "table":
        return "x = " + "{a = " * depth + "1" + "}" * depth
    return "x" + ".a" * depth + " = 1"  # dotted keys


@st.composite
def text_mutation(draw, base: str, protect: Sequence[str] = ()) -> tuple[str, str, bytes]:
    """(mutation class, detail, bytes) of a generic mutation of a TOML text. `protect`: keys whose numbers are
    not swapped (a swap there would make a valid input merely slow)."""
    data = base.encode()
    lines = base.splitlines(keepends=True)
    op = draw(st.sampled_from(("flip", "truncate", "delete-line", "swap-number", "swap-number", "swap-string",
                               "swap-string", "nest", "unknown-key", "whole", "oversize", "copy")))
    if op == "flip":
        pos, mask = draw(st.integers(0, len(data) - 1)), draw(st.integers(1, 255))
        return op, f"byte {pos} ^ {mask:#x}", data[:pos] + bytes([data[pos] ^ mask]) + data[pos + 1:]
    if op == "truncate":
        n = draw(st.integers(0, len(data) - 1))
        return op, f"first {n} bytes", data[:n]
    if op == "delete-line":
        k = draw(st.integers(0, len(lines) - 1))
        return op, f"line {k + 1}: {lines[k].strip()[:60]}", "".join(lines[:k] + lines[k + 1:]).encode()
    if op == "swap-number":
        spots = [m for m in NUMBER.finditer(base) if not _in_protected_line(base, m.start(), protect)]
        if not spots:
            return "copy", "unchanged", data
        m = spots[draw(st.integers(0, len(spots) - 1))]
        new = draw(st.sampled_from(NUMBER_SWAPS))
        return f"number->{new[:12]}", f"{m.group()} at {m.start()} -> {new[:40]}", \
            (base[:m.start()] + new + base[m.end():]).encode()
    if op == "swap-string":
        spots = list(STRING.finditer(base))
        m = spots[draw(st.integers(0, len(spots) - 1))]
        listed = draw(st.integers(0, 3)) > 0
        new = draw(st.sampled_from(HOSTILE_STRINGS) if listed else st.text(max_size=12))
        tag = f"string->{new[:12]!r}" if listed else "string->random"
        return tag, f"{m.group()} -> {new[:40]!r} ({len(new)} chars)", \
            (base[:m.start()] + toml_string(new) + base[m.end():]).encode()
    if op == "nest":
        kind, depth = draw(st.sampled_from(("array", "table", "dotted"))), draw(st.sampled_from(NESTINGS))
        where = draw(st.sampled_from(("top", "end")))
        snippet = nested(kind, depth)
        text = snippet + "\n" + base if where == "top" else base + "\n" + snippet + "\n"
        return f"nest-{kind}-{depth}", f"{kind} nested {depth} deep at the {where}", text.encode()
    if op == "unknown-key":
        k = draw(st.integers(0, len(lines)))
        key = draw(st.sampled_from(("bogus = 1", "Name = 'x'", '"" = 1', "x.y.z = 1", "id = 'dup'")))
        return op, f"{key} before line {k + 1}", "".join(lines[:k] + [key + "\n"] + lines[k:]).encode()
    if op == "whole":
        kind = draw(st.sampled_from(("empty", "spaces", "binary", "nul", "bom", "utf16", "latin1")))
        whole = {"empty": b"", "spaces": b" \n\t\n", "nul": b"\0" * 64, "bom": b"\xef\xbb\xbf" + data,
                 "utf16": base.encode("utf-16"), "latin1": base.replace('"', '"\xe9', 1).encode("latin-1"),
                 "binary": draw(st.binary(min_size=1, max_size=512))}[kind]
        return f"whole-{kind}", kind, whole
    if op == "oversize":
        size = draw(st.sampled_from((900_000, 1_100_000, 5_000_000)))
        return f"oversize-{size}", f"a comment padding it to {size} bytes", \
            data + b"\n#" + b"x" * (size - len(data)) + b"\n"
    return "copy", "unchanged", data


def _in_protected_line(text: str, pos: int, protect: Sequence[str]) -> bool:
    start = text.rfind("\n", 0, pos) + 1
    line = text[start:text.find("\n", pos) if "\n" in text[pos:] else len(text)]
    return any(line.lstrip().startswith(key) for key in protect)


def lot_scenario_text(scenario_text: str, cell_size: str = "2.5", grid_shape: str = "[14, 14]",
                      grid_origin: str = "[0.0, 0.0]", fence_rows: int = 0, extra_obstacles: int = 0) -> str:
    """paper-2v with the paper's lot written out as a [lot] table (so its fields can be mutated); `fence_rows`
    replaces the box geofence by a polygon of that many half-planes, `extra_obstacles` adds tiny boxes."""
    rows = [("bottom row, spots 1-5", (2.85, 14.65), (7.5, 13.75)),
            ("bottom, spot 7", (17.85, 19.65), (7.5, 13.75)),
            ("bottom row, spots 9-12", (22.85, 32.15), (7.5, 13.75)),
            ("top row, spots 1-5", (2.85, 14.65), (21.25, 27.5)),
            ("top row, spots 7-8", (17.85, 22.15), (21.25, 27.5)),
            ("top row, spots 10-12", (25.35, 32.15), (21.25, 27.5))]
    head, _, vehicles = scenario_text.partition("[[vehicles]]")
    head = head.replace('lot = "paper"\n', "")
    out = [head.rstrip() + "\n", "[lot]", f"cell_size = {cell_size}", f"grid_shape = {grid_shape}",
           f"grid_origin = {grid_origin}", ""]
    if fence_rows:
        angles = [2 * math.pi * k / fence_rows for k in range(fence_rows)]
        a = ", ".join(f"[{math.cos(t):.6f}, {math.sin(t):.6f}]" for t in angles)
        b = ", ".join(f"{17.5 * (math.cos(t) + math.sin(t)) + 25:.6f}" for t in angles)
        out += ["[lot.geofence]", f"A = [{a}]", f"b = [{b}]", ""]
    else:
        out += ["[lot.geofence]", "x = [2.5, 32.5]", "y = [7.5, 27.5]", ""]
    for name, x, y in rows:
        out += ["[[lot.obstacles]]", f"name = {toml_string(name)}", f"x = [{x[0]}, {x[1]}]",
                f"y = [{y[0]}, {y[1]}]", ""]
    for k in range(extra_obstacles):
        out += ["[[lot.obstacles]]", f'name = "o{k}"', "x = [3.0, 3.01]", "y = [8.0, 8.01]", ""]
    return "\n".join(out) + "\n[[vehicles]]" + vehicles


@st.composite
def scenario_texts(draw, assets: Assets) -> tuple[str, str, bytes]:
    """A mutated scenario file: generic text mutations of paper-2v (or of its lot written out), or a lot or
    a vehicle list far out of proportion."""
    kind = draw(st.sampled_from(("text", "text", "text", "lot-text", "lot", "vehicles")))
    if kind == "text":
        return draw(text_mutation(assets.scenario_text))
    if kind == "lot-text":
        tag, detail, data = draw(text_mutation(assets.lot_scenario_text))
        return "lot-" + tag, detail, data
    if kind == "lot":
        field_, value = draw(st.sampled_from((
            ("cell_size", "1e-6"), ("cell_size", "1e-3"), ("cell_size", "0.05"), ("cell_size", "1e6"),
            ("grid_shape", "[100000, 100000]"), ("grid_shape", "[1000000000, 1000000000]"),
            ("grid_shape", "[1, 10000000]"), ("grid_shape", f"[{BIG_INT}, 1]"), ("grid_origin", "[1e300, 0]"),
            ("fence_rows", 3000), ("fence_rows", 3), ("extra_obstacles", 3000), ("extra_obstacles", 12_000))))
        if field_ == "fence_rows":
            text = lot_scenario_text(assets.scenario_text, fence_rows=value)
        elif field_ == "extra_obstacles":
            text = lot_scenario_text(assets.scenario_text, extra_obstacles=value)
        else:
            text = lot_scenario_text(assets.scenario_text, **{field_: value})
        return f"lot-{field_}={str(value)[:12]}", f"lot {field_} = {str(value)[:40]}", text.encode()
    n = draw(st.sampled_from((0, 5, 50, 2000)))
    head, sep, vehicles = assets.scenario_text.partition("[[vehicles]]")
    first = (sep + vehicles.split("[[vehicles]]")[0]).replace('"v1"', '"v{k}"')
    text = head + "".join(first.replace("{k}", str(k)) for k in range(n))
    return f"vehicles-{n}", f"{n} copies of v1 (ids v0, v1, ...)" if n else "no vehicles", text.encode()


def file_variant(draw, asset: str, data: bytes, op: str) -> FileContent | None:
    """A hostile version of a file (None: the file is missing)."""
    if op == "copy":
        return Derived(asset)
    if op == "missing":
        return None
    if op == "empty":
        return b""
    if op == "truncate":
        return Derived(asset, "truncate", (draw(st.integers(0, max(0, len(data) - 1))),))
    if op == "flip":
        pos = draw(st.integers(0, max(0, len(data) - 1)))
        return Derived(asset, "flip", (pos, draw(st.integers(1, 255))))
    if op == "garbage":
        size = draw(st.sampled_from((1, 100, 10_000, 1_000_000)))
        return Derived(asset, "garbage", (size, draw(st.integers(0, 99))))
    if op == "text":
        return b"this is not the file you are looking for\n" * 10
    if op == "folder":
        return Special("folder")
    if op == "fifo":
        return Special("fifo")
    if op == "dev-zero":
        return Special("symlink", "/dev/zero")
    if op == "dev-urandom":
        return Special("symlink", "/dev/urandom")
    if op == "symlink-loop":
        return Special("symlink", "loop-b")  # loop-b is made pointing back
    if op == "symlink-out":  # a writer that follows it writes outside its outputs
        return Special("symlink", "../../precious/notes.txt")
    raise ValueError(op)


FILE_OPS = ("copy", "missing", "empty", "truncate", "truncate", "flip", "flip", "garbage", "text", "folder",
            "fifo", "dev-zero", "dev-urandom", "symlink-loop")
SPECIAL_OPS = ("missing", "folder", "fifo", "dev-zero", "dev-urandom", "symlink-loop")


def _with_loop(path: str, content: FileContent | None) -> tuple[tuple[str, FileContent], ...]:
    if content is None:
        return ()
    if isinstance(content, Special) and content.target == "loop-b":
        folder = str(Path(path).parent)
        b = "loop-b" if folder == "." else f"{folder}/loop-b"
        return ((b, Special("symlink", Path(path).name)), (path, content))
    return ((path, content),)


# ---------------------------------------------------------------- families

RUN_ARGS = ("--plant", "kinematic", "--no-video", "--no-figures", "--no-progress", "--max-time", "1",
            "--out", "out")
RUN_OUTPUTS = ("out", ".out.lock")  # the run folder and the lock rlcr.run.files documents beside it
STRATEGY_SEARCH = Command("strategy search", ("strategy", "{F}", "--source", "search", "--out", "s.json"),
                          ("s.json", "s.png"), heavy=True)
STRATEGY_POLICY = Command("strategy policy", ("strategy", "paper-2v", "--source", "policy", "--model", "{F}",
                                              "--out", "s.json"), ("s.json", "s.png"), heavy=True)
SCENARIO_COMMANDS = (
    Command("scenario check", ("scenario", "check", "{F}")),
    Command("scenario check", ("scenario", "check", "{F}")),
    Command("scenario check", ("scenario", "check", "{F}")),
    Command("scenario show", ("scenario", "show", "{F}")),
    Command("scenario show", ("scenario", "show", "{F}")),
    Command("scenario export", ("scenario", "export", "{F}", "--out", "e.toml"), ("e.toml",)),
    Command("sim export", ("sim", "export", "{F}", "--out", "x.xml"), ("x.xml",)),
    Command("sim export", ("sim", "export", "{F}", "--out", "x.xml"), ("x.xml",)),
    Command("grid render", ("grid", "render", "{F}", "--out", "g.png"), ("g.png",)),
    Command("grid render", ("grid", "render", "{F}", "--out", "g.png"), ("g.png",)),
    STRATEGY_SEARCH,
    STRATEGY_SEARCH,
    Command("run", ("run", "{F}", "--strategy", "search", *RUN_ARGS), RUN_OUTPUTS, slow=True),
)
MODEL_COMMANDS = (
    STRATEGY_POLICY,
    STRATEGY_POLICY,
    STRATEGY_POLICY,
    Command("run policy", ("run", "paper-2v", "--strategy", "policy", "--model", "{F}", *RUN_ARGS),
            RUN_OUTPUTS, slow=True),
)
TRAIN_RESUME = Command("train resume", ("train", "--out", "D", "--resume", "--no-progress"), ("D",),
                       heavy=True)
TRAIN_RESUME_CONFIG = Command("train resume --config",
                              ("train", "--out", "D", "--resume", "--config", "{F}", "--no-progress"), ("D",),
                              heavy=True)
EVAL = Command("eval", ("eval", "{F}", "--out", "E", "--plant", "kinematic", "--strategy", "search",
                        "--no-progress"), ("E", ".E.lock"), slow=True)
AUDIT_COMMANDS = (
    Command("audit", ("audit", "R"), ("R/audit.json",)),
    Command("audit", ("audit", "R"), ("R/audit.json",)),
    Command("audit --out", ("audit", "R", "--out", "a.json"), ("a.json",)),
    Command("audit --out", ("audit", "R", "--out", "nofolder/a.json"), ("nofolder",)),
)


def _argv(command: Command, file: str) -> tuple[str, ...]:
    return tuple(file if a == "{F}" else a for a in command.argv)


@st.composite
def scenario_inputs(draw, assets: Assets) -> FuzzInput:
    command = draw(st.sampled_from(SCENARIO_COMMANDS))
    name = draw(st.sampled_from(FILE_NAMES))
    if draw(st.integers(0, 9)) == 0:
        op = draw(st.sampled_from(SPECIAL_OPS))
        content = file_variant(draw, "scenario", b"", op)
        return FuzzInput("scenario", f"file-{op}", op, command, _argv(command, name),
                         _with_loop(name, content))
    tag, detail, data = draw(scenario_texts(assets))
    expect = ((0, 1) if command.slow else (0,)) if tag == "copy" else None
    return FuzzInput("scenario", tag, detail, command, _argv(command, name), ((name, data),), expect)


SUITE_SETTINGS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("scenarios", "random_count", ("10000000", "1000000000000000000", "-1", BIG_INT, '"x"', "1.5", "nan",
                                   "true", "2")),
    ("scenarios", "random_first_seed", ("1000000000000000001", "9223372036854775808", "-1", BIG_INT, '"x"',
                                        "inf")),
    ("scenarios", "random_vehicles", ("[0]", "[5]", "[]", '["x"]', "[2.5]", "[1000000000000000000]", "[[2]]",
                                      "3")),
    ("scenarios", "names", ('["../../x.toml"]', '["/dev/zero"]', '["fifo.toml"]', '["folder"]',
                            '["suite.toml"]', '["hostile.toml"]', '["hostile.toml"]', '["random-99v-seed1"]',
                            '["random-2v-seed' + "9" * 19 + '"]', "[]", '"paper-2v"',
                            '["paper-2v", "paper-2v"]', "[1]", f'["{SANDBOX_TOKEN}/precious/notes.txt"]',
                            '["' + "x" * 5000 + '"]', '["' + "../" * 40 + 'etc/passwd"]')),
    ("run", "plant", ('"x"', '""', "1")),
    ("run", "strategy", ('"x"', "[]")),
    ("run", "model", ('"bad.pt"', '"bad.pt"', '"bad.pt"', '"fifo.pt"', '"/dev/zero"', '"folder"',
                      '"missing.pt"')),
    ("run", "video", ('"yes"', "1")),
    ("run", "bogus", ("1",)),
    ("", "name", tuple(toml_string(s) for s in HOSTILE_STRINGS)),
    ("", "keep_runs", ('"yes"', "1", "true")),
    ("", "bogus", ("1",)),
    ("mpc", "horizon", ("1000000", "0", "-1", "nan", '"x"', BIG_INT)),
    ("mpc", "tau", ("0", "1e-300", "1e300", "-0.1")),
    ("closed_loop", "max_time", ("1e300", "0", "-1", "nan", "inf", '"x"', "1e-300")),
    ("closed_loop", "parallel", ("true",)),
    ("faults", "drop_probability", ("2", "-1", "nan", "1")),
    ("faults", "silent_vehicle", ('"../x"', '"v9"', '"\\u0000"')),
    ("faults", "actuation_noise", ("[nan, 1]", "[1e300, 1e300]", "[1]", "[-1, -1]")),
    ("faults", "delay_periods", ("1000000000", "-1")),
    ("search", "max_expansions", ("1000000000000", "0")),
    ("search", "max_steps", ("1000000000", "0")),
    ("audit", "min_samples_per_period", ("1000000000", "0")),
    ("reference", "bogus", ("1",)),
)


def suite_text(base: str, table: str, key: str, value: str) -> str:
    """The suite text with `key = value` set in [table] ("" is the top level), replacing an existing key."""
    lines = base.splitlines()
    header = f"[{table}]" if table else None
    start = 0 if header is None else next((k + 1 for k, line in enumerate(lines) if line.strip() == header),
                                          None)
    if start is None:
        return base.rstrip() + f"\n\n[{table}]\n{key} = {value}\n"
    end = next((k for k in range(start, len(lines)) if lines[k].startswith("[")), len(lines))
    for k in range(start, end):
        if lines[k].split("=")[0].strip() == key:
            lines[k] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    lines.insert(start, f"{key} = {value}")
    return "\n".join(lines) + "\n"


@st.composite
def suite_inputs(draw, assets: Assets) -> FuzzInput:
    files: list[tuple[str, FileContent]] = []
    if draw(st.integers(0, 9)) == 0:
        op = draw(st.sampled_from(SPECIAL_OPS))
        content = file_variant(draw, "suite", b"", op)
        return FuzzInput("suite", f"file-{op}", op, EVAL, _argv(EVAL, "suite.toml"),
                         _with_loop("suite.toml", content))
    if draw(st.booleans()):
        table, key, values = draw(st.sampled_from(SUITE_SETTINGS))
        value = draw(st.sampled_from(values))
        text = suite_text(assets.suite_text, table, key, value)
        if key == "model":
            text = suite_text(text, "run", "strategy", '"policy"')
        if key == "random_count" and value == "1000000000000000000":  # past the documented seed range
            text = suite_text(text, "scenarios", "random_first_seed", "1")
        tag = f"{table + '.' if table else ''}{key}={value[:16]}"
        detail = f"[{table}] {key} = {value[:60]}"
        data = text.encode()
    else:
        tag, detail, data = draw(text_mutation(assets.suite_text))
    files.append(("suite.toml", data))
    if b"hostile.toml" in data:
        s_tag, s_detail, s_data = draw(scenario_texts(assets))
        files.append(("hostile.toml", s_data))
        tag, detail = f"{tag}+{s_tag}", f"{detail}; hostile.toml: {s_detail}"
    if b"bad.pt" in data:
        variant = draw(st.sampled_from(assets.model_variants))
        files.append(("bad.pt", Derived(variant)))
        tag, detail = f"{tag}+{variant}", f"{detail}; bad.pt: {variant}"
    files += [("fifo.toml", Special("fifo")), ("fifo.pt", Special("fifo")), ("folder", Special("folder"))]
    expect = (0, 1) if tag == "copy" else None
    return FuzzInput("suite", tag, detail, EVAL, _argv(EVAL, "suite.toml"), tuple(files), expect)


@st.composite
def model_inputs(draw, assets: Assets) -> FuzzInput:
    command = draw(st.sampled_from(MODEL_COMMANDS))
    kind = draw(st.sampled_from(("variant", "variant", "bytes", "bytes", "special")))
    if kind == "variant":
        variant = draw(st.sampled_from(assets.model_variants))
        content, tag = Derived(variant), variant
    elif kind == "bytes":
        op = draw(st.sampled_from(("truncate", "truncate", "flip", "flip", "empty", "garbage", "text")))
        content, tag = file_variant(draw, "model-real", assets.blobs["model-real"], op), f"model-{op}"
    else:
        op = draw(st.sampled_from(SPECIAL_OPS))
        content, tag = file_variant(draw, "model-real", b"", op), f"file-{op}"
    expect = ((0, 1) if command.slow else (0,)) if tag == "model-real" else None
    return FuzzInput("model", tag, str(content), command, _argv(command, "m.pt"), _with_loop("m.pt", content),
                     expect)


@st.composite
def checkpoint_inputs(draw, assets: Assets) -> FuzzInput:
    kind = draw(st.sampled_from(("variant", "variant", "bytes", "bytes", "special")))
    if kind == "variant":
        variant = draw(st.sampled_from(assets.checkpoint_variants))
        content, tag = Derived(variant), variant
    elif kind == "bytes":
        op = draw(st.sampled_from(("truncate", "truncate", "flip", "flip", "empty", "garbage", "text")))
        content, tag = file_variant(draw, "ckpt-real", assets.blobs["ckpt-real"], op), f"ckpt-{op}"
    else:
        op = draw(st.sampled_from(SPECIAL_OPS))
        content, tag = file_variant(draw, "ckpt-real", b"", op), f"file-{op}"
    files = (("D/config.toml", Derived("train/config.toml")), *_with_loop("D/checkpoint.pt", content))
    expect = (0,) if tag == "ckpt-real" else None
    return FuzzInput("checkpoint", tag, str(content), TRAIN_RESUME, TRAIN_RESUME.argv, files, expect)


@st.composite
def config_inputs(draw, assets: Assets) -> FuzzInput:
    command = draw(st.sampled_from((TRAIN_RESUME, TRAIN_RESUME, TRAIN_RESUME_CONFIG)))
    if draw(st.integers(0, 5)) == 0:
        op = draw(st.sampled_from(SPECIAL_OPS))
        content, tag, detail = file_variant(draw, "train/config.toml", b"", op), f"file-{op}", op
    else:
        tag, detail, data = draw(text_mutation(assets.config_text, protect=("total_steps",)))
        if draw(st.integers(0, 5)) == 0:
            value = draw(st.sampled_from(("-1", "0", '"x"', "nan", "1.5", "[]")))
            data = assets.config_text.replace("total_steps = 64", f"total_steps = {value}").encode()
            tag, detail = f"total_steps={value}", f"total_steps = {value}"
        content = data
    path = "c.toml" if command is TRAIN_RESUME_CONFIG else "D/config.toml"
    files = [("D/checkpoint.pt", Derived("ckpt-real")), *_with_loop(path, content)]
    if command is TRAIN_RESUME_CONFIG:
        files.append(("D/config.toml", Derived("train/config.toml")))
    expect = (0,) if tag == "copy" else None
    return FuzzInput("config", tag, detail, command, _argv(command, "c.toml"), tuple(files), expect)


@st.composite
def rundir_inputs(draw, assets: Assets) -> FuzzInput:
    command = draw(st.sampled_from(AUDIT_COMMANDS))
    files = {name: Derived(f"run/{name}") for name in assets.run_files}
    targets = ("folder",) + assets.run_files + ("trajectories.npz",) * 4 + ("scenario.toml",) * 2
    target = draw(st.sampled_from(targets))
    expect = None
    if target == "folder":
        op = draw(st.sampled_from(("copy", "copy", "is-file", "is-fifo", "missing", "empty-folder",
                                   "dev-zero")))
        tag, detail = f"rundir-{op}", op
        if op == "copy":
            expect = (0, 1)
        elif op == "empty-folder":
            files = {}
        else:
            content = {"is-file": b"not a folder\n", "is-fifo": Special("fifo"), "missing": None,
                       "dev-zero": Special("symlink", "/dev/zero")}[op]
            return FuzzInput("rundir", tag, detail, command, command.argv, _with_loop("R", content))
    elif target == "trajectories.npz" and draw(st.booleans()):
        variant = draw(st.sampled_from(assets.trajectory_variants))
        files[target] = Derived(variant)
        tag, detail = variant, f"trajectories.npz: {variant}"
    elif target == "scenario.toml" and draw(st.booleans()):
        if draw(st.integers(0, 3)) == 0:  # a valid scenario, but not the one the trajectories are of
            files[target] = Derived("scenario-3v")
            tag, detail = "scenario.toml-paper-3v", "scenario.toml: paper-3v"
        else:
            s_tag, s_detail, data = draw(scenario_texts(assets))
            files[target] = data
            tag, detail = f"scenario.toml-{s_tag}", s_detail
    elif target == "audit.json" and draw(st.integers(0, 2)) == 0:
        files[target] = file_variant(draw, "run/audit.json", b"", "symlink-out")
        tag, detail = "audit.json-symlink-out", "audit.json: a symlink to a file outside the run folder"
    else:
        op = draw(st.sampled_from(FILE_OPS))
        content = file_variant(draw, f"run/{target}", assets.blobs[f"run/{target}"], op)
        tag, detail = f"{target}-{op}", f"{target}: {content}"
        if content is None:
            del files[target]
        else:
            files[target] = content
        if op == "copy":
            expect = (0, 1)
    if expect and "nofolder" in command.may_change:
        expect = (2,)  # a valid run folder, but --out in a folder that does not exist
    made = tuple(item for name, content in files.items() for item in _with_loop(f"R/{name}", content))
    if not made:
        made = (("R", Special("folder")),)
    return FuzzInput("rundir", tag, detail, command, command.argv, made, expect)


FAMILIES: Mapping[str, Callable[[Assets], st.SearchStrategy[FuzzInput]]] = MappingProxyType({
    "scenario": scenario_inputs, "suite": suite_inputs, "model": model_inputs,
    "checkpoint": checkpoint_inputs, "config": config_inputs, "rundir": rundir_inputs,
})
FAMILY_SHARES: Mapping[str, float] = MappingProxyType({"scenario": 0.34, "suite": 0.16, "model": 0.13,
                                                       "checkpoint": 0.11, "config": 0.08, "rundir": 0.18})
"""Share of each family in a profile: scenario files are the most common user file and the most varied."""


def family_counts(total: int) -> dict[str, int]:
    """`total` inputs split by FAMILY_SHARES, at least one per family."""
    counts = {f: max(1, int(total * share)) for f, share in FAMILY_SHARES.items()}
    counts["scenario"] += max(0, total - sum(counts.values()))
    return counts


# ---------------------------------------------------------------- seed guard


RANDOM_NAME = re.compile(r"random-\d+v-seed0*(\d+)")


def uses_forbidden_seeds(inp: FuzzInput) -> bool:
    """Whether an input could make rlcr run a random scenario with a seed >= FORBIDDEN_SEED_START."""
    for _, content in inp.files:
        if not isinstance(content, bytes):
            continue
        text = content.decode("utf-8", errors="replace")
        if any(len(s) <= 18 and int(s) >= FORBIDDEN_SEED_START for s in RANDOM_NAME.findall(text)):
            return True
        try:
            data = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, RecursionError, ValueError):
            continue
        if _suite_seeds_forbidden(data):
            return True
    return False


def _suite_seeds_forbidden(data: dict) -> bool:
    names = json.dumps(data, default=str)
    if any(len(s) <= 18 and int(s) >= FORBIDDEN_SEED_START for s in RANDOM_NAME.findall(names)):
        return True
    table = data.get("scenarios")
    if not isinstance(table, dict):
        return False
    count, first = table.get("random_count", 0), table.get("random_first_seed", 0)
    numbers = [v for v in (count, first) if isinstance(v, int) and not isinstance(v, bool)
               or isinstance(v, float) and math.isfinite(v)]
    if len(numbers) < 2:
        return False
    count, first = numbers
    if count <= 0:
        return False
    # refused by rlcr's documented seed range, or every seed below the reserved range
    return not (first + count > SUITE_SEED_LIMIT or first < 0 or first + count <= FORBIDDEN_SEED_START)


# ---------------------------------------------------------------- drawing


def draw_inputs(strategy: st.SearchStrategy[FuzzInput], n: int, seed: int) -> list[FuzzInput]:
    """n distinct inputs drawn by hypothesis, reproducibly from `seed` (no shrinking: an input costs a
    subprocess, and the failure report shows each failing input whole)."""
    drawn: list[FuzzInput] = []
    seen: set[FuzzInput] = set()
    for attempt in range(DRAW_ATTEMPTS):  # distinct draws may give equal inputs: draw again for the rest
        wanted = n if not drawn else 2 * (n - len(drawn)) + 10  # a new seed starts with the simplest again

        @hypothesis_seed(seed * DRAW_ATTEMPTS + attempt)
        @settings(max_examples=wanted, database=None, phases=[Phase.generate], deadline=None,
                  derandomize=False, suppress_health_check=list(HealthCheck))
        @given(strategy.filter(lambda inp: not uses_forbidden_seeds(inp)))
        def collect(inp: FuzzInput) -> None:
            if inp not in seen and len(drawn) < n:
                seen.add(inp)
                drawn.append(inp)

        collect()
        if len(drawn) >= n:
            break
    return drawn


def draw_profile(assets: Assets, total: int, seed: int) -> list[FuzzInput]:
    """`total` inputs over every family (family_counts), in a reproducible interleaved order."""
    per_family = [draw_inputs(FAMILIES[f](assets), n, seed * 1000 + k)
                  for k, (f, n) in enumerate(family_counts(total).items())]
    out = []
    for k in range(max(map(len, per_family))):
        out += [inputs[k] for inputs in per_family if k < len(inputs)]
    return out


# ---------------------------------------------------------------- the session's real files


@dataclass
class Session:
    """A folder for the sandboxes, a home for the commands' caches, and the assets."""

    root: Path
    home: Path
    assets: Assets
    python: str = sys.executable

    @classmethod
    def prepare(cls, root: str | Path, python: str = sys.executable,
                log: Callable[[str], None] = print) -> Session:
        """Make the real run folder and checkpoint with rlcr itself (about 30 s), and every asset."""
        root = Path(root)
        home = root / "home"
        for folder in (home / "mpl", home / "cache", home / "tmp", root / "sandboxes", root / "assets"):
            folder.mkdir(parents=True, exist_ok=True)
        session = cls(root, home, Assets({}, "", "", "", "", (), (), (), ()), python)
        made = root / "assets"
        (made / "tiny.toml").write_text(TINY_TRAIN_CONFIG, encoding="utf-8")
        jobs = {
            "run": ["run", "paper-2v", "--plant", "kinematic", "--strategy", "search", "--no-video",
                    "--no-figures", "--no-progress", "--out", "run"],
            "train": ["train", "--out", "train", "--config", "tiny.toml", "--no-progress"],
        }
        log("making the real run folder and checkpoint (rlcr run paper-2v, rlcr train on a tiny config)")
        with ThreadPoolExecutor(2) as pool:
            futures = {name: pool.submit(session.run_command, argv, made, SETUP_TIMEOUT_S)
                       for name, argv in jobs.items()}
            models = model_variants()  # meanwhile
            results = {name: f.result() for name, f in futures.items()}
        for name, r in results.items():
            if r.exit_code not in (0, 1) or r.timed_out:
                raise FuzzSetupError(f"rlcr {' '.join(jobs[name])} failed (exit {r.exit_code}, timed out "
                                     f"{r.timed_out}):\n{r.stderr[-3000:]}")
        session.assets = finish_assets(made, models, checkpoint_variants(made / "train"),
                                       trajectory_variants(made / "run"))
        return session

    def env(self, extra: dict[str, str] | None = None) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "HYPOTHESIS"))}
        env.update(HOME=str(self.home), MPLCONFIGDIR=str(self.home / "mpl"),
                   XDG_CACHE_HOME=str(self.home / "cache"), TMPDIR=str(self.home / "tmp"), MUJOCO_GL="egl",
                   OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONFAULTHANDLER="1")
        env.update(extra or {})
        return env

    def run_command(self, argv: Sequence[str], cwd: Path, timeout: float, module: str = "rlcr.cli",
                    extra_env: dict[str, str] | None = None) -> Completed:
        child = CHILD_CODE.format(mem=MEMORY_LIMIT_BYTES, fsize=FILE_SIZE_LIMIT_BYTES, module=module)
        return run_command([self.python, "-P", "-c", child, *argv], cwd, timeout, self.env(extra_env),
                           self.root / "sandboxes")


TINY_TRAIN_CONFIG = """\
total_steps = 64
n_worlds = 2
buffer_size = 256
batch_size = 16
learning_starts = 16
eval_period = 0
checkpoint_period = 0
eval_scenarios = ["paper-2v"]
eval_max_steps = 10
"""

SUITE_BASE = """\
# one cheap scenario: paper-2v, the exact search, the kinematic plant, one simulated second
name = "fuzz"
description = "the fuzzer's one-scenario suite"
keep_runs = false

[scenarios]
names = ["paper-2v"]

[run]
plant = "kinematic"
strategy = "search"

[closed_loop]
max_time = 1.0
"""


class _Evil:
    """Unpickling this creates the MARKER folder in the working folder: proof that a file ran code."""

    def __reduce__(self):
        return (os.mkdir, (MARKER,))


def make_assets(made: Path) -> Assets:
    """Every file an input is made from: the real ones in `made` (run/, train/) and their variants."""
    models = model_variants()
    return finish_assets(made, models, checkpoint_variants(made / "train"), trajectory_variants(made / "run"))


def finish_assets(made: Path, models: dict[str, bytes], checkpoints: dict[str, bytes],
                  trajectories: dict[str, bytes]) -> Assets:
    blobs: dict[str, bytes] = {"scenario": SCENARIO_FILE.read_bytes(), "suite": SUITE_BASE.encode(),
                               "scenario-3v": (SCENARIO_FILE.parent / "paper-3v.toml").read_bytes()}
    run_files = tuple(sorted(p.name for p in (made / "run").iterdir() if p.is_file()))
    for name in run_files:
        blobs[f"run/{name}"] = (made / "run" / name).read_bytes()
    blobs["train/config.toml"] = (made / "train" / "config.toml").read_bytes()
    blobs.update(models)
    blobs.update(checkpoints)
    blobs.update(trajectories)
    scenario_text = blobs["scenario"].decode()
    return Assets(blobs, scenario_text, lot_scenario_text(scenario_text), SUITE_BASE,
                  blobs["train/config.toml"].decode(), run_files, tuple(models), tuple(checkpoints),
                  tuple(trajectories))


def _torch_bytes(obj) -> bytes:
    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def model_variants() -> dict[str, bytes]:
    """The shipped model file and versions of it that are wrong in one way each."""
    import torch

    saved = _torch_bytes
    model = torch.load(MODEL_FILE, map_location="cpu", weights_only=True)
    state = model["state_dict"]
    return {
        "model-real": MODEL_FILE.read_bytes(),
        "model-version-99": saved({**model, "version": 99}),
        "model-format-x": saved({**model, "format": "x"}),
        "model-no-state-dict": saved({k: v for k, v in model.items() if k != "state_dict"}),
        "model-bad-shapes": saved({**model, "state_dict": {k: torch.zeros(1) for k in state}}),
        "model-extra-weights": saved({**model, "state_dict": {**state, "bogus.weight": torch.zeros(3)}}),
        "model-nan-weights": saved({**model, "state_dict": {
            k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in state.items()}}),
        "model-obs-shape-huge": saved({**model, "obs_shape": [10**9, 14, 14]}),
        "model-obs-shape-negative": saved({**model, "obs_shape": [-1, 14, 14]}),
        "model-obs-mode-nul": saved({**model, "obs_mode": "\0"}),
        "model-actions-huge": saved({**model, "n_actions": 10**18}),
        "model-network-path": saved({**model, "network": "../x"}),
        "model-config-list": saved({**model, "config": [1, 2]}),
        "model-not-dict": saved([1, 2, 3]),
        "model-tensor-only": saved(torch.zeros(3)),
        "model-evil-zip": saved({**model, "card": _Evil()}),
        "model-evil-pickle": pickle.dumps({"format": "rlcr-dqn", "x": _Evil()}, protocol=2),
    }


def checkpoint_variants(train_dir: Path) -> dict[str, bytes]:
    """The real checkpoint of a tiny training run and versions of it that are wrong in one way each."""
    import torch

    saved = _torch_bytes
    ckpt = torch.load(train_dir / "checkpoint.pt", map_location="cpu", weights_only=False)  # our own file
    return {
        "ckpt-real": (train_dir / "checkpoint.pt").read_bytes(),
        "ckpt-evil-zip": saved({**ckpt, "progress": _Evil()}),
        "ckpt-evil-pickle": pickle.dumps(_Evil(), protocol=2),
        "ckpt-no-online": saved({k: v for k, v in ckpt.items() if k != "online"}),
        "ckpt-progress-unknown-key": saved({**ckpt, "progress": {**ckpt["progress"], "bogus": 1}}),
        "ckpt-progress-string": saved({**ckpt, "progress": {**ckpt["progress"], "env_steps": "x"}}),
        "ckpt-progress-list": saved({**ckpt, "progress": [1, 2]}),
        "ckpt-rng-garbage": saved({**ckpt, "explore_rng": {"bit_generator": "x"}}),
        "ckpt-torch-rng-garbage": saved({**ckpt, "torch_rng": torch.zeros(3)}),
        "ckpt-config-seed": saved({**ckpt, "config": {**ckpt["config"], "seed": 1}}),
        "ckpt-config-unknown": saved({**ckpt, "config": {**ckpt["config"], "bogus": 1}}),
        "ckpt-config-string": saved({**ckpt, "config": "x"}),
        "ckpt-online-shapes": saved({**ckpt, "online": {k: torch.zeros(1) for k in ckpt["online"]}}),
        "ckpt-optimizer-garbage": saved({**ckpt, "optimizer": {"state": 1}}),
        "ckpt-not-dict": saved(42),
        "ckpt-model-file": MODEL_FILE.read_bytes(),
    }


def trajectory_variants(run_dir: Path) -> dict[str, bytes]:
    """trajectories.npz files of the real run folder that are wrong in one way each."""
    import numpy as np

    with np.load(run_dir / "trajectories.npz", allow_pickle=False) as data:
        traj = {k: data[k] for k in data.files}

    def npz(arrays: dict, allow_pickle: bool = False) -> bytes:
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays) if not allow_pickle else np.savez(buffer, **arrays)
        return buffer.getvalue()

    V, T = traj["states"].shape[:2]
    long_T = 300_000
    return {
        "traj-missing-id": npz({**traj, "vehicles": np.array(["v1", "v9"])}),
        "traj-duplicate-id": npz({**traj, "vehicles": np.array(["v1", "v1"])}),
        "traj-hostile-id": npz({**traj, "vehicles": np.array(["../x", "../../precious/notes.txt"])}),
        "traj-no-vehicles": npz({**traj, "vehicles": np.array([], dtype=str), "states": np.zeros((0, T, 5)),
                                 "inputs": np.zeros((0, T, 2))}),
        "traj-int-vehicles": npz({**traj, "vehicles": np.array([1, 2])}),
        "traj-states-shape": npz({**traj, "states": traj["states"][..., :4]}),
        "traj-states-transposed": npz({**traj, "states": traj["states"].transpose(1, 0, 2)}),
        "traj-t-decreasing": npz({**traj, "t": traj["t"][::-1].copy()}),
        "traj-t-one": npz({**traj, "t": traj["t"][:1], "states": traj["states"][:, :1],
                           "inputs": traj["inputs"][:, :1]}),
        "traj-nan": npz({**traj, "states": np.full_like(traj["states"], np.nan)}),
        "traj-huge": npz({**traj, "states": np.full_like(traj["states"], 1e300)}),
        "traj-strings": npz({**traj, "states": traj["states"].astype(str)}),
        "traj-complex": npz({**traj, "states": traj["states"].astype(complex)}),
        "traj-no-t": npz({k: v for k, v in traj.items() if k != "t"}),
        "traj-no-vehicles-key": npz({k: v for k, v in traj.items() if k != "vehicles"}),
        "traj-period-zero": npz({**traj, "control_period": np.float64(0.0)}),
        "traj-period-array": npz({**traj, "control_period": np.ones(3)}),
        "traj-period-nan": npz({**traj, "control_period": np.float64(np.nan)}),
        "traj-contacts-shape": npz({**traj, "contact_pairs": np.array([["v1", "v2", "v3"]]),
                                    "contact_counts": np.array([1])}),
        "traj-contacts-unknown": npz({**traj, "contact_pairs": np.array([["v1", "nobody"]]),
                                      "contact_counts": np.array([5])}),
        "traj-contacts-negative": npz({**traj, "contact_pairs": np.array([["v1", "v2"]]),
                                       "contact_counts": np.array([-5])}),
        "traj-object-array": npz({**traj, "vehicles": np.array(["v1", "v2"], dtype=object)},
                                 allow_pickle=True),
        "traj-evil-object": npz({**traj, "vehicles": np.array([_Evil(), "v2"], dtype=object)},
                                allow_pickle=True),
        "traj-lying-header": _lying_npz(traj, "states", (V, 10**8, 5)),
        "traj-lying-header-huge": _lying_npz(traj, "states", (10**6, 10**6, 5)),
        "traj-long": npz({**traj, "t": np.arange(long_T) * 0.01,
                          "states": np.repeat(traj["states"][:, -1:], long_T, axis=1),
                          "inputs": np.zeros((V, long_T, 2))}),
        "traj-not-zip": b"PK\x03\x04" + b"\0" * 100,
    }


def _lying_npz(arrays: dict, name: str, shape: tuple[int, ...]) -> bytes:
    """An .npz whose `name` array claims `shape` in its header but holds 80 bytes: a reader that allocates
    what the header says asks for 8 GB or more."""
    header = repr({"descr": "<f8", "fortran_order": False, "shape": shape})
    total = 10 + len(header) + 1
    header += " " * (-total % 64) + "\n"
    lying = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode("latin-1") + b"\0" * 80
    import numpy as np

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        for key, value in arrays.items():
            if key != name:
                one = io.BytesIO()
                np.save(one, value, allow_pickle=False)
                z.writestr(f"{key}.npy", one.getvalue())
        z.writestr(f"{name}.npy", lying)
    return buffer.getvalue()


# ---------------------------------------------------------------- running one command


@dataclass
class Completed:
    exit_code: int | None  # None: killed at the timeout
    signal: int | None  # the signal that ended it, if one did (other than ours at the timeout)
    timed_out: bool
    leftover: bool  # processes of its group still alive after it ended
    wall_s: float
    max_rss_kb: int
    stdout: str
    stderr: str


def run_command(cmd: Sequence[str], cwd: Path, timeout: float, env: dict[str, str], logs: Path) -> Completed:
    """Run `cmd` in its own process group with output to files; kill the group at the timeout."""
    logs.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=logs) as out, tempfile.TemporaryFile(dir=logs) as err:
        start = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                start_new_session=True)
        timed_out = False
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() - start > timeout:
                timed_out = True
                _kill_group(proc.pid)
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(POLL_S)
        wall = time.monotonic() - start
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here; keeps Popen from waiting again
        grace_end = time.monotonic() + LEFTOVER_GRACE_S
        while (leftover := _group_alive(proc.pid)) and time.monotonic() < grace_end:
            time.sleep(10 * POLL_S)
        if leftover:
            _kill_group(proc.pid)
        code = proc.returncode
        return Completed(None if timed_out else (code if code >= 0 else None),
                         None if timed_out or code >= 0 else -code, timed_out, leftover, wall,
                         usage.ru_maxrss, _read_output(out), _read_output(err))


def _kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def _read_output(f) -> str:
    size = f.seek(0, os.SEEK_END)
    f.seek(0)
    if size <= MAX_OUTPUT_READ:
        data = f.read()
    else:
        head = f.read(MAX_OUTPUT_READ // 2)
        f.seek(size - MAX_OUTPUT_READ // 2)
        data = head + f"\n[... {size - MAX_OUTPUT_READ} bytes left out ...]\n".encode() + f.read()
    return data.decode("utf-8", errors="replace")


# ---------------------------------------------------------------- sandboxes and their snapshots

Entry = tuple  # ("dir",), ("file", size, digest), ("link", target), ("other", mode)


def snapshot(root: Path) -> dict[str, Entry]:
    """Every path under `root` (not following links): kind, size and content digest of regular files."""
    out: dict[str, Entry] = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            path = Path(folder) / name
            rel = str(path.relative_to(root))
            info = path.lstat()
            if stat.S_ISDIR(info.st_mode):
                out[rel] = ("dir",)
            elif stat.S_ISLNK(info.st_mode):
                out[rel] = ("link", os.readlink(path))
            elif stat.S_ISREG(info.st_mode):
                if info.st_size <= MAX_HASHED_BYTES:
                    digest = hashlib.sha256(path.read_bytes()).hexdigest()
                else:
                    digest = f"mtime {info.st_mtime_ns}"
                out[rel] = ("file", info.st_size, digest)
            else:
                out[rel] = ("other", stat.S_IFMT(info.st_mode))
        dirs[:] = [d for d in dirs if not (Path(folder) / d).is_symlink()]
    return out


def file_changes(before: dict[str, Entry], after: dict[str, Entry], may_change: Iterable[str],
                 refused: bool) -> list[str]:
    """Paths created, removed or changed that the command had no business touching: anything outside its
    outputs, and, when it refused its input, any path that existed before."""
    allowed = tuple(may_change)
    problems = []
    for path in sorted(before.keys() | after.keys()):
        b, a = before.get(path), after.get(path)
        if b == a:
            continue
        what = "created" if b is None else "removed" if a is None else "changed"
        inside = any(path == m or path.startswith(m.rstrip("/") + "/") for m in allowed)
        if not inside or (refused and b is not None):
            problems.append(f"{what} {path}")
    return problems


def precious_files() -> tuple[tuple[str, FileContent], ...]:
    """Files next to every input that no command may touch (relative to the sandbox root)."""
    return (("precious/notes.txt", b"do not touch\n"), ("precious/sub/data.bin", bytes(range(256)) * 4),
            ("precious/link", Special("symlink", "notes.txt")),
            ("work/precious.toml", SCENARIO_FILE.read_bytes()),
            ("work/precious-dir/keep.json", b'{"keep": true}\n'))


def materialize(root: Path, base: str, files: Iterable[tuple[str, FileContent]], assets: Assets) -> None:
    token = str(root).encode()
    for rel, content in files:
        path = root / base / rel if base else root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content.replace(SANDBOX_TOKEN.encode(), token))
        elif isinstance(content, Derived):
            path.write_bytes(content.render(assets))
        elif content.kind == "folder":
            path.mkdir(exist_ok=True)
        elif content.kind == "fifo":
            os.mkfifo(path)
        else:
            os.symlink(content.target.replace(SANDBOX_TOKEN, str(root)), path)


# ---------------------------------------------------------------- judging


@dataclass(frozen=True)
class Problem:
    kind: str  # one of PROBLEM_KINDS
    detail: str


@dataclass
class Outcome:
    input: FuzzInput
    completed: Completed
    problems: list[Problem] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return bool(self.problems)


def output_problems(inp: FuzzInput, r: Completed) -> list[Problem]:
    """What is wrong with how a command ended and what it printed."""
    problems = []
    text = r.stdout + r.stderr
    if "Traceback (most recent call last)" in text or "Fatal Python error" in text:
        problems.append(Problem("traceback", _last_lines(r.stderr or r.stdout, 3)))
    if r.timed_out:
        problems.append(Problem("timeout", f"no end within {r.wall_s:.0f} s"))
    if any(sign in text for sign in MEMORY_SIGNS) or r.signal == signal.SIGKILL:
        problems.append(Problem("memory", f"peak {r.max_rss_kb // 1024} MB; " + _last_lines(r.stderr, 1)))
    elif r.signal is not None:
        problems.append(Problem("crash", f"killed by signal {signal.Signals(r.signal).name}"))
    if r.leftover:
        problems.append(Problem("leftover_process", "processes of the command still ran after it ended"))
    if r.exit_code is not None:
        if r.exit_code not in inp.exit_codes:
            problems.append(Problem("bad_exit_code",
                                    f"exit {r.exit_code}, expected one of {list(inp.exit_codes)}"))
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        if r.exit_code != 0 and not any(p.kind == "traceback" for p in problems):
            one_line = len(lines) == 1 and lines[0].startswith("rlcr: error: ")
            report = not lines and r.exit_code == 1 and r.stdout.strip()
            if not (one_line or report):
                problems.append(Problem("bad_output", f"exit {r.exit_code} with {len(lines)} stderr lines: "
                                                      + _last_lines(r.stderr or r.stdout, 2)))
    return problems


def suite_crashes(report: Path) -> list[Problem]:
    """The scenarios of an `eval` that crashed (rlcr records them with their traceback and exits 1): an
    exception no check caught, like a traceback of the command itself."""
    problems = []
    for path in sorted((report / "results").glob("*.json")) if report.is_dir() else ():
        try:
            result = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if not isinstance(result, dict) or result.get("outcome") != "crashed":
            continue
        error, trace = str(result.get("error", "")), str(result.get("traceback", ""))
        kind = ("memory" if any(s in error + trace for s in MEMORY_SIGNS)
                else "crash" if "exit code" in error and not trace else "traceback")
        problems.append(Problem(kind, f"scenario {result.get('key')} crashed in the suite: "
                                      + (_last_lines(trace, 3) if trace else error)))
    return problems


def _last_lines(text: str, n: int) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return " | ".join(line.strip()[:300] for line in lines[-n:]) if lines else "(no output)"


def run_input(inp: FuzzInput, session: Session, timeout: float = TIMEOUT_S) -> Outcome:
    """Run one input in a fresh sandbox and judge it."""
    root = Path(tempfile.mkdtemp(prefix="sandbox-", dir=session.root / "sandboxes"))
    try:
        (root / "work").mkdir()
        materialize(root, "", precious_files(), session.assets)
        materialize(root, "work", inp.files, session.assets)
        before = snapshot(root)
        argv = [a.replace(SANDBOX_TOKEN, str(root)) for a in inp.argv]
        r = session.run_command(argv, root / "work", inp.command.timeout(timeout))
        problems = output_problems(inp, r)
        after = snapshot(root)
        changes = file_changes(before, after, [f"work/{m}" for m in inp.command.may_change],
                               refused=r.exit_code == 2)
        if changes:
            problems.append(Problem("files_changed", "; ".join(changes[:8])
                                    + (f"; and {len(changes) - 8} more" if len(changes) > 8 else "")))
        if any(MARKER in path for path in after):
            problems.append(Problem("code_executed", f"the input ran code ({MARKER} was created)"))
        if inp.command is EVAL:
            problems += suite_crashes(root / "work" / "E")
        return Outcome(inp, r, problems)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def run_inputs(inputs: Sequence[FuzzInput], session: Session, workers: int = 2, timeout: float = TIMEOUT_S,
               report: Callable[[int, Outcome], None] | None = None) -> list[Outcome]:
    """Run every input, `workers` at a time; `report(k, outcome)` is called as each ends."""
    lock = threading.Lock()

    def one(k: int) -> Outcome:
        outcome = run_input(inputs[k], session, timeout)
        if report is not None:
            with lock:
                report(k, outcome)
        return outcome

    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, range(len(inputs))))


# ---------------------------------------------------------------- reports


def signature(outcome: Outcome) -> tuple[str, str, str, str]:
    """The class of a failure: command, mutation class, problem kinds, and the last line of its output with
    numbers and paths blurred."""
    r = outcome.completed
    last = _last_lines(r.stderr or r.stdout, 1)
    last = re.sub(r"/[^\s:'\"]*", "<path>", last)
    last = re.sub(r"\d+", "N", last)[:160]
    kinds = ",".join(sorted({p.kind for p in outcome.problems}))
    return outcome.input.command.name, outcome.input.mutation, kinds, last


def grouped_failures(outcomes: Iterable[Outcome]) -> list[tuple[tuple[str, str, str, str], list[Outcome]]]:
    groups: dict[tuple[str, str, str, str], list[Outcome]] = {}
    for o in outcomes:
        if o.failed:
            groups.setdefault(signature(o), []).append(o)
    return sorted(groups.items(), key=lambda item: (item[0][0], -len(item[1]), item[0]))


def failure_report(outcomes: Iterable[Outcome], max_groups: int = 60) -> str:
    """The failures grouped by class, each with one example input and the end of its output."""
    lines = []
    groups = grouped_failures(outcomes)
    for (command, mutation, kinds, _), members in groups[:max_groups]:
        o = members[0]
        lines.append(f"- {command} / {mutation}: {kinds} ({len(members)} input{'s' * (len(members) > 1)})")
        lines.append(f"    input: {o.input.describe()[:600]}")
        for p in o.problems:
            lines.append(f"    {p.kind}: {p.detail[:700]}")
        if any(p.kind == "traceback" for p in o.problems):
            lines.append("    traceback end: " + _last_lines(o.completed.stderr, 4)[:900])
    if len(groups) > max_groups:
        lines.append(f"... and {len(groups) - max_groups} more classes")
    return "\n".join(lines)


def counts(outcomes: Sequence[Outcome], wall_s: float, skipped: int = 0) -> dict:
    """The final JSON line's figures: inputs tried, and per kind of problem the inputs that showed it."""
    def n(kind: str) -> int:
        return sum(any(p.kind == kind for p in o.problems) for o in outcomes)

    return {"inputs": len(outcomes), "tracebacks": n("traceback"), "timeouts": n("timeout"),
            "files_changed": n("files_changed"), "memory_exceeded": n("memory"),
            "bad_exit_codes": n("bad_exit_code"),
            "bad_output": n("bad_output"), "crashes": n("crash"), "code_executed": n("code_executed"),
            "leftover_processes": n("leftover_process"), "failed_inputs": sum(o.failed for o in outcomes),
            "failure_classes": len(grouped_failures(outcomes)), "skipped": skipped,
            "max_rss_mb": max((o.completed.max_rss_kb // 1024 for o in outcomes), default=0),
            "wall_s": round(wall_s, 1)}


def save_failure(folder: Path, k: int, outcome: Outcome, assets: Assets) -> None:
    """The failing input's regular files, its command and what it printed, in folder/NNNN/."""
    where = folder / f"{k:04d}"
    (where / "work").mkdir(parents=True, exist_ok=True)
    inp = outcome.input
    regular = [(p, c) for p, c in inp.files if not isinstance(c, Special)]
    materialize(where, "work", regular, assets)
    (where / "input.json").write_text(json.dumps({
        "family": inp.family, "mutation": inp.mutation, "detail": inp.detail, "argv": list(inp.argv),
        "files": {p: _content_summary(c) for p, c in inp.files}, "exit_code": outcome.completed.exit_code,
        "problems": [[p.kind, p.detail] for p in outcome.problems]}, indent=1, ensure_ascii=False),
        encoding="utf-8")
    (where / "stdout.txt").write_text(outcome.completed.stdout, encoding="utf-8")
    (where / "stderr.txt").write_text(outcome.completed.stderr, encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--examples", type=int, default=300, help="inputs to try (default 300)")
    p.add_argument("--seed", type=int, default=1, help="seed of the inputs (default 1)")
    p.add_argument("--timeout", type=float, default=TIMEOUT_S,
                   help=f"seconds per command that only reads and answers (default {TIMEOUT_S:g}); strategy "
                        f"and train get {TORCH_FACTOR} times this, run and eval {SLOW_FACTOR} times")
    p.add_argument("--workers", type=int, default=2, help="commands at once (default 2)")
    p.add_argument("--verbose", action="store_true", help="a line for every input, not only the failing ones")
    p.add_argument("--out", help="folder for the failing inputs and fuzz.json (default: a new temporary "
                                 "folder)")
    args = p.parse_args(argv)
    if args.examples < 1 or args.workers < 1 or not args.timeout > 0:
        p.error("--examples and --workers must be >= 1 and --timeout > 0")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="rlcr-fuzz-"))
    out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="rlcr-fuzz-session-"))
    try:
        session = Session.prepare(work)
        inputs = draw_profile(session.assets, args.examples, args.seed)
        print(f"{len(inputs)} inputs (seed {args.seed}); failing ones are saved in {out / 'failures'}",
              flush=True)

        def report(k: int, o: Outcome) -> None:
            if args.verbose:
                print(f"[{k + 1}/{len(inputs)}] {'FAIL' if o.failed else 'ok'} exit {o.completed.exit_code} "
                      f"{o.completed.wall_s:.1f} s: {o.input.describe()[:160]} -> "
                      f"{_last_lines(o.completed.stderr or o.completed.stdout, 1)[:200]}", flush=True)
            if o.failed:
                save_failure(out / "failures", k, o, session.assets)
                kinds = ", ".join(sorted({p.kind for p in o.problems}))
                print(f"[{k + 1}/{len(inputs)}] FAIL {o.input.command.name} / {o.input.mutation}: {kinds}: "
                      f"{o.problems[0].detail[:200]}", flush=True)

        outcomes = run_inputs(inputs, session, args.workers, args.timeout, report)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    figures = counts(outcomes, time.monotonic() - start)
    print("\nfailures by class:" if figures["failed_inputs"] else "\nno failures")
    print(failure_report(outcomes, max_groups=200))
    (out / "fuzz.json").write_text(json.dumps(figures) + "\n", encoding="utf-8")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
