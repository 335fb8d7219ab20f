"""tools/ imports one way: io < cache, observers < stages, pipeline < cli, demo (no cycle).

Read from the code (every import statement, also those inside functions), so a cycle hidden
in a function body is found too.
"""

from __future__ import annotations

import ast
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def _module(path: Path) -> str:
    rel = path.relative_to(TOOLS).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(["hulltrack.tools", *parts])


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    modules = {_module(p): p for p in TOOLS.rglob("*.py")}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_no_import_cycle_in_tools():
    assert _cycle(_graph()) is None


def test_a_cycle_is_found():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_layers_point_one_way():
    graph = _graph()
    io = {m for m in graph if m.startswith("hulltrack.tools.io")}
    for m in io:
        assert graph[m] <= io, f"{m} imports {graph[m] - io} above tools/io"
    above_stages = {"hulltrack.tools.pipeline", "hulltrack.tools.cache",
                    "hulltrack.tools.observers", "hulltrack.tools.recordings",
                    "hulltrack.tools.progress", "hulltrack.tools.cli", "hulltrack.tools.commands",
                    "hulltrack.tools.demo", "hulltrack.tools.rrlog"}
    for m in ("hulltrack.tools.stages", "hulltrack.tools.training_data"):
        assert not graph[m] & above_stages, f"{m} (pure) imports {graph[m] & above_stages}"
    for m in graph:
        if m != "hulltrack.tools.cli":
            assert "hulltrack.tools.cli" not in graph[m], f"{m} imports the CLI"
    assert "hulltrack.tools.commands" not in graph["hulltrack.tools.demo"]
