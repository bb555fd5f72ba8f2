"""Reading runs for the report: a run whose summary still says "running" is told apart by its
run lock (``mpq_cli.runlock``)."""

from __future__ import annotations

import json

from mpq_cli.report.runs import load_runs
from mpq_cli.runlock import LOCK, RunLock

SUMMARY = {"env": "seller", "approx": "table", "seed": 0, "experiences": 10, "tuples_max": 5,
           "wall_time_s": 1.0, "status": "running", "eval": None}


def _reasons(root):
    runs, problems = load_runs(root)
    assert runs == []
    return {p.path.name: p.reason for p in problems}


def test_running_killed_and_incomplete_runs(tmp_path):
    for name in ("running", "killed", "old"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(SUMMARY))
    held = RunLock(tmp_path / "running")
    RunLock(tmp_path / "killed").release()  # as a killed run leaves it: there, and free
    try:
        reasons = _reasons(tmp_path)
    finally:
        held.release()
    assert reasons["running"] == f"still running: its process holds {LOCK}"
    assert reasons["killed"].startswith(f"killed: status 'running', but no process holds "
                                        f"its {LOCK}")
    assert "mpq recover" in reasons["killed"]
    assert reasons["old"].startswith(f"incomplete: status 'running', and no {LOCK}")


def test_other_statuses_are_as_the_summary_says(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "summary.json").write_text(json.dumps({**SUMMARY,
                                                            "status": "interrupted"}))
    assert _reasons(tmp_path) == {"r": "unfinished: status 'interrupted'"}
