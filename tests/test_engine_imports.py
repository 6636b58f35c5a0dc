"""No import circle among the engine's modules (issue 25, item 4).

Every import of every module under ``ehcli/engine/`` (those inside functions
and under ``TYPE_CHECKING`` too) of another engine module is an edge; the
graph must have no cycle. The loops share what they both need through
:mod:`ehcli.engine.source`, below them.
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

ENGINE = REPO / "ehcli" / "engine"


def _imports(path: Path) -> set[str]:
    """The engine modules ``path`` imports, by their last name."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            modules = [node.module]
        elif isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        else:
            continue
        for module in modules:
            if module.startswith("ehcli.engine."):
                names.add(module.split(".")[2])
    return names


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One cycle of ``graph`` (its modules in order), or [] when it has none."""
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        path.append(node)
        for after in sorted(graph.get(node, ())):
            if state.get(after) == 1:
                return [*path[path.index(after) :], after]
            if after not in state and (found := visit(after)):
                return found
        path.pop()
        state[node] = 2
        return []

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return []


def test_the_engine_has_no_import_circle():
    graph = {path.stem: _imports(path) - {path.stem} for path in ENGINE.glob("*.py")}
    assert "compiled_loop" in graph["loop"], "the test reads the imports it should"
    assert _cycle(graph) == [], " -> ".join(_cycle(graph))


def test_a_circle_is_found():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) == []
