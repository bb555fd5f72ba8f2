"""Numba's on-disk cache checked against every source a kernel is compiled from.

Numba keys a cached kernel to its own source file's modification time and size only. A
kernel that calls a kernel of another module (``approx/_tree/update.py`` calling
``rupture.py``, the pendulum's compiled episode calling the tree's search) would keep the
machine code it was compiled with after the other module changed. :func:`refresh` gives
every file of such a family a new modification time when any of their sources changed since
the family was last checked, so numba compiles them again; a stamp of the sources' hash,
beside numba's cache files, says when it last did.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["refresh"]


def refresh(files: Sequence[Path], stamp: Path) -> bool:
    """Touch ``files`` unless ``stamp`` holds the hash of their sources; True if it did.
    Call it before any of them defines its kernels (numba reads a file's time then). A
    folder that cannot be written (an installed package, whose sources do not change)
    is left as it is."""
    digest = hashlib.sha256()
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
            os.utime(f)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(want)
    except OSError:
        return False
    return True
