"""A sweep's joblib workers, forked from one process that has made the start-up every job needs.

Hydra's joblib launcher runs each job in a loky worker: a new Python that imports Hydra and
``mpq_cli`` and loads the compiled kernels before its first job, about 2.5 s of one core per
worker and sweep (the kernels' load alone is numba's 1.5 s target set-up). Under
:func:`forked_workers`, loky starts its workers through Python's ``forkserver`` instead: one
server process, started while Hydra composes the sweep, imports and loads all that once
(:mod:`mpq_cli._preload`), and each worker is a fork of it, ready at once.

Nothing else about a worker changes. The server is a fresh single-threaded process (forking it
is safe where forking the sweep's own, threaded process would not be), its workers get the
thread caps loky gives its own (:func:`thread_caps`), and each job still runs in a process of
its own lifetime, as before. A launcher other than joblib's loky processes (``backend``,
``prefer`` or ``require`` set otherwise, or one job at a time) is left as it is.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.forkserver
import os
from collections.abc import Iterator, Mapping
from typing import Any

__all__ = ["PRELOAD", "THREAD_VARS", "forked_workers", "loky_processes", "thread_caps"]

PRELOAD = "mpq_cli._preload"
"""The module the fork server imports before it forks the first worker."""

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS",
               "NUMEXPR_NUM_THREADS")
"""The variables that cap a process's BLAS, OpenMP and numba threads: the ones joblib's
workers set (its private ``MAX_NUM_THREADS_VARS``, which tests/test_workers.py holds this
list to)."""


def loky_processes(launcher: Mapping[str, Any]) -> int | None:
    """The number of loky worker processes the Hydra ``launcher`` config starts (joblib's
    effective ``n_jobs``), or None where it starts none: another launcher, another joblib
    backend, threads, or a single job at a time (joblib then runs the jobs in-process)."""
    if not str(launcher.get("_target_", "")).endswith("JoblibLauncher"):
        return None
    if launcher.get("backend") not in (None, "loky") or launcher.get("prefer") == "threads":
        return None
    if launcher.get("require") == "sharedmem":
        return None
    import joblib

    n = launcher.get("n_jobs")
    workers = int(joblib.effective_n_jobs(-1 if n is None else n))
    return workers if workers > 1 else None


def thread_caps(workers: int, environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The thread caps a loky worker gets when there are ``workers`` of them: each variable
    as ``environ`` (default ``os.environ``) sets it, else ``cpu_count() // workers`` (at
    least 1), as joblib's loky backend gives its workers."""
    import joblib

    env = os.environ if environ is None else environ
    default = str(max(joblib.cpu_count() // workers, 1))
    return {var: env.get(var, default) for var in THREAD_VARS}


@contextlib.contextmanager
def forked_workers(workers: int | None) -> Iterator[None]:
    """Within the block, loky starts its workers as forks of a server that has imported and
    loaded what jobs use (started here, so that it does so while the sweep is composed).
    ``workers`` (:func:`loky_processes`) None changes nothing. The start method is restored
    afterwards; the server stays for a later sweep of the same process."""
    if workers is None:
        yield
        return
    from joblib.externals.loky.backend import context

    caps = thread_caps(workers)
    saved = {var: os.environ.get(var) for var in caps}
    os.environ.update(caps)  # the server, and so each worker, starts with them
    try:
        multiprocessing.set_forkserver_preload([PRELOAD])
        multiprocessing.forkserver.ensure_running()
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
    before = context.get_start_method()
    context.set_start_method("forkserver", force=True)
    try:
        yield
    finally:
        context.set_start_method(before, force=True)
