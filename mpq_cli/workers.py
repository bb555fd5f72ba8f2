"""Processes forked from one server that has made the start-up every job and sweep needs: a
sweep's joblib workers, and the sweeps ``mpq reproduce`` starts.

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

:func:`start_command` does the same for a whole ``mpq`` command: ``mpq reproduce`` starts each
experiment's ``mpq run -m`` sweep as a fork of the server rather than as a new interpreter
(about 2.5 s of one core a sweep: imports, Hydra, the kernels), with the environment,
standard output and standard error the command would have had.
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import importlib
import multiprocessing
import multiprocessing.forkserver
import os
import signal
import subprocess
import sys
import threading
import traceback
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

__all__ = ["PRELOAD", "THREAD_VARS", "Command", "forked_workers", "freeze_start_up",
           "guessed_workers", "in_process", "loky_processes", "serve_ahead", "start_command",
           "thread_caps"]

PRELOAD = "mpq_cli._preload"
"""The module the fork server imports before it forks the first process."""

_JOBLIB_LAUNCHER = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"
"""The ``_target_`` of Hydra's joblib launcher, ``mpq run``'s default."""

FORKSERVER = "forkserver" in multiprocessing.get_all_start_methods()
"""Whether this platform has Python's fork server (not Windows): without it, workers and
commands start as new interpreters, as before."""

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS",
               "NUMEXPR_NUM_THREADS")
"""The variables that cap a process's BLAS, OpenMP and numba threads: the ones joblib's
workers set (its private ``MAX_NUM_THREADS_VARS``, which tests/test_workers.py holds this
list to)."""


def freeze_start_up() -> None:
    """Leave what this process has made so far out of every later garbage collection, once a
    process (forks keep it): the modules, Hydra's and numba's state, about 145,000 objects
    that live as long as the process. A full collection walks every object it tracks, about
    80 ms here, and a run that allocates much (formatting its log's messages) sets off
    several; frozen, they walk only what the run itself makes. What is garbage already is
    collected first, so none of it is kept. Nothing a run computes depends on when the
    collector runs."""
    if gc.get_freeze_count() == 0:
        gc.collect()
        gc.freeze()


def _joblib_jobs(launcher: Mapping[str, Any]) -> int | None:
    """The jobs the Hydra ``launcher`` config runs at once if it is joblib's (its effective
    ``n_jobs``), else None."""
    if not str(launcher.get("_target_", "")).endswith("JoblibLauncher"):
        return None
    import joblib

    n = launcher.get("n_jobs")
    return int(joblib.effective_n_jobs(-1 if n is None else n))


def loky_processes(launcher: Mapping[str, Any]) -> int | None:
    """The number of loky worker processes the Hydra ``launcher`` config starts (joblib's
    effective ``n_jobs``), or None where it starts none: another launcher, another joblib
    backend, threads, or a single job at a time (joblib then runs the jobs in-process)."""
    if not FORKSERVER or launcher.get("require") == "sharedmem":
        return None
    if launcher.get("backend") not in (None, "loky") or launcher.get("prefer") == "threads":
        return None
    workers = _joblib_jobs(launcher)
    return workers if workers is not None and workers > 1 else None


def in_process(launcher: Mapping[str, Any]) -> bool:
    """Whether the Hydra ``launcher`` config runs a sweep's jobs in the launching process:
    joblib's launcher with one job at a time (joblib then runs them there, in order)."""
    return _joblib_jobs(launcher) == 1


