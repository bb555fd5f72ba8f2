"""Numba's on-disk cache checked against every source a kernel is compiled from.

Numba keys a cached kernel to its own source file only (to a hash of the file's content,
in the numba versions we support; to its modification time and size in older ones). A
kernel that calls a kernel of another module (``approx/_tree/update.py`` calling
``rupture.py``), or that reads another module's constants (the slots ``_tree/layout.py``
takes from the settings' declarations), would keep the machine code it was compiled with
after the other module changed. :func:`refresh` removes the cached kernels of every file of
such a family when any of their sources changed since the family was last checked, so numba
compiles them all again; a stamp of the sources' hash, beside numba's cache files, says when
it last did.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = ["cache_dirs", "refresh"]


def cache_dirs(source: Path) -> Iterator[Path]:
    """The folders numba may keep ``source``'s cached kernels in, as numba's own cache
    locators name them: ``__pycache__`` beside it, ``NUMBA_CACHE_DIR`` if set, and the
    user's cache folder (where numba goes when the package's folder cannot be written)."""
    from numba.core import caching, config

    # a locator reads only its function's first line number (to tell kernels apart in one
    # file), which the folder does not depend on
    def stand_in() -> None:
        pass

    kinds: list[Any] = [caching.InTreeCacheLocator, caching.UserWideCacheLocator]
    if getattr(config, "CACHE_DIR", None):
        kinds.append(caching.UserProvidedCacheLocator)
    for kind in kinds:
        yield Path(kind(stand_in, str(source)).get_cache_path())


def _forget(source: Path) -> None:
    """Remove every cached kernel (index and data files) numba keeps for ``source``."""
    for folder in cache_dirs(source):
        for cached in [*folder.glob(f"{source.stem}.*.nbi"), *folder.glob(f"{source.stem}.*.nbc")]:
            cached.unlink(missing_ok=True)


def refresh(files: Sequence[Path], stamp: Path) -> bool:
    """Forget the cached kernels of every file in ``files`` unless ``stamp`` holds the hash
    of their sources; True if it did. Call it before any of them defines its kernels. A
    folder that cannot be written (an installed package, whose sources do not change) is
    left as it is."""
    # a stamp written by the earlier refresh, which touched the files instead (numba no longer
    # looks at their times), may stand beside stale kernels: never take it for this one's
    digest = hashlib.sha256(b"forget\0")
    for f in sorted(files):
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return False
    except OSError:
        pass
    try:
        for f in files:
            _forget(f)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(want)
    except OSError:
        return False
    return True
