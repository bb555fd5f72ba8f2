"""A sweep's jobs.jsonl: each job's place among the ends, the interrupt, and the tally."""

from __future__ import annotations

from pathlib import Path

import pytest

from mpq_cli import sweep


def _start(d: Path, jobs: int) -> None:
    sweep._append(d / sweep.JOBS, {"event": "start", "jobs": jobs})


def test_each_end_gets_its_own_place(tmp_path):
    _start(tmp_path, 3)
    marks = [sweep.end(tmp_path, num, "complete", tmp_path / str(num)) for num in (2, 0, 1)]
    assert marks == ["[1/3]", "[2/3]", "[3/3]"]


def test_a_sweep_of_unknown_size_counts_without_n(tmp_path):
    assert sweep.end(tmp_path, 0, "complete", tmp_path / "0") == "[1]"


@pytest.mark.parametrize("ends, interrupted, code, text", [
    (["complete", "complete"], False, 0, "2 completed, 0 interrupted, 0 failed"),
    (["complete", "failed: disk full"], False, 1, "1 completed, 0 interrupted, 1 failed"),
    (["complete"], False, 1, "1 completed, 0 interrupted, 0 failed, 1 not run"),  # a kill
    (["interrupted", "not started"], True, 130, "0 completed, 1 interrupted, 0 failed, 1 not run"),
    (["failed: x", "interrupted"], True, 130, "0 completed, 1 interrupted, 1 failed"),
])
def test_the_tally_says_how_the_jobs_ended(tmp_path, ends, interrupted, code, text):
    _start(tmp_path, 2)
    if interrupted:
        sweep.interrupt(tmp_path)
    for num, status in enumerate(ends):
        sweep.end(tmp_path, num, status, tmp_path / str(num))
    tally = sweep.tally(tmp_path, 2)
    assert tally.exit_code == code
    assert tally.line(tmp_path) == (f"mpq run: 2 jobs: {text}; sweep: {tmp_path}; next: mpq "
                                    f"report {tmp_path}")


def test_an_interrupt_is_recorded_once_and_seen_by_later_jobs(tmp_path):
    assert not sweep.interrupted(tmp_path)
    sweep.interrupt(tmp_path)
    sweep.interrupt(tmp_path)
    assert sweep.interrupted(tmp_path)
    assert (tmp_path / sweep.JOBS).read_text().count("interrupt") == 1


def test_a_line_cut_short_by_a_kill_does_not_hide_the_others(tmp_path):
    _start(tmp_path, 2)
    sweep.end(tmp_path, 0, "complete", tmp_path / "0")
    with (tmp_path / sweep.JOBS).open("a") as f:
        f.write('{"event": "end", "num": 1, "sta')
    assert sweep.tally(tmp_path, 2).counts == {"complete": 1}
