"""The layers of rlcr: each package imports only from the layers below it, and nothing imports in a cycle.

Every import counts, function-local ones included (a local import that dodges a cycle is still a cycle).
The picture, lowest first (the README's "Layout" shows it too):

    core -> scenario -> grid -> strategy -> rl -> planning -> control -> sim -> audit -> run
         -> evaluation -> cli

`rlcr/__init__.py` (the version and the Gymnasium registrations, by string) may be imported from anywhere.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).parents[1] / "rlcr"
LAYERS = ("core", "scenario", "grid", "strategy", "rl", "planning", "control", "sim", "audit", "run",
          "evaluation", "cli", "__main__")  # rlcr/__main__.py: `python -m rlcr`, the cli's entry


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> str | None:
    """The layer of an rlcr module (`rlcr.control.dmpc` -> `control`); None for the package root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def rlcr_imports(path: Path) -> set[str]:
    """Every rlcr module `path` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "rlcr"}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module.split(".")[0] == "rlcr":
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names
                      if (PACKAGE.parent / node.module.replace(".", "/") / a.name).with_suffix(".py").exists()
                      or (PACKAGE.parent / node.module.replace(".", "/") / a.name).is_dir()}
    return found


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_package_is_a_layer():
    assert {layer_of(m) for m in MODULES} - {None} <= set(LAYERS)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_downwards(module):
    own = layer_of(module)
    if own is None:
        return
    upward = [m for m in rlcr_imports(MODULES[module])
              if layer_of(m) is not None and LAYERS.index(layer_of(m)) > LAYERS.index(own)]
    assert not upward, f"{module} ({own}) imports from higher layers: {upward}"


def test_no_import_cycles():
    graph = {m: {i for i in rlcr_imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, trail: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(trail[trail.index(n):] + [n] if n in trail else [m, n])
            elif n not in state:
                visit(n, trail + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_grid_mechanics_load_nothing_heavy():
    code = ("import sys, rlcr.grid.world, rlcr.grid.episode; "
            "print(sorted(m for m in ('pettingzoo', 'torch', 'mujoco', 'casadi') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


MAX_MODULE_LINES = 600


def test_no_module_is_over_600_lines():
    long = {m: n for m, p in MODULES.items()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


@pytest.mark.slow
def test_loading_a_policy_does_not_load_the_training_loop():
    code = "import sys, rlcr.rl.policy; print('rlcr.rl.dqn' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_nothing_refers_to_files_outside_the_repository():
    outside = [f"{m}: {line.strip()}" for m, p in MODULES.items()
               for line in p.read_text(encoding="utf-8").splitlines()
               if "facts.md" in line or "../shared" in line]
    assert not outside, outside