def usable_cores() -> int:
    """The cores this process may run on (SLURM's ``cpus_per_task`` where it binds them)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def spare_core(environ: Mapping[str, str] | None = None) -> bool:
    """Whether a run in this process has a core to spare beside its own, for a helper
    process: the cores it may count on are 2 or more. Those are its thread cap where its
    launcher set one (``OMP_NUM_THREADS`` in ``environ``, default ``os.environ``: joblib's
    workers and ``mpq reproduce``'s sweeps get the cores over the jobs running at once, Ray's
    tasks their ``num_cpus``), else :func:`usable_cores`."""
    env = os.environ if environ is None else environ
    share = usable_cores()
    try:
        share = min(share, int(env.get("OMP_NUM_THREADS") or share))
    except ValueError:  # not a number: no cap anyone can read
        pass
    return share >= 2


def thread_caps(workers: int, environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The thread caps a loky worker gets when there are ``workers`` of them: each variable
    as ``environ`` (default ``os.environ``) sets it, else ``cpu_count() // workers`` (at
    least 1), as joblib's loky backend gives its workers."""
    import joblib

    env = os.environ if environ is None else environ
    default = str(max(joblib.cpu_count() // workers, 1))
    return {var: env.get(var, default) for var in THREAD_VARS}


_SERVING = False
"""Whether this process has started the fork server."""

_AHEAD: dict[str, str] | None = None
"""The thread caps of the server :func:`serve_ahead` started, until a sweep takes it."""


def _serve(environ: Mapping[str, str], survive_term: bool = False) -> None:
    """Start the fork server (once a process), with the thread caps of ``environ`` in its
    environment: numpy's BLAS, loaded there, reads them once. ``survive_term``: the server
    ignores SIGTERM (as it ignores SIGINT), so that a signal to the whole process group
    stops the commands it forked but leaves it to tell their ends to the parent."""
    global _SERVING
    saved = {var: os.environ.get(var) for var in THREAD_VARS}
    for var in THREAD_VARS:
        if var in environ:
            os.environ[var] = environ[var]
    term = None
    if survive_term and threading.current_thread() is threading.main_thread():
        term = signal.signal(signal.SIGTERM, signal.SIG_IGN)  # an ignored signal stays so
    try:
        multiprocessing.set_forkserver_preload([PRELOAD])
        multiprocessing.forkserver.ensure_running()
        _SERVING = True
    finally:
        if term is not None:
            signal.signal(signal.SIGTERM, term)
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


def guessed_workers(argv: Sequence[str]) -> int | None:
    """The loky workers ``mpq run ARGV`` will start, as far as its command line tells
    without composing: a sweep (``-m``) on the default joblib launcher, with the
    ``hydra.launcher.n_jobs`` it gives (default: every core); None where the command line
    names another config folder, config or launcher, or sets any launcher setting but
    ``n_jobs``, or runs one job at a time."""
    multirun = ("-m", "--multirun")
    if not any(arg in multirun for arg in argv):
        return None
    n_jobs = -1
    for arg in argv:
        key, _, value = arg.lstrip("+~").partition("=")
        if arg in multirun:
            continue
        if arg.startswith("-") or key in ("hydra/launcher", "hydra.searchpath"):
            return None  # --config-dir, -cn, ...: a launcher we cannot read from here
        if key == "hydra.launcher.n_jobs":
            try:
                n_jobs = int(value)
            except ValueError:
                return None
        elif key.startswith("hydra.launcher"):
            return None
    try:
        return loky_processes({"_target_": _JOBLIB_LAUNCHER, "n_jobs": n_jobs})
    except ValueError:  # n_jobs=0: pre-flight says what is wrong with it
        return None


def serve_ahead(workers: int) -> None:
    """Start the fork server :func:`forked_workers` will want for ``workers`` workers now:
    it imports and loads for 2-2.5 s, as long as pre-flight and Hydra's composition of a
    sweep take, so a server started before them is ready when the first job is (started
    after pre-flight, the first job waited about 1.5 s for it). A sweep that turns out to
    want other thread caps stops it and starts its own."""
    global _AHEAD
    if not _SERVING:  # a server running already (a process's earlier sweep) stays as it is
        _AHEAD = thread_caps(workers)
        _serve(_AHEAD)


@contextlib.contextmanager
def forked_workers(workers: int | None) -> Iterator[None]:
    """Within the block, loky starts its workers as forks of a server that has imported and
    loaded what jobs use (started here, so that it does so while the sweep is composed, or
    before pre-flight by :func:`serve_ahead`). ``workers`` (:func:`loky_processes`) None
    changes nothing. The start method is restored afterwards; the server stays for a later
    sweep of the same process (with the thread caps of the first)."""
    global _AHEAD, _SERVING
    if workers is None:
        yield
        return
    from joblib.externals.loky.backend import context

    caps = thread_caps(workers)
    if _AHEAD is not None and _AHEAD != caps:  # started ahead for other caps: not this one
        multiprocessing.forkserver._forkserver._stop()  # type: ignore[attr-defined]
        _SERVING = False
    _AHEAD = None
    _serve(caps)
    before = context.get_start_method()
    context.set_start_method("forkserver", force=True)
    try:
        yield
    finally:
        context.set_start_method(before, force=True)


def _command_main(module: str, args: list[str], environ: dict[str, str], stderr: str,
                  stdout: str, cwd: str) -> None:
    """In the fork: ``python -m MODULE ARGS`` (its ``main(ARGS)``, the exit status it
    returns), with ``environ`` as its environment, in the folder ``cwd``, standard output
    and standard error appended to the files ``stdout`` and ``stderr``."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the server's SIG_IGN is not the command's
    os.environ.clear()
    os.environ.update(environ)
    os.chdir(cwd)
    for fd, path in ((1, stdout), (2, stderr)):
        opened = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
        os.dup2(opened, fd)
        os.close(opened)
    code = 1
    try:
        code = importlib.import_module(module).main(args)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - printed as the interpreter would, then the end
        traceback.print_exc()
    # End as the interpreter ends a process: threads' exit hooks first (loky shuts its idle
    # workers down there), then atexit, then the streams. multiprocessing's own end of a
    # child would first wait for every child process, loky's idle workers too (5 minutes)
    threading._shutdown()  # type: ignore[attr-defined]
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


class Command:
    """An ``mpq`` command running in a fork of the server (:func:`start_command`): what
    :class:`subprocess.Popen` offers of a process, for one that has no new interpreter."""

    def __init__(self, process: multiprocessing.process.BaseProcess) -> None:
        self._process = process

    @property
    def returncode(self) -> int | None:
        """The exit status; minus the signal's number for a command a signal ended; None
        while it runs."""
        return self._process.exitcode

    def poll(self) -> int | None:
        """:attr:`returncode`, without waiting."""
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for the command to end (at most ``timeout`` seconds): its
        :attr:`returncode`, None if it still runs."""
        self._process.join(timeout)
        return self._process.exitcode

    def kill(self) -> None:
        """End the command at once (SIGKILL)."""
        self._process.kill()


def start_command(module: str, args: Sequence[str], env: Mapping[str, str],
                  stderr: str, stdout: str | None = None,
                  cwd: str | None = None) -> Command | subprocess.Popen[bytes]:
    """Start ``python -m MODULE ARGS`` (``mpq_cli.cli``, ``["run", "-m", ...]``: a module
    whose ``main(args)`` returns the exit status) in a fork of the server: environment
    ``env`` (whose thread caps the server is started with, if it is not running yet), in the
    folder ``cwd`` (default: this process's), standard output appended to the file
    ``stdout`` (default: the null device), standard error to the file ``stderr``. Without a
    fork server, that command in a process of its own."""
    cwd = os.getcwd() if cwd is None else str(cwd)
    if not FORKSERVER:
        with contextlib.ExitStack() as files:
            err = files.enter_context(open(stderr, "ab"))
            out = (subprocess.DEVNULL if stdout is None
                   else files.enter_context(open(stdout, "ab")))
            return subprocess.Popen([sys.executable, "-m", module, *args], stdout=out,
                                    stderr=err, env=dict(env), cwd=cwd)
    _serve(env, survive_term=True)
    process = multiprocessing.get_context("forkserver").Process(
        target=_command_main,
        args=(module, list(args), dict(env), stderr, stdout or os.devnull, cwd), daemon=False)
    process.start()
    return Command(process)
