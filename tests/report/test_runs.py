"""Reading runs for the report: a run whose summary still says "running" is told apart by its
run lock (``mpq_cli.runlock``)."""

from __future__ import annotations

import json

from mpq_cli.log import RunLog
from mpq_cli.report.runs import load_runs
from mpq_cli.runlock import LOCK, RunLock

SUMMARY = {"env": "seller", "approx": "table", "seed": 0, "experiences": 10, "tuples_max": 5,
           "wall_time_s": 1.0, "status": "running", "eval": None}


def _reasons(root):
    runs, problems = load_runs(root)
    assert runs == []
    return {p.path.name: p.reason for p in problems}


def test_running_killed_and_incomplete_runs(tmp_path):
    for name in ("running", "killed", "killed_log_finished", "old"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(SUMMARY))
    with RunLog(tmp_path / "killed_log_finished", config={"env": "seller"}) as log:
        for i in range(300):
            log.experience(i, 0, [1.0], [2.0], 3.0, [4.0], False, 0.5, True)
    data = (tmp_path / "killed_log_finished" / "run.mcap").read_bytes()
    (tmp_path / "killed" / "run.mcap").write_bytes(data[:len(data) // 2])
    held = RunLock(tmp_path / "running")
    for name in ("killed", "killed_log_finished"):  # as a killed run leaves it: there, free
        RunLock(tmp_path / name).release()
    try:
        reasons = _reasons(tmp_path)
    finally:
        held.release()
    assert reasons["running"] == f"still running: its process holds {LOCK}"
    killed = (f"killed: status 'running', but no process holds its {LOCK} (killed outright, "
              f"e.g. SIGKILL or out of memory)")
    assert reasons["killed"] == killed + "; `mpq recover` writes a complete copy of its run.mcap"
    assert reasons["killed_log_finished"] == killed  # its log helper finished the file
    assert reasons["old"].startswith(f"incomplete: status 'running', and no {LOCK}")


def test_other_statuses_are_as_the_summary_says(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "summary.json").write_text(json.dumps({**SUMMARY,
                                                            "status": "interrupted"}))
    assert _reasons(tmp_path) == {"r": "unfinished: status 'interrupted'"}
