"""The report's layout (docs/design.md, Report): its modules import each other without a
circle, function-level imports included (one under ``if TYPE_CHECKING:`` never runs, so it
is left out), and none imports another module's ``_private`` name; a table or figure needs
only the kit's public names. Read with ``ast`` from the sources."""

from __future__ import annotations

import ast
from pathlib import Path

import mpq_cli.report

REPORT = Path(mpq_cli.report.__file__).resolve().parent
PACKAGE = "mpq_cli.report"


def _modules() -> dict[str, Path]:
    return {(PACKAGE if p.stem == "__init__" else f"{PACKAGE}.{p.stem}"): p
            for p in sorted(REPORT.glob("*.py"))}


def _imports(path: Path) -> list[tuple[str, str | None]]:
    """(module, name) of every import of ``path`` outside ``if TYPE_CHECKING:`` blocks; name
    None for ``import module``."""
    tree = ast.parse(path.read_text())
    skip = {id(n) for node in ast.walk(tree)
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
            for stmt in node.body for n in ast.walk(stmt)}
    out: list[tuple[str, str | None]] = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the report package
                base = ".".join([*PACKAGE.split(".")[:len(PACKAGE.split(".")) - node.level + 1],
                                 *([base] if base else [])])
            out += [(base, a.name) for a in node.names]
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        for base, name in _imports(path):
            target = f"{base}.{name}" if name and f"{base}.{name}" in mods else base
            if target in mods and target != m:
                graph[m].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_report_modules_import_each_other_without_a_circle() -> None:
    graph = _graph()
    assert graph[f"{PACKAGE}.catalog"] >= {f"{PACKAGE}.{m}" for m in
                                           ("seller", "pendulum", "worm", "capacity",
                                            "figures")}  # the graph is read at all
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_one() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_report_module_imports_another_modules_private_name() -> None:
    found = [(m, base, name) for m, path in _modules().items()
             for base, name in _imports(path)
             if base.startswith("mpq_cli") and name is not None
             and name.startswith("_") and not name.startswith("__")]
    assert found == []


def test_the_kit_imports_no_table_or_figure_module() -> None:
    assert not _graph()[f"{PACKAGE}.kit"] & {f"{PACKAGE}.{m}" for m in
                                             ("seller", "pendulum", "worm", "capacity",
                                              "figures", "catalog", "main")}
