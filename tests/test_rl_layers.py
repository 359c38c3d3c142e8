"""The layering of rlcr.rl: it imports only the lower layers and itself, without cycles, at module level, and
the policy loader does not pull in the training loop."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

RL = Path(__file__).resolve().parents[1] / "rlcr" / "rl"
LOWER_LAYERS = ("rlcr.errors", "rlcr.geometry", "rlcr.dynamics", "rlcr.userfiles", "rlcr.scenario",
                "rlcr.grid", "rlcr.strategy", "rlcr.rl")
"""What rl may import: the core, scenario, grid and strategy layers, and itself (never planning, control,
sim, audit, run, evaluation or the command line)."""
MAX_MODULE_LINES = 600
"""The most lines of a module of rlcr, so that each stays readable as a whole."""


def _modules() -> dict[str, Path]:
    return {f"rlcr.rl.{p.stem}": p for p in sorted(RL.glob("*.py")) if p.stem != "__init__"}


def _rlcr_imports(path: Path) -> list[tuple[str, bool]]:
    """(module, at module level) of every import of an rlcr module in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = set(map(id, tree.body))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found += [(name, id(node) in top) for name in names if name == "rlcr" or name.startswith("rlcr.")]
    return found


def _rl_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: {m for m, _ in _rlcr_imports(path) if m in modules and m != name}
            for name, path in modules.items()}


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in graph[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_the_layering_test_sees_every_rl_module():
    assert {"rlcr.rl.dqn", "rlcr.rl.policy", "rlcr.rl.checkpoint", "rlcr.rl.config"} <= set(_modules())


@pytest.mark.parametrize("name", sorted(_modules()))
def test_rl_imports_only_the_lower_layers_and_itself(name):
    bad = sorted({m for m, _ in _rlcr_imports(_modules()[name])
                  if not any(m == layer or m.startswith(layer + ".") for layer in LOWER_LAYERS)})
    assert not bad, f"{name} imports {bad}: rl may import only {', '.join(LOWER_LAYERS)}"


@pytest.mark.parametrize("name", sorted(_modules()))
def test_rl_imports_rlcr_modules_at_module_level_only(name):
    local = sorted({m for m, top in _rlcr_imports(_modules()[name]) if not top})
    assert not local, f"{name} imports {local} inside a function"


def test_rl_modules_import_each_other_without_a_cycle():
    graph = _rl_graph()
    cyclic = sorted(name for name in graph if name in _reachable(graph, name))
    assert not cyclic, f"import cycle through {cyclic}"


def test_the_policy_loader_does_not_import_the_training_loop():
    graph = _rl_graph()
    assert "rlcr.rl.dqn" not in _reachable(graph, "rlcr.rl.policy")
    assert "rlcr.rl.policy" in _reachable(graph, "rlcr.rl.dqn")  # the check sees the imports it is about


@pytest.mark.parametrize("name", sorted(_modules()))
def test_rl_modules_stay_small(name):
    n_lines = len(_modules()[name].read_text(encoding="utf-8").splitlines())
    assert n_lines <= MAX_MODULE_LINES, f"{name} has {n_lines} lines"
