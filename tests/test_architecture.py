"""The house: one-way dependencies between the packages, no import cycles, one namespace.

The import graph is read from the code itself (every ``import`` and ``from ... import``,
including those inside functions), so the picture in docs/INTERFACES.md cannot drift from it.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("recon", "descriptors", "motion", "tracker", "tools")
# each package may import only the packages to its left (docs/INTERFACES.md)
LAYER = {name: i for i, name in enumerate(PACKAGES)}
# inside tools: the I/O layer sits below everything else of tools
TOOLS_BOTTOM = "tools.io"


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).with_suffix("")
            name = ".".join(rel.parts)
            mods[name.removesuffix(".__init__")] = p
    return mods


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an absolute dotted import refers to (None: not the project's)."""
    if name != "hulltrack" and not name.startswith("hulltrack."):
        return None
    name = name.removeprefix("hulltrack").removeprefix(".")
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported dotted name) of every import in a file, relative ones resolved."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(ROOT).with_suffix("")
    package = ".".join(rel.parts[:-1])  # a module's package; an __init__'s own package
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(["hulltrack", *base] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for _, name in _imports(p):
            target = _resolve(name)
            if target is not None and target != m:
                g[m].add(target)
    return g


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in g:
        if v not in index:
            visit(v)
    return out


def _package_graph(g: dict[str, set[str]]) -> dict[str, set[str]]:
    pg: dict[str, set[str]] = {p: set() for p in PACKAGES}
    for m, targets in g.items():
        for t in targets:
            a, b = m.split(".")[0], t.split(".")[0]
            if a != b:
                pg[a].add(b)
    return pg


def test_no_file_cycles():
    assert _cycles(_graph()) == []


def test_no_package_cycles():
    assert _cycles(_package_graph(_graph())) == []


def test_dependencies_point_one_way():
    wrong = []
    for m, targets in _graph().items():
        for t in targets:
            a, b = m.split(".")[0], t.split(".")[0]
            if LAYER[b] > LAYER[a]:
                wrong.append(f"{m} imports {t}")
    assert wrong == []


def test_io_layer_imports_nothing_else_of_tools():
    wrong = [f"{m} imports {t}" for m, ts in _graph().items() if m.startswith(TOOLS_BOTTOM)
             for t in ts if t.startswith("tools.") and not t.startswith(TOOLS_BOTTOM)]
    assert wrong == []


def test_every_import_uses_the_namespace():
    """``import motion`` would load a second copy of a module (or another distribution's
    ``tools``); every project import goes through ``hulltrack.``."""
    bare = []
    for p in MODULES.values():
        for line, name in _imports(p):
            if name.split(".")[0] in PACKAGES:
                bare.append(f"{p.relative_to(ROOT)}:{line}: {name}")
    for p in list((ROOT / "tests").rglob("*.py")) + list((ROOT / "bench").rglob("*.py")):
        tree = ast.parse(p.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                     else [])
            bare += [f"{p.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                     if n.split(".")[0] in PACKAGES]
    assert bare == []


def test_pyproject_lists_every_subpackage():
    """setuptools' explicit package list is the installed tree: a folder missing from it is
    importable in the editable checkout but absent from a wheel."""
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(conf["tool"]["setuptools"]["packages"])
    found = {"hulltrack." + ".".join(p.parent.relative_to(ROOT).parts)
             for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py")}
    assert found == listed
    mapping = conf["tool"]["setuptools"]["package-dir"]
    assert {f"hulltrack.{p}": p for p in PACKAGES} == mapping


@pytest.mark.parametrize("source, expected", [
    ("import hulltrack.motion.skeleton\n", "motion.skeleton"),
    ("from hulltrack.tracker import track\n", "tracker"),
    ("from hulltrack.tools.io.atomic import write_text\n", "tools.io.atomic"),
    ("import numpy\n", None),
])
def test_resolver_on_known_imports(tmp_path, source, expected):
    """The graph reader itself: a project import resolves to its module, others to None."""
    tree = ast.parse(source)
    node = tree.body[0]
    name = node.names[0].name if isinstance(node, ast.Import) else node.module
    assert _resolve(name) == expected
