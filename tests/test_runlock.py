"""Telling a killed run from a running one (``run.lock``)."""

from __future__ import annotations

import json
import os

import pytest

from mpq_cli.runlock import (
    INCOMPLETE,
    KILLED,
    LOCK,
    RUNNING,
    LockHeld,
    RunLock,
    live_status,
    lock_held,
)
from mpq_cli.runner import RunDirError, run


def _summary(d, status):
    (d / "summary.json").write_text(json.dumps({"status": status}))


def test_the_lock_tells_running_from_killed_and_goes_when_the_run_ends(tmp_path):
    lock = RunLock(tmp_path)
    _summary(tmp_path, "running")
    assert lock_held(tmp_path) is True and live_status(tmp_path) == RUNNING
    with pytest.raises(LockHeld, match=LOCK):  # a second run in the same directory
        RunLock(tmp_path)
    assert (tmp_path / LOCK).read_text().startswith(f"pid {os.getpid()} on ")
    lock.release()  # as a kill would: the summary still says running
    assert (tmp_path / LOCK).is_file() and lock_held(tmp_path) is False
    assert live_status(tmp_path) == KILLED
    (tmp_path / LOCK).unlink()
    assert lock_held(tmp_path) is None and live_status(tmp_path) == INCOMPLETE
    lock = RunLock(tmp_path)
    _summary(tmp_path, "complete")
    lock.release()
    assert not (tmp_path / LOCK).exists() and live_status(tmp_path) == "complete"


def test_a_run_holds_its_lock_while_it_runs_and_leaves_none(compose_run, tmp_path,
                                                             monkeypatch):
    from mpq_cli.runner import RunRecorder

    seen = []
    original = RunRecorder.experience_block

    def experience_block(self, *args, **kwargs):
        seen.append(live_status(tmp_path / "run"))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(RunRecorder, "experience_block", experience_block)
    run(compose_run("env=seller", "agent.experiences=300", "logger.progress=off"),
        tmp_path / "run")
    assert seen and set(seen) == {RUNNING}
    assert not (tmp_path / "run" / LOCK).exists()
    assert live_status(tmp_path / "run") == "complete"


def test_a_directory_another_run_is_writing_is_refused(compose_run, tmp_path):
    lock = RunLock(tmp_path)
    try:
        with pytest.raises(RunDirError, match=LOCK):
            run(compose_run("env=seller", "agent.experiences=300", "logger.progress=off"),
                tmp_path)
    finally:
        lock.release()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
