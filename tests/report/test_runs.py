"""Reading runs for the report: a run whose summary still says "running" is told apart by its
run lock (``mpq_cli.runlock``); a complete run without a number for its headline result is
left out, with why; symlinked runs and sweeps are followed, each run read once, and a link
loop is passed over, with a warning."""

from __future__ import annotations

import json
import logging
import math

import pytest

from mpq_cli import registry as R
from mpq_cli.log import RunLog
from mpq_cli.report.runs import load_runs
from mpq_cli.runlock import LOCK, RunLock

from . import write_run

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


@pytest.mark.parametrize(("env", "results", "why"), [
    ("seller", {"profit": 1.0, "fraction_of_best": math.nan}, "eval.fraction_of_best is NaN"),
    ("seller", {"profit": 1.0, "fraction_of_best": None}, "eval.fraction_of_best is null"),
    ("seller", {}, "eval.fraction_of_best is missing (eval is empty)"),
    ("seller", {"profit": 1.0}, "eval.fraction_of_best is missing"),
    ("seller", {"fraction_of_best": "0.9"}, 'eval.fraction_of_best is not a number ("0.9")'),
    ("seller", {"fraction_of_best": True}, "eval.fraction_of_best is not a number (true)"),
    ("seller", {"fraction_of_best": math.inf}, "eval.fraction_of_best is inf"),
    ("pendulum", {"balance_time_s": 3.0}, "eval.balance_steps is missing"),
    ("worm", {"speed": math.nan}, "eval.speed is NaN"),
    ("gym", {"return": None}, "eval.return is null"),
    ("gridworld", {}, "eval.return is missing (eval is empty)"),
])
def test_a_complete_run_without_a_number_for_its_headline_is_left_out(tmp_path, env, results,
                                                                     why):
    write_run(tmp_path, "bad", env=env, eval=results)
    good = {R.env_spec(env).headline: 0.0}  # zero is a result
    write_run(tmp_path, "good", env=env, eval=good)
    runs, problems = load_runs(tmp_path)
    assert [r.path.name for r in runs] == ["good"]
    assert [(p.path.name, p.reason, p.run) for p in problems] == [
        ("bad", f"no headline result: {why}", True)]


def test_an_env_the_registry_does_not_know_keeps_its_runs(tmp_path):
    write_run(tmp_path, "r", env="retired", eval={})  # its headline key is unknown
    assert [r.env for r in load_runs(tmp_path)[0]] == ["retired"]


def test_symlinked_runs_and_sweeps_are_followed_and_each_run_read_once(tmp_path, caplog):
    elsewhere = tmp_path / "elsewhere"
    for s in range(2):
        write_run(elsewhere, f"sweep/seed{s}", seed=s)
    root = tmp_path / "runs"
    write_run(root, "own/seed0")
    write_run(root, "own/seed1", seed=1)
    (root / "linked_sweep").symlink_to(elsewhere / "sweep")  # a sweep kept elsewhere
    (root / "own" / "again").symlink_to(elsewhere / "sweep" / "seed1")  # one run, once more
    (root / "own_too").symlink_to("own")  # the same runs under a second name
    (root / "zz_real").symlink_to(elsewhere / "sweep" / "seed0")  # ... and a third
    (root / "own" / "loop").symlink_to("..")  # back up to the directory itself
    (root / "here").symlink_to(".")
    (root / "gone").symlink_to(tmp_path / "no_such_dir")  # dangling: nothing to read
    with caplog.at_level(logging.WARNING, logger="mpq_cli.report.runs"):
        runs, problems = load_runs(root)
    # the real folders first, under their own paths; then the links, each run once
    assert sorted(r.path.relative_to(root).as_posix() for r in runs) == [
        "linked_sweep/seed0", "linked_sweep/seed1", "own/seed0", "own/seed1"]
    assert len({r.path.resolve() for r in runs}) == len(runs) == 4
    loops = [(p.path.relative_to(root).as_posix(), p.reason, p.run) for p in problems]
    assert loops == [
        ("here", "a symlink loop: it points to ., a folder that holds it; not followed", False),
        ("own/loop", "a symlink loop: it points to .., a folder that holds it; not followed",
         False)]
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 2 and all("a symlink loop" in w for w in warned)


def test_a_link_up_out_of_the_directory_is_a_loop(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "seed0")
    (root / "up").symlink_to(tmp_path)  # holds the directory: would read it all again
    runs, problems = load_runs(root)
    assert [r.path.name for r in runs] == ["seed0"]
    assert [(p.path.name, p.run) for p in problems] == [("up", False)]


def test_a_run_in_the_folders_not_searched_is_not_read(tmp_path):
    write_run(tmp_path, "seed0")
    write_run(tmp_path, "report/figures/stray", seed=1)
    write_run(tmp_path, "seed0/.hydra/x", seed=2)
    assert [r.seed for r in load_runs(tmp_path, skip=[tmp_path / "report"])[0]] == [0]
