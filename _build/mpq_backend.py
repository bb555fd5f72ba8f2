"""The package's PEP 517 build backend: setuptools', plus the numba kernels compiled into
numba's cache while pip builds the package (issue 14).

Without it a fresh install's first ``mpq run`` spends about 20 s compiling the kernels. Here
``build_editable`` and ``build_wheel`` first run ``mpq_cli._warmup`` in a subprocess, which
compiles every kernel signature runs use into ``mpq_cli/**/__pycache__`` (numba's cache
beside the source); an editable install runs from those very files, and a wheel carries the
cache files as package data. numba loads a cached kernel only for the same numba version,
Python version, CPU, source file contents and bytecode; anything else simply compiles again at
the first run, as without this backend.

The warm-up runs with the numba the package will run with: the target environment's when it
already has numba (a reinstall, or ``--no-build-isolation``), otherwise the build
environment's, which pip resolves from the same requirement as the install it is about to
make (``get_requires_for_build_*`` add the kernels' dependencies, taken from pyproject.toml).
``MPQ_PRECOMPILE=0`` skips it. A failed warm-up warns and never fails the build.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path
from typing import Any

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403 - every hook we do not override

ROOT = Path(__file__).resolve().parent.parent
# what mpq_cli._warmup imports; the version specifiers come from [project] dependencies
_WARMUP_IMPORTS = ("numpy", "numba", "gymnasium")
_WARMUP = """
import pathlib, sys
import mpq_cli
# this tree's mpq_cli, not an installed copy elsewhere
assert pathlib.Path(mpq_cli.__file__).resolve().parent == pathlib.Path(sys.argv[1]), mpq_cli
from mpq_cli._warmup import warm_up
warm_up()
"""


def _enabled() -> bool:
    return os.environ.get("MPQ_PRECOMPILE", "1").strip().lower() not in ("0", "false", "no", "off")


def _warmup_requirements() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return [d for d in deps if re.split(r"[\s<>=!~;\[]", d, maxsplit=1)[0] in _WARMUP_IMPORTS]


def _target_env() -> dict[str, str]:
    """The environment without pip's build isolation: pip points PYTHONPATH at its own
    sitecustomize (which swaps site-packages for the build environment's) and sets
    PYTHONNOUSERSITE; without both the interpreter sees what the package will run with."""
    env = dict(os.environ)
    env.pop("PYTHONNOUSERSITE", None)
    env["PYTHONPATH"] = str(ROOT)
    return env


def _build_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def _has_numba(env: dict[str, str]) -> bool:
    # numba alone decides: the cache is numba's (the warm-up skips the pendulum's kernels where
    # gymnasium is not installed yet, e.g. a conda environment that came with numba)
    return subprocess.run([sys.executable, "-c", "import numba"], cwd=ROOT, env=env,
                          capture_output=True).returncode == 0


def _warm_up() -> None:
    if not _enabled():
        return
    target = _target_env()
    env = target if _has_numba(target) else _build_env()
    done = subprocess.run([sys.executable, "-c", _WARMUP, str(ROOT / "mpq_cli")], cwd=ROOT,
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        warnings.warn("mpq: compiling the numba kernels at build time failed "
                      f"({tail[0]}); the first run will compile them", stacklevel=2)


def get_requires_for_build_wheel(config_settings: dict[str, Any] | None = None) -> list[str]:
    extra = _warmup_requirements() if _enabled() else []
    return _setuptools.get_requires_for_build_wheel(config_settings) + extra


def get_requires_for_build_editable(config_settings: dict[str, Any] | None = None) -> list[str]:
    extra = _warmup_requirements() if _enabled() else []
    return _setuptools.get_requires_for_build_editable(config_settings) + extra


def build_wheel(wheel_directory: str, config_settings: dict[str, Any] | None = None,
                metadata_directory: str | None = None) -> str:
    _warm_up()  # before setuptools copies the package data, the cache files among them
    return _setuptools.build_wheel(wheel_directory, config_settings, metadata_directory)


def build_editable(wheel_directory: str, config_settings: dict[str, Any] | None = None,
                   metadata_directory: str | None = None) -> str:
    _warm_up()
    return _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
