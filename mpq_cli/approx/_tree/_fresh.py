"""Imported first by the package: numba's cache of the tree's kernels, and of the pendulum's
compiled episode that calls them, is compiled again when any of their sources changed
(:mod:`mpq_cli._kernel_cache`)."""

from __future__ import annotations

from pathlib import Path

from mpq_cli._kernel_cache import refresh

_HERE = Path(__file__).resolve().parent
_PACKAGE = _HERE.parents[1]

FAMILY = [*sorted(_HERE.glob("*.py")), _PACKAGE / "approx" / "tree_config.py",
          _PACKAGE / "protocols" / "_pendulum_episode.py", _PACKAGE / "envs" / "pendulum.py"]
"""The sources whose kernels call each other: this package's, the settings' declarations the
layout's slots and codes come from, and the pendulum's compiled episode with the integrator
it calls."""
STAMP = _HERE / "__pycache__" / "kernel-sources.sha256"

refresh(FAMILY, STAMP)
