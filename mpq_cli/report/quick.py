"""Whether a directory of runs is a quick one: ``mpq reproduce`` writes :data:`MARKER` into
its output directory (``{"quick": true|false, "experiments": [...]}``), and ``mpq report``
marks a report of quick runs as such, in its title and at the top of every table
(:data:`BANNER`), so that 600-experience numbers are never read beside the thesis's
columns as if they were its protocol."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["BANNER", "MARKER", "Marker", "is_quick", "read_marker", "write_marker"]

MARKER = "reproduce.json"
"""What ``mpq reproduce`` writes into its ``--out`` directory before its sweeps start."""

BANNER = ("**Quick runs** (`mpq reproduce --quick`): small budgets and few seeds, made to "
          "check that every experiment runs. These numbers do not follow the thesis's "
          "protocol and do not compare with its columns.")
"""The line at the top of a quick report and of each of its tables."""


def write_marker(out: Path, quick: bool, experiments: Sequence[str]) -> None:
    """Say in ``out`` how its runs were made (``mpq reproduce``)."""
    (out / MARKER).write_text(json.dumps({"quick": bool(quick),
                                          "experiments": list(experiments)}, indent=2) + "\n")


@dataclass(frozen=True)
class Marker:
    """What :data:`MARKER` says."""

    quick: bool
    experiments: tuple[str, ...]


def read_marker(out: Path) -> Marker | None:
    """``out``'s marker, or None if it has none (or it cannot be read)."""
    try:
        data = json.loads((out / MARKER).read_text())
        return Marker(data["quick"] is True, tuple(str(e) for e in data["experiments"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _says_quick(path: Path) -> bool:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False  # an unreadable marker says nothing; the runs still count
    return isinstance(data, dict) and data.get("quick") is True


def is_quick(root: Path) -> bool:
    """Whether the runs under ``root`` (or some of them) came from ``mpq reproduce
    --quick``: a quick marker in ``root``, in a folder above it (a report of one sweep of a
    quick reproduce), or in a folder below it."""
    root = Path(root).resolve()
    above = [d / MARKER for d in (root, *root.parents)]
    return any(_says_quick(p) for p in above if p.is_file()) or any(
        _says_quick(p) for p in root.rglob(MARKER))
