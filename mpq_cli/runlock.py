"""Whether a run's process is still there: the run directory's ``run.lock``.

The runner holds an exclusive ``flock`` on ``run.lock`` from before ``summary.json`` first
says ``"running"`` until after it says how the run ended, and then removes the file. The
operating system drops the lock when the process ends, however it ends (SIGKILL, the
out-of-memory killer), and a lock, unlike a recorded process id, cannot be fooled by the id
being reused, and works from another host where the file system has ``flock`` (NFS does).
The run's log helper process (:mod:`mpq_cli.log.process_writer`) is forked with the lock, so a
run whose helper is still finishing its log counts as running. The file holds the process
id and host, for people.

So a ``summary.json`` that says ``"running"`` while nobody holds ``run.lock`` belongs to a
run that was killed (:func:`live_status`); without ``run.lock`` (a run of an mpq before run
locks, or a file system without ``flock``) nobody can tell, and the run is "incomplete".
"""

from __future__ import annotations

import json
import logging
import os
import socket
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no flock, so no run can be told killed
    fcntl = None  # type: ignore[assignment]

__all__ = ["CLAIM", "INCOMPLETE", "KILLED", "LOCK", "RUNNING", "ClaimHeld", "DirClaim",
           "LockHeld", "RunLock", "lock_held", "live_status"]

log = logging.getLogger(__name__)

LOCK = "run.lock"
RUNNING = "running"
KILLED = "killed"
INCOMPLETE = "incomplete"


CLAIM = ".mpq.claim"
"""The file a command holds while it writes a directory (:class:`DirClaim`)."""


class LockHeld(RuntimeError):
    """Another process holds the run directory's lock."""


class RunLock:
    """The lock a running run holds on ``run_dir/run.lock`` (module docstring). Raises
    :class:`LockHeld` if another process holds it; where the file system cannot lock, the
    run goes on without it (one warning)."""

    def __init__(self, run_dir: str | os.PathLike[str]) -> None:
        self.path = Path(run_dir) / LOCK
        self._fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if fcntl is not None:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.ftruncate(self._fd, 0)
            os.write(self._fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
        except BlockingIOError:
            os.close(self._fd)
            self._fd = None
            raise LockHeld(f"{self.path}: another process holds it (a run is writing "
                           f"this directory)") from None
        except OSError as exc:  # e.g. ENOLCK: a file system without flock
            log.warning("%s: cannot lock (%s); a kill of this run cannot be told apart "
                        "from its running", self.path, exc)

    def release(self) -> None:
        """Let go of the lock (idempotent). ``run.lock`` goes too, unless ``summary.json``
        still says "running" (a run that could not write how it ended keeps it, free, so
        it reads as killed, not as incomplete)."""
        if self._fd is None:
            return
        os.close(self._fd)  # drops the lock (the helper process that shared it has ended)
        self._fd = None
        if _status(self.path.parent) != RUNNING:
            self.path.unlink(missing_ok=True)


def lock_held(run_dir: str | os.PathLike[str]) -> bool | None:
    """True if a process holds ``run_dir``'s run lock, False if none does, None if there is
    no ``run.lock`` or it cannot be tested here."""
    if fcntl is None:
        return None
    try:
        fd = os.open(Path(run_dir) / LOCK, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return None
    finally:
        os.close(fd)  # also lets go of the shared lock just taken
    return False


def _status(run_dir: Path) -> str | None:
    try:
        status = json.loads((run_dir / "summary.json").read_text()).get("status")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return None
    return status if isinstance(status, str) else None


def live_status(run_dir: str | os.PathLike[str]) -> str | None:
    """The run's status: ``summary.json``'s, except that a run whose summary says
    ``"running"`` is ``"killed"`` when no process holds its lock and ``"incomplete"`` when
    there is no lock to ask. None without a readable status in ``summary.json``."""
    d = Path(run_dir)
    status = _status(d)
    if status != RUNNING:
        return status
    held = lock_held(d)
    if held:
        return RUNNING
    after = _status(d)  # a run that has just ended writes its summary, then lets go
    if after != RUNNING:
        return after
    return KILLED if held is False else INCOMPLETE


class ClaimHeld(RuntimeError):
    """Another command is writing the directory (:class:`DirClaim`)."""


class DirClaim:
    """One writer per directory: the exclusive ``flock`` a command (``mpq run``, ``mpq run
    -m``, ``mpq report``, ``mpq reproduce``) takes on ``path`` before it writes anything into
    the directory that file guards, held until the command ends. A second command is
    refused with :class:`ClaimHeld` before it touches a file. The operating system drops
    the lock however the command ends, so a killed command's claim file is free for the
    next one, which then finds what the killed one left (and refuses to overwrite it).
    ``what`` says who holds it, for the refused command's message.

    Where the file system cannot lock, the command goes on without the claim (one
    warning), as :class:`RunLock` does."""

    def __init__(self, path: str | os.PathLike[str], what: str) -> None:
        self.path = Path(path)
        self._fd: int | None = None
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                if fcntl is not None:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _text(fd)
                os.close(fd)
                raise ClaimHeld(f"another command is writing it ({holder})") from None
            except OSError as exc:  # e.g. ENOLCK: a file system without flock
                log.warning("%s: cannot lock (%s); two commands writing this directory at "
                            "once cannot be told apart", self.path, exc)
            try:  # a holder that just let go removed the file: claim the new one instead
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._fd = fd
        os.ftruncate(fd, 0)
        os.write(fd, f"{what}, pid {os.getpid()} on {socket.gethostname()}".encode())

    def release(self) -> None:
        """Let go of the claim and remove its file (idempotent): the file first, while still
        held, so no waiting command locks a file that is then removed."""
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> DirClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _text(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 4096).decode(errors="replace").strip() or "a process"
    except OSError:
        return "a process"
