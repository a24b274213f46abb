"""The data package's shape: no file over 400 lines, and no import cycle among its modules,
counting every import statement (inside functions and ``if TYPE_CHECKING:`` blocks too)."""

from __future__ import annotations

import ast
from pathlib import Path

import ddnerf.data

ROOT = Path(ddnerf.data.__file__).parent
PACKAGE = "ddnerf.data"


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def imports(path: Path, known: set[str]) -> set[str]:
    """The data modules ``path`` imports anywhere in its body: ``import a.b``, ``from a.b import
    c`` (``a.b.c`` when that is a module, else ``a.b``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known
                     else node.module for a in node.names]
        else:
            continue
        out |= {n for n in names if n in known}
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every cycle found by a depth-first search (each as the path that closes it)."""
    found, state = [], {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                found.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_among_the_data_modules():
    found = modules()
    graph = {name: imports(path, set(found)) - {name} for name, path in found.items()}
    assert graph["ddnerf.data.registry"] >= {"ddnerf.data.readers.blender", "ddnerf.data.ros.bag"}
    assert cycles(graph) == []
    inner = [n for n, deps in graph.items() if n != PACKAGE and PACKAGE in deps]
    assert inner == [], "a data module imports the package itself (its __init__ imports all)"


def test_no_data_file_over_400_lines():
    sizes = {name: len(path.read_text().splitlines()) for name, path in modules().items()}
    assert {n: s for n, s in sizes.items() if s > 400} == {}
