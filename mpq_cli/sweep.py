"""A sweep's own record: ``jobs.jsonl`` in the sweep directory, one JSON line per event.

``mpq run -m`` writes a ``start`` line (how many jobs the command line describes), each job
an ``end`` line when it stops (its number, status and directory), and the first interrupt an
``interrupt`` line. The lines serve three ends:

- a job's ``[k/N]`` line: k is the job's place among the ends, read from where its own line
  landed (an ``O_APPEND`` write is atomic on a local file system), so two jobs ending at
  once never print the same k;
- an interrupt: a job that has not started when the sweep was interrupted sees the
  ``interrupt`` line and does not run, as a job already running stops at its next block;
- the sweep's last line and exit code (:func:`tally`): 0 only if every job completed, 130
  after an interrupt, 1 after a failure.

The jobs write the lines themselves, from whichever process or machine runs them (joblib's
workers, SLURM, Ray), so the record needs nothing but the sweep directory they share.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

__all__ = ["JOBS", "REUSED", "SweepLog", "Tally", "current", "end", "ended", "expect", "interrupt",
           "interrupted", "on_interrupt", "set_aside", "tally"]

JOBS = "jobs.jsonl"

EXIT_FAILED = 1
EXIT_INTERRUPTED = 130

# statuses a job can end with in jobs.jsonl (a run's summary.json status, shortened)
COMPLETE, INTERRUPTED, FAILED, NOT_STARTED = "complete", "interrupted", "failed", "not started"
REUSED = "reused"
"""A job of ``mpq reproduce`` whose run an earlier invocation completed (:mod:`mpq_cli.resume`)."""

_expected: int | None = None  # the number of jobs pre-flight counted (main process only)
_current: Path | None = None  # the sweep directory Hydra resolved (main process only)


def expect(n: int | None) -> None:
    """Tell the sweep about to start how many jobs it has (``mpq run``'s pre-flight)."""
    global _expected, _current
    _expected = n
    _current = None


def current() -> Path | None:
    """The directory of the sweep this process started, once Hydra has resolved it."""
    return _current


def _append(path: Path, record: dict[str, Any]) -> int:
    """Append one line; the file's offset just after it."""
    data = (json.dumps(record) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, data)
        return os.lseek(fd, 0, os.SEEK_CUR)
    finally:
        os.close(fd)


def _records(path: Path, upto: int | None = None) -> list[dict[str, Any]]:
    try:
        with path.open("rb") as f:
            data = f.read() if upto is None else f.read(upto)
    except FileNotFoundError:
        return []
    out = []
    for line in data.splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # a line cut short by a kill: the others still count
            continue
    return out


def set_aside(sweep_dir: Path) -> None:
    """Rename an earlier sweep's ``jobs.jsonl`` (``jobs.1.jsonl``, ``jobs.2.jsonl``, ...), so
    that the sweep starting in ``sweep_dir`` keeps a record of its own (only ``mpq
    reproduce`` starts a sweep where one was)."""
    path = sweep_dir / JOBS
    if not path.exists():
        return
    k = 1
    while (sweep_dir / f"jobs.{k}.jsonl").exists():
        k += 1
    path.rename(sweep_dir / f"jobs.{k}.jsonl")


def interrupt(sweep_dir: Path) -> None:
    """Record that the sweep was interrupted: no job starts after this line."""
    if not any(r.get("event") == "interrupt" for r in _records(sweep_dir / JOBS)):
        _append(sweep_dir / JOBS, {"event": "interrupt"})


def interrupted(sweep_dir: Path) -> bool:
    return any(r.get("event") == "interrupt" for r in _records(sweep_dir / JOBS))


def end(sweep_dir: Path, num: int, status: str, out: Path, line: str = "") -> str:
    """Record that job ``num`` ended with ``status`` (``line``: what its ``[k/N]`` line
    says after the prefix, for :class:`Echo`); its ``[k/N]`` prefix."""
    short = status.split(":", 1)[0]
    offset = _append(sweep_dir / JOBS, {"event": "end", "num": num, "status": short,
                                        "dir": os.path.relpath(out, sweep_dir), "line": line})
    before = _records(sweep_dir / JOBS, offset)
    return _prefix(before)


def _prefix(before: list[dict[str, Any]]) -> str:
    """``[k/N]`` of the last end line of ``before`` (the records up to and including it)."""
    k = sum(r.get("event") == "end" for r in before)
    n = next((r["jobs"] for r in before if r.get("event") == "start"), None)
    return f"[{k}/{n}]" if n else f"[{k}]"


class Echo:
    """The ``[k/N]`` lines of a sweep whose jobs' stderr is not this process's (submitit's
    jobs write theirs into ``.submitit/``): a thread that reads ``jobs.jsonl`` as the end
    lines land and says each one here, until :meth:`stop`."""

    def __init__(self, sweep_dir: Path, every_s: float = 0.5) -> None:
        import threading

        self._path = sweep_dir / JOBS
        self._said = 0
        self._every = every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mpq-sweep-echo", daemon=True)
        self._thread.start()

    def _say(self) -> None:
        records = _records(self._path)
        ends = [i for i, r in enumerate(records) if r.get("event") == "end"]
        for i in ends[self._said:]:
            line = records[i].get("line") or f"{records[i].get('status')}: {records[i].get('dir')}"
            sys.stderr.write(f"mpq run: {_prefix(records[:i + 1])} {line}\n")
        self._said = len(ends)

    def _run(self) -> None:
        while not self._stop.wait(self._every):
            self._say()

    def stop(self) -> None:
        """Say what is left, then end the thread."""
        self._stop.set()
        self._thread.join()
        self._say()


@dataclass
class Tally:
    """How the jobs of a sweep ended."""

    jobs: int
    counts: dict[str, int] = field(default_factory=dict)
    was_interrupted: bool = False

    @property
    def exit_code(self) -> int:
        if self.was_interrupted:
            return EXIT_INTERRUPTED
        c = self.counts
        if c.get(FAILED) or c.get(INTERRUPTED) or c.get(NOT_STARTED) or self.missing:
            return EXIT_FAILED  # e.g. a job killed outright, or one stopped on its own
        return 0

    @property
    def missing(self) -> int:
        """Jobs without an end line: not started, or killed outright."""
        return max(self.jobs - sum(self.counts.values()), 0)

    def line(self, sweep_dir: Path) -> str:
        c = self.counts
        parts = [f"{c.get(COMPLETE, 0)} completed", f"{c.get(INTERRUPTED, 0)} interrupted",
                 f"{c.get(FAILED, 0)} failed"]
        if c.get(REUSED):
            parts.insert(1, f"{c[REUSED]} reused")
        not_run = c.get(NOT_STARTED, 0) + self.missing
        if not_run:
            parts.append(f"{not_run} not run")
        return (f"mpq run: {self.jobs} jobs: {', '.join(parts)}; sweep: {sweep_dir}; "
                f"next: mpq report {sweep_dir}")


def ended(sweep_dir: Path) -> tuple[int | None, list[dict[str, Any]]]:
    """The sweep's job count (its ``start`` line's) and its ``end`` records."""
    records = _records(sweep_dir / JOBS)
    jobs = next((r.get("jobs") for r in records if r.get("event") == "start"), None)
    return jobs, [r for r in records if r.get("event") == "end"]


def tally(sweep_dir: Path, jobs: int) -> Tally:
    records = _records(sweep_dir / JOBS)
    counts: dict[str, int] = {}
    for r in records:
        if r.get("event") == "end":
            counts[r["status"]] = counts.get(r["status"], 0) + 1
    return Tally(jobs, counts, any(r.get("event") == "interrupt" for r in records))


class SweepLog(Callback):
    """Hydra callback (``hydra.callbacks`` in ``conf/config.yaml``): at the start of a sweep,
    the ``start`` line, and the sweep directory for :func:`on_interrupt`."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        global _current
        sweep_dir = Path(str(config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        _current = sweep_dir
        _append(sweep_dir / JOBS, {"event": "start", "jobs": _expected})


def on_interrupt() -> None:
    """SIGINT or SIGTERM in the process that launches a sweep's jobs. The first records the
    interrupt (the jobs that run get the same signal from the terminal and stop at their next
    block), so the launcher's remaining jobs end at once as "not started"; a second one, or
    one before the sweep has started, stops it outright."""
    sweep_dir = _current
    if sweep_dir is None or interrupted(sweep_dir):
        raise KeyboardInterrupt
    interrupt(sweep_dir)
    sys.stderr.write("mpq run: interrupted: the running jobs finish their files and no new "
                     "job starts (interrupt again to stop at once)\n")
