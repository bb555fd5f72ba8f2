"""MkDocs hook: the site's pages that live outside docs/ or are made from the code.

- ``index.md`` is the README, its links into docs/ made relative to docs/ and its link to
  benchmarks/README.md pointed at ``benchmarks.md``, which is that file;
- ``reference.md`` is the API reference: one mkdocstrings block per public name, in the
  order ``mpq_cli.__all__`` gives them, so the reference cannot drift from the API.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[2]


def _readme() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return text.replace("](docs/", "](").replace("](benchmarks/README.md)", "](benchmarks.md)")


def _reference() -> str:
    import mpq_cli

    lines = ["# API reference", "",
             "Every public name of `mpq_cli` (`from mpq_cli import ...`), from its docstrings.",
             ""]
    for name, module in mpq_cli._PUBLIC.items():
        lines += [f"## `{name}`", "", f"::: {module}.{name}", ""]
    return "\n".join(lines)


def on_files(files: Files, config: Any) -> Files:
    for uri, content in (("index.md", _readme()), ("reference.md", _reference()),
                         ("benchmarks.md", (ROOT / "benchmarks" / "README.md").read_text(
                             encoding="utf-8"))):
        files.append(File.generated(config, uri, content=content))
    return files
