"""Telling a killed run from a running one (``run.lock``), on a real run killed outright."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from mpq_cli.log import TOPIC_EXPERIENCE, inspect_main, recover_main, summarise
from mpq_cli.report.runs import load_runs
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


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_run_killed_outright_reads_as_killed_and_its_log_recovers(tmp_path, capsys):
    """SIGKILL to the run's whole process group (its log helper too, as the out-of-memory
    killer or a lost machine would): inspect and report say killed, and after
    ``mpq recover`` mcap's standard reader reads every message the log kept."""
    d = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpq_cli", "run", "env=seller", "approx=table",
         "agent.experiences=100000000", "logger.progress=off", "logger.every=50",
         f"hydra.run.dir={d}"],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while True:  # until the log holds some experiences
            assert proc.poll() is None, proc.stderr.read().decode()  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the run logged no experience in 120 s"
            try:
                if summarise(d / "run.mcap")["topics"][TOPIC_EXPERIENCE]["count"] > 0:
                    break
            except (OSError, ValueError, KeyError):  # not there yet
                pass
            time.sleep(0.1)
        assert live_status(d) == RUNNING
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()  # type: ignore[union-attr]
    assert json.loads((d / "summary.json").read_text())["status"] == "running"
    deadline = time.monotonic() + 10
    while lock_held(d) and time.monotonic() < deadline:
        time.sleep(0.01)  # the log helper, killed with the run, is still on its way out
    assert live_status(d) == KILLED

    assert inspect_main([str(d)]) == 0
    out = capsys.readouterr().out
    assert "UNFINISHED" in out and "run: killed" in out and f"mpq recover {d}" in out
    _, problems = load_runs(tmp_path)
    assert [(p.path, p.reason.split(":")[0]) for p in problems] == [(d, "killed")]

    kept = summarise(d / "run.mcap")
    before = _sha(d / "run.mcap")
    assert recover_main([str(d)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert _sha(d / "run.mcap") == before  # the original is left as it was
    with open(d / "run.recovered.mcap", "rb") as fh:
        got = [(ch.topic, json.loads(m.data))
               for _, ch, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert len(got) == kept["messages"] > 0
    indices = [m["index"] for topic, m in got if topic == TOPIC_EXPERIENCE]
    # logger.every=50 keeps the log, and the reading of it, small: every 50th experience
    assert indices == list(range(0, 50 * kept["topics"][TOPIC_EXPERIENCE]["count"], 50))
    assert summarise(d / "run.recovered.mcap")["finished"] is True
