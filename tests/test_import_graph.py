"""The package's layout, read with ``ast`` from the sources: no import circle in mpq_cli,
function-level imports included (one under ``if TYPE_CHECKING:`` never runs, so it is left
out); no module imports another's ``_private`` name, except inside a package that is
private as a whole; and the report's kit builds on no table or figure module."""

from __future__ import annotations

import ast
from pathlib import Path

import mpq_cli

PACKAGE = Path(mpq_cli.__file__).resolve().parent


def modules(root: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package by its dotted name (a package by its own name)."""
    out = {}
    for path in root.rglob("*.py"):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` blocks."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def imports(mods: dict[str, Path]) -> list[tuple[str, str, str]]:
    """(importing module, imported module or package, imported name or "") for every import
    of the package's own modules, anywhere in a module's body."""
    top = next(iter(mods)).split(".")[0]
    out = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        skip = _type_checking_only(tree)
        here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                out += [(mod, a.name, "") for a in node.names if a.name.split(".")[0] == top]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the package ``level - 1`` above this one
                    parent = here[:len(here) - node.level + 1]
                    base = ".".join(parent + ([base] if base else []))
                if base.split(".")[0] == top:
                    out += [(mod, base, a.name) for a in node.names]
    return out


def _owner(mods: dict[str, Path], name: str) -> str | None:
    """The module ``name`` lives in (``a.b.c``: a.b.c if it is a module, else a.b)."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package's modules it imports."""
    top = next(iter(mods)).split(".")[0]
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, base, name in imports(mods):
        target = _owner(mods, f"{base}.{name}" if name else base)
        if target is not None and target not in (mod, top):
            graph[mod].add(target)
    return graph


def _inside(mod: str, package: str) -> bool:
    return mod == package or mod.startswith(package + ".")


def private_imports(mods: dict[str, Path]) -> list[tuple[str, str]]:
    """(importing module, ``module.name``) where a module takes a ``_private`` name, module
    or package from outside the package that holds it. Inside a package that is private as
    a whole (``approx/_tree/``), its modules share their private names too."""
    found = []
    for mod, base, name in imports(mods):
        parts = (f"{base}.{name}" if name else base).split(".")
        private = [k for k, p in enumerate(parts) if p.startswith("_") and not p.startswith("__")]
        shared = [".".join(parts[:k + 1]) for k in private
                  if mods.get(".".join(parts[:k + 1]), Path()).name == "__init__.py"]
        if any(_inside(mod, pkg) for pkg in shared):
            continue  # the importer is inside the private package itself
        if not all(_inside(mod, ".".join(parts[:k])) for k in private):
            found.append((mod, ".".join(parts)))
    return found


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, edges = work[-1]
            w = next(edges, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_the_check_finds_a_circle(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from .. import c\n")  # lazy, relative
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nimport pkg.a\n")
    (pkg / "d.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from pkg import a\n")
    graph = import_graph(modules(pkg))
    assert graph["pkg.d"] == set()  # a type-only import never runs
    assert cycles(graph) == [["pkg.a", "pkg.c", "pkg.sub.b"]]


def test_the_check_finds_a_private_import(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub" / "_priv").mkdir(parents=True)
    for init in (pkg, pkg / "sub", pkg / "sub" / "_priv"):
        (init / "__init__.py").write_text("")
    (pkg / "sub" / "_priv" / "a.py").write_text("_x = 1\n")
    (pkg / "sub" / "_priv" / "b.py").write_text("from pkg.sub._priv.a import _x\n")  # inside
    (pkg / "sub" / "c.py").write_text("from pkg.sub._priv import a\n")  # its package: fine
    (pkg / "sub" / "e.py").write_text("from pkg.sub._priv.a import _x\n")  # not inside
    (pkg / "d.py").write_text("from pkg.sub._priv import a\nfrom pkg.sub.c import _y\n")
    assert sorted(private_imports(modules(pkg))) == [
        ("pkg.d", "pkg.sub._priv.a"), ("pkg.d", "pkg.sub.c._y"),
        ("pkg.sub.e", "pkg.sub._priv.a._x")]


def test_mpq_cli_has_no_import_circle():
    graph = import_graph(modules())
    assert graph["mpq_cli.report.catalog"] >= {"mpq_cli.report.seller"}  # the graph is read
    assert cycles(graph) == []


def test_no_module_imports_another_modules_private_name():
    assert private_imports(modules()) == []


def test_the_report_kit_builds_on_no_table_or_figure_module():
    kit = import_graph(modules())["mpq_cli.report.kit"]
    assert not {m for m in kit if m.startswith("mpq_cli.report.")} - {
        "mpq_cli.report.runs", "mpq_cli.report.stats"}
