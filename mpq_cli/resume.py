"""What lets ``mpq reproduce --out DIR`` run again into a DIR that holds a reproduce and
run only what is missing: the code's fingerprint, each sweep's reuse record and each job's
own record.

- :func:`fingerprint`: the package version plus a SHA-256 over the package's sources
  (``mpq_cli/``: Python, YAML, JSON and style files) and the config tree (``conf/``, with
  the experiment files). Any change to the code or to a setting file changes it, so every
  job then runs again.
- :data:`SWEEP_RECORD` (``reuse.json`` in a sweep directory): ``mpq reproduce`` writes it
  before it starts the sweep: the fingerprint, whether finished runs may be reused
  (``--fresh`` says no), the overrides the sweep was given and when this invocation
  started. A sweep directory with the file is one ``mpq reproduce`` made; the jobs read
  it there, so it works with any launcher whose jobs see the sweep directory (joblib,
  submitit, SLURM, Ray).
- :data:`JOB_RECORD` (``.reproduce.json`` in a run directory): written by the job when
  its run completed, with the fingerprint and the invocation that made it. A job reuses
  its directory's run when that run completed, the fingerprint is the same and the run's
  ``config.yaml`` is the config this job would write; otherwise (missing, failed, killed,
  interrupted or stale) the earlier files go and the job runs.

``mpq run -m`` does not use any of it: it refuses a sweep directory that holds runs. Only
the ``mpq run -m`` that ``mpq reproduce`` starts, with :data:`RESUME_ENV` naming its sweep
directory, may start in one (``docs/decisions.md`` D72).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path
from typing import Any

__all__ = ["JOB_RECORD", "RESUME_ENV", "SWEEP_RECORD", "StillRunning", "SweepRecord",
           "clear_run", "completed_by", "digest", "finished", "fingerprint", "job_record",
           "may_resume", "read_sweep_record", "write_job_record", "write_sweep_record"]

SWEEP_RECORD = "reuse.json"
JOB_RECORD = ".reproduce.json"
RESUME_ENV = "MPQ_REPRODUCE_SWEEP"
"""Set by ``mpq reproduce`` for the ``mpq run -m`` it starts: the sweep directory that
run may start in although it holds runs."""

_SOURCES = (".py", ".yaml", ".yml", ".json", ".mplstyle")


@dataclass(frozen=True)
class SweepRecord:
    """``reuse.json`` of a sweep directory that ``mpq reproduce`` made."""

    fingerprint: str
    reuse: bool
    """Whether a finished run may be kept (``--fresh``: no)."""
    overrides: tuple[str, ...]
    """The overrides the sweep was started with (the launcher's settings aside)."""
    invocation: str
    """When the ``mpq reproduce`` that wrote this started (local time, ISO 8601)."""


def _files(root: Path) -> list[tuple[str, Path]]:
    out = []
    for folder, dirs, names in os.walk(root, followlinks=True):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__" and not d.startswith("."))
        for name in names:
            if name.endswith(_SOURCES):
                path = Path(folder) / name
                out.append((path.relative_to(root).as_posix(), path))
    return sorted(out)


def digest(package: Path, conf: Path) -> str:
    """SHA-256 over the source files of ``package`` and ``conf`` (their paths and bytes)."""
    h = hashlib.sha256()
    for label, root in (("mpq_cli", package.resolve()), ("conf", conf.resolve())):
        for rel, path in _files(root):
            if label == "mpq_cli" and rel.startswith("conf/"):
                continue  # an installed wheel's config tree: hashed as conf
            h.update(f"{label}/{rel}\0".encode())
            h.update(path.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


@cache
def fingerprint(conf: Path) -> str:
    """The code's fingerprint (module docstring) with the config tree ``conf`` (the app's
    ``CONF_DIR``): ``<version>+<16 hex digits>``."""
    from mpq_cli import __version__

    return f"{__version__}+{digest(Path(__file__).parent, conf)[:16]}"


def write_sweep_record(sweep_dir: Path, record: SweepRecord) -> None:
    data = {**asdict(record), "overrides": list(record.overrides)}
    (sweep_dir / SWEEP_RECORD).write_text(json.dumps(data, indent=2) + "\n")


def read_sweep_record(sweep_dir: Path) -> SweepRecord | None:
    """The sweep's record, or None: not a sweep of ``mpq reproduce``, or unreadable (then
    nothing is reused)."""
    try:
        data = json.loads((sweep_dir / SWEEP_RECORD).read_text())
        return SweepRecord(str(data["fingerprint"]), bool(data["reuse"]),
                           tuple(str(o) for o in data["overrides"]), str(data["invocation"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def may_resume(target: Path) -> bool:
    """Whether this ``mpq run -m`` was started by ``mpq reproduce`` for ``target``."""
    given = os.environ.get(RESUME_ENV)
    return given is not None and given != "" and Path(given).resolve() == target.resolve()


def job_record(out: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((out / JOB_RECORD).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def write_job_record(out: Path, record: SweepRecord) -> None:
    """Say in the run directory that this invocation's code made its (completed) run."""
    (out / JOB_RECORD).write_text(json.dumps(
        {"fingerprint": record.fingerprint, "invocation": record.invocation}) + "\n")


def completed_by(out: Path, fingerprint: str) -> dict[str, Any] | None:
    """The summary of the run in ``out`` if it completed and code with ``fingerprint`` made
    it (its job record says so); else None."""
    from mpq_cli.runner import SUMMARY

    record = job_record(out)
    if record is None or record.get("fingerprint") != fingerprint:
        return None
    try:
        summary = json.loads((out / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("status") != "complete":
        return None
    return summary


def finished(out: Path, config_text: str, fingerprint: str) -> dict[str, Any] | None:
    """The summary of the run in ``out`` if it may be reused: it completed, this code made
    it (:func:`completed_by`) and its ``config.yaml`` is ``config_text``; else None."""
    from mpq_cli.runner import CONFIG

    summary = completed_by(out, fingerprint)
    if summary is None:
        return None
    try:
        same = (out / CONFIG).read_text() == config_text
    except OSError:
        return None
    return summary if same else None


class StillRunning(RuntimeError):
    """The run directory's lock is held: a run of an earlier invocation is still there."""


def clear_run(out: Path) -> None:
    """Remove an earlier run's files from ``out`` (Hydra's ``.hydra/`` of this job stays):
    it failed, was killed or interrupted, or is stale, and the job runs again. Raises
    :class:`StillRunning`, removing nothing, while a process still holds its run lock."""
    from mpq_cli.runlock import LOCK, lock_held
    from mpq_cli.runner import CONFIG, LOG, MCAP, SUMMARY

    if lock_held(out):
        raise StillRunning(f"{out}: a run of an earlier invocation is still running there "
                           f"(its run.lock is held); stop it, then run mpq reproduce again")
    for name in (JOB_RECORD, SUMMARY, MCAP, CONFIG, LOG, LOCK):
        with contextlib.suppress(FileNotFoundError):
            (out / name).unlink()
