"""One line on standard error when numba starts compiling our kernels in this process.

The kernels are cached on disk (next to the package, or in the user's cache folder when the
package folder is not writable: numba's own fallback). pip install fills the cache
(``mpq_cli/_warmup.py``, run by the build backend), so a run compiles only when that cache
does not fit it (another numba, Python or CPU), and says so. Loading from the cache
broadcasts no compile event, so the line appears only when compiling really happens.
"""

from __future__ import annotations

import sys

from numba.core import event

__all__ = ["announce_compiles"]

MESSAGE = ("mpq: compiling the numba kernels (about 20 s, once; pip install does it ahead "
           "for the numba it installs) ...")


class _Notice(event.Listener):
    def __init__(self) -> None:
        self.shown = False

    def on_start(self, ev: event.Event) -> None:
        dispatcher = (ev.data or {}).get("dispatcher")
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
        if not self.shown and module.startswith("mpq_cli."):
            self.shown = True
            sys.stderr.write(MESSAGE + "\n")
            sys.stderr.flush()

    def on_end(self, ev: event.Event) -> None:
        pass


_NOTICE = _Notice()
_installed = False


def announce_compiles() -> None:
    """Listen for numba's compile events (once per process; every kernel module calls it)."""
    global _installed
    if not _installed:
        event.register("numba:compile", _NOTICE)
        _installed = True
