"""No import cycle between the package modules (issue #12).

The graph is built from the source (ast; nothing is imported): an edge for every
`import` of a package module anywhere in a module, the lazy ones inside functions
included (a cycle hidden behind a function-level import is still two modules that
cannot be understood apart), the ones under `if TYPE_CHECKING:` left out (they never
run: annotations only).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fortezza", "reconstruct", "overlays", "viewer", "publish", "sample_site")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, module: str, is_package: bool) -> list[tuple[str, int]]:
    """(imported name as written, absolute; line) for every import that runs."""
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for other in node.orelse:
                visit(other)
            return
        if isinstance(node, ast.Import):
            found.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            found.append((stem, node.lineno))
            found.extend((f"{stem}.{a.name}", node.lineno) for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _edges(tree: ast.AST, module: str, is_package: bool, known: set[str]) -> dict[str, int]:
    """{module of `known` that `tree` imports: line of the first such import}."""
    edges: dict[str, int] = {}
    for target, line in _imports(tree, module, is_package):
        # `from a.b import c`: the module a.b.c if there is one, else a.b (a name in it)
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target and target != module:
            edges.setdefault(target, line)
    return edges


def import_graph() -> dict[str, dict[str, int]]:
    """module -> {imported package module: line of the first such import}."""
    modules = _modules()
    known = set(modules)
    return {
        name: _edges(
            ast.parse(path.read_text(encoding="utf-8"), filename=str(path)),
            name,
            path.name == "__init__.py",
            known,
        )
        for name, path in modules.items()
    }


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def strongconnect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return out


def test_no_import_cycle_between_modules() -> None:
    graph = import_graph()
    assert len(graph) > 100 and "reconstruct.pipeline" in graph["fortezza.pipeline"]
    cycles = _cycles(graph)
    lines = [
        " -> ".join(comp)
        + ": "
        + ", ".join(
            f"{a} imports {b} (line {graph[a][b]})" for a in comp for b in graph[a] if b in comp
        )
        for comp in cycles
    ]
    assert not cycles, "import cycles:\n" + "\n".join(lines)


@pytest.mark.parametrize(
    ("source", "cycle"),
    [
        ({"a": "import b", "b": "from a import x"}, ["a", "b"]),
        ({"a": "def f():\n    from b import y", "b": "import a"}, ["a", "b"]),
        (
            {
                "a": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import b",
                "b": "import a",
            },
            None,
        ),
        ({"a": "import b", "b": "import c", "c": "pass"}, None),
    ],
)
def test_the_cycle_check_sees_lazy_imports_and_skips_typing_ones(
    source: dict[str, str], cycle: list[str] | None
) -> None:
    graph = {
        name: _edges(ast.parse(text), name, False, set(source)) for name, text in source.items()
    }
    assert _cycles(graph) == ([cycle] if cycle else [])
