"""What a report computes from the code alone, kept on disk from one process to the next:
the capacity figure's oracle curve (about 6 s of one core, the same in every report made
by one version of the code).

An entry is found by a hash of its name, its inputs, the code's fingerprint
(:func:`mpq_cli.resume.fingerprint`: the package version and every source and config
file's bytes) and the numpy and numba versions, so any change to the code computes it
afresh. Entries are JSON files in ``$MPQ_CACHE_DIR``, else ``$XDG_CACHE_HOME/mpq``, else
``~/.cache/mpq``. A folder that cannot be read or written costs only the time: the value
is computed as before.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["CACHE_ENV", "cache_dir", "load", "store"]

CACHE_ENV = "MPQ_CACHE_DIR"
"""The environment variable that names the cache's folder."""

_log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """The folder the entries live in (module docstring)."""
    given = os.environ.get(CACHE_ENV)
    if given:
        return Path(given)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "mpq"


def _path(name: str, inputs: Any) -> Path:
    import numba
    import numpy

    from mpq_cli.app import CONF_DIR
    from mpq_cli.resume import fingerprint

    key = json.dumps([name, inputs, fingerprint(CONF_DIR), numpy.__version__,
                      numba.__version__])
    return cache_dir() / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:24]}.json"


def load(name: str, inputs: Any) -> Any | None:
    """The value stored for ``name`` and ``inputs`` by this code, or None."""
    path = _path(name, inputs)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # not there, or cut short: computed again
        return None


def store(name: str, inputs: Any, value: Any) -> None:
    """Keep ``value`` (JSON) for ``name`` and ``inputs``; written whole or not at all."""
    path = _path(name, inputs)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(value, f)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:  # a read-only or full cache folder: the next report computes it
        _log.debug("report cache: %s not kept: %s", path, exc)
