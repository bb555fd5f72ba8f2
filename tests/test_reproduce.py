"""``mpq reproduce --quick``: every experiment file runs as a sweep and the report follows."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from mpq_commands import mpq

from mpq_cli.report.main import NoRunsError, ReportError, ReportResult
from mpq_cli.reproduce import ExperimentFileError, experiments

FOUND = experiments()
EXPERIMENTS = [name for name, e in FOUND.items() if e.include]
LONGEST_FIRST = sorted(EXPERIMENTS, key=lambda n: (-FOUND[n].cost, n))

MPQ = [sys.executable, "-m", "mpq_cli.cli"]


def test_quick_reproduce_runs_every_experiment_and_reports(tmp_path, capsys):
    out = tmp_path / "repro"
    proc = _reproduce(capsys, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    # two lanes share the two jobs: the longest two sweeps start together, and each
    # experiment starts once and ends once
    lines = proc.stdout.splitlines()
    assert lines[:2] == [f"mpq reproduce: {name} ..." for name in LONGEST_FIRST[:2]], lines
    assert sorted(line.split()[2] for line in lines[:-3] if line.endswith(" ...")) == sorted(
        EXPERIMENTS)
    assert len([line for line in lines[:-3] if " done in " in line]) == len(EXPERIMENTS)
    # then the report, announced (its bar is off: stderr is not a terminal), and the total
    assert lines[-3] == "mpq reproduce: report ..."
    assert re.fullmatch(r"mpq reproduce: report done in \d+ s", lines[-2]), lines[-2]
    assert lines[-1].endswith(f"report: {out / 'report' / 'REPORT.md'}"), lines[-1]
    assert "mpq report" not in proc.stderr
    for name in EXPERIMENTS:
        summaries = list((out / name).rglob("summary.json"))
        assert summaries, name
        for p in summaries:
            s = json.loads(p.read_text())
            assert s["status"] == "complete" and s["experiment"] == name
    report = out / "report"
    text = (report / "REPORT.md").read_text()
    assert "0 left out of the numbers" in text
    for table in ("table4_1", "table4_2", "table4_2_claims", "sensitivity", "pendulum", "worm",
                  "capacity_seller", "capacity_pendulum"):
        for ext in ("md", "tex", "csv"):
            assert (report / "tables" / f"{table}.{ext}").is_file()
    # quick mode covers every protocol axis
    t41 = pd.read_csv(report / "tables" / "table4_1.csv")
    assert {"uniform", "price_sweep", "online"} <= set(t41["protocol"])
    # tile coding, which the thesis did not run, is a method of Table 4.1, pendulum and worm
    assert set(t41.loc[t41["n_runs"] > 0, "method"]) >= {"table", "batch", "moving", "tiles"}
    for table in ("pendulum", "worm"):
        ran = pd.read_csv(report / "tables" / f"{table}.csv")
        assert {"moving", "tiles"} <= set(ran.loc[ran["n_runs"] > 0, "approx"]), table
    t42 = pd.read_csv(report / "tables" / "table4_2.csv")
    ran = t42[t42["n_runs"] > 0]
    assert {"uniform", "grid", "grid_shifted"} <= set(ran["protocol"])
    pngs = list((report / "figures").glob("*.png"))
    assert len(pngs) >= 9
    assert (report / "figures" / "capacity_seller.png").is_file()
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert all(p.with_suffix(".svg").is_file() for p in pngs)


def test_bad_arguments_are_one_line(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    for args, expected in ((["--out", str(tmp_path / "full")], "never overwritten"),
                           (["--jobs", "0"], "--jobs")):
        proc = mpq("reproduce", "--quick", *args, cwd=tmp_path, timeout=60)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert (tmp_path / "full" / "x").read_text() == "keep me"


def test_an_out_that_cannot_be_made_is_one_line_before_any_sweep(tmp_path, monkeypatch,
                                                                capsys):
    # a read-only folder (what it does for a user who is not root: mkdir is refused), a
    # file, and a folder under a file: one line naming --out, exit 2, no sweep started
    import tempfile

    from mpq_cli import reproduce as R

    def no_sweep(*args, **kwargs):
        raise AssertionError("a sweep started")

    monkeypatch.setattr(R, "start_command", no_sweep)
    (tmp_path / "a_file").write_text("keep me")
    for out, expected in ((tmp_path / "a_file", "is not a folder"),
                          (tmp_path / "a_file" / "sub", "is not a folder")):
        assert R.reproduce_main(["--quick", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(
            f"mpq reproduce: error: --out: cannot make {out}: ") and expected in err[0], err
    assert (tmp_path / "a_file").read_text() == "keep me"

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    assert R.reproduce_main(["--quick", "--out", str(tmp_path / "ro" / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mpq reproduce: error: --out: cannot make {tmp_path / 'ro' / 'sub'}: "
                   f"Permission denied (in {tmp_path})"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root may write into a read-only folder")
def test_a_read_only_out_is_one_line(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = mpq("reproduce", "--quick", "--out", str(ro / "sub"), cwd=tmp_path,
                   timeout=60)
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"mpq reproduce: error: --out: cannot make {ro / 'sub'}")
    assert proc.stdout == "" and list(ro.iterdir()) == []


def test_a_report_that_fails_after_the_sweeps_is_one_line_and_exit_1(tmp_path, monkeypatch,
                                                                     capsys):
    from mpq_cli import reproduce as R

    class Done:
        returncode = 0

        def poll(self):
            return 0

    monkeypatch.setattr(R, "start_command", lambda module, cmd, env, stderr: Done())
    for k, (exc, expected) in enumerate((
            (ReportError("x: cannot write the tables (OSError: disk full)"),
             "mpq reproduce: error: report: x: cannot write the tables (OSError: disk full)"),
            (NoRunsError("no runs under x; nothing written"),
             "mpq reproduce: no runs under x; nothing written"))):
        def fail(runs, out, exc=exc):
            raise exc

        monkeypatch.setattr("mpq_cli.report.main.build_report", fail)
        assert R.reproduce_main(["--out", str(tmp_path / str(k)), "--only", "worm"]) == 1
        captured = capsys.readouterr()
        assert captured.err.strip().splitlines() == [expected]
        assert captured.out.splitlines()[-1] == "mpq reproduce: report ..."
    # the figures failed: the report is written (REPORT.md says why), and the exit is 1 as
    # mpq report's
    monkeypatch.setattr("mpq_cli.report.main.build_report", lambda runs, out: ReportResult(
        out / "REPORT.md", [], [], [], [], [], figure_error="RuntimeError: no backend"))
    assert R.reproduce_main(["--out", str(tmp_path / "figs"), "--only", "worm"]) == 1
    assert capsys.readouterr().err.strip().splitlines() == [
        "mpq reproduce: the figures failed (RuntimeError: no backend); the tables are written"]


def test_each_experiment_file_says_what_reproduce_does_with_it(tmp_path):
    from mpq_cli.app import CONF_DIR

    files = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
    assert sorted(FOUND) == files  # every file, each read from its reproduce: section
    assert "mountain_car" in FOUND and not FOUND["mountain_car"].include  # not the thesis's
    assert {"table4_1", "table4_2", "pendulum", "worm", "seller_10cent"} <= set(EXPERIMENTS)
    for name in FOUND:
        assert FOUND[name].cost > 0 and FOUND[name].quick, name
    # a bad section is one line naming its file
    (tmp_path / "bad.yaml").write_text("reproduce:\n  cost: soon\n")
    with pytest.raises(ExperimentFileError, match=r"^bad.yaml: reproduce: cost: must be a "
                                                  r"number, got 'soon'"):
        experiments(tmp_path)


def test_an_experiment_file_section_is_not_a_setting_of_mpq_run():
    proc = mpq("run", "reproduce.include=false")
    assert proc.returncode == 2
    assert proc.stderr.startswith("mpq run: error: reproduce.include: read by mpq reproduce "
                                  "from the experiment file, not a setting of mpq run")


@pytest.fixture
def sweeps_started(monkeypatch):
    """``mpq reproduce`` with each sweep's process a stand-in that ends at once and the
    report a stub: the commands and the environments it starts the sweeps with."""
    from mpq_cli import reproduce as R

    started: list[list[str]] = []
    envs: list[dict[str, str]] = []

    class Done:
        returncode = 0

        def poll(self):
            return 0

    def start(module, cmd, env, stderr):
        started.append(cmd)
        envs.append(env)
        return Done()

    monkeypatch.setattr(R, "start_command", start)
    monkeypatch.setattr("mpq_cli.report.main.build_report",
                        lambda runs, out: ReportResult(out / "REPORT.md", [], [], [], [], []))
    return started, envs


def test_each_finished_sweep_starts_what_the_report_needs_of_no_table(
        monkeypatch, tmp_path, sweeps_started):
    # as each sweep finishes, its runs start what the report needs of no table (the
    # capacity oracle), beside the sweeps still running
    from mpq_cli import reproduce as R

    calls = []
    monkeypatch.setattr(R, "_start_beside", calls.append)
    only = ["worm", "pendulum", "capacity", "table4_1"]
    assert R.reproduce_main(["--out", str(tmp_path / "a"), "--jobs", "3", "--only",
                             *only]) == 0
    assert sorted(calls) == sorted(tmp_path / "a" / name for name in only)


def test_lanes_split_the_jobs(monkeypatch, tmp_path, sweeps_started):
    # the sweeps' commands: with more cores than experiments, each lane gets a share of the
    # cores as joblib workers; with fewer, one each, and no more lanes than --jobs
    from mpq_cli import reproduce as R

    started, envs = sweeps_started
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's choice stays
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    for jobs, only, workers in (("8", ["worm", "pendulum"], "4"), ("1", ["worm"], "1"),
                                ("3", ["worm", "pendulum", "capacity", "table4_1"], "1")):
        started.clear()
        assert R.reproduce_main(["--out", str(tmp_path / jobs), "--jobs", jobs,
                                 "--only", *only]) == 0
        assert [c[c.index("run") + 2] for c in started] == [
            f"experiment={n}" for n in LONGEST_FIRST if n in only]
        assert {c[c.index("run") + 4] for c in started} == {f"hydra.launcher.n_jobs={workers}"}
        # one BLAS thread a job, as joblib's workers have
        assert {(e["OMP_NUM_THREADS"], e["OPENBLAS_NUM_THREADS"], e["MKL_NUM_THREADS"])
                for e in envs} == {("1", "1", "3")}


# ---------------------------------------------------------------- running again into --out
def _reproduce(capsys: pytest.CaptureFixture[str], *args: str,
               jobs: int = 2) -> subprocess.CompletedProcess[str]:
    """``mpq reproduce --quick --jobs JOBS ARGS`` in this process, its output captured: its
    sweeps start as forks of this process's fork server, as they would of its own (a
    command of its own would start a server again: 2.5 s of one core each time)."""
    from mpq_cli.reproduce import reproduce_main

    argv = ["--quick", "--jobs", str(jobs), *args]
    code = reproduce_main(argv)
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(["mpq", "reproduce", *argv], code, out, err)


def _tables(out) -> dict[str, pd.DataFrame]:
    """The report's table CSVs, wall-time columns aside (they differ from run to run)."""
    tables = {}
    for p in sorted((out / "report" / "tables").glob("*.csv")):
        df = pd.read_csv(p)
        tables[p.name] = df[[c for c in df.columns if "wall" not in c]]
    return tables


def _same_tables(a, b) -> None:
    ta, tb = _tables(a), _tables(b)
    assert sorted(ta) == sorted(tb)
    for name in ta:
        pd.testing.assert_frame_equal(ta[name], tb[name], obj=name)


def _job_dirs(sweep) -> list:
    return sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))


def test_a_second_reproduce_reuses_what_is_finished_and_runs_what_is_not(tmp_path, capsys):
    from mpq_cli import resume
    from mpq_cli.app import CONF_DIR

    out = tmp_path / "repro"
    # one job at a time: each sweep runs its jobs in its own process, with no workers to
    # start (1.5-2 s a sweep); what is reused is the same with any number of lanes
    first = _reproduce(capsys, "--out", str(out), "--only", "capacity_table", jobs=1)
    assert first.returncode == 0, first.stderr
    assert "mpq reproduce: 2 jobs: 2 ran, 0 reused from an earlier invocation" in first.stdout
    csv = (out / "report" / "tables" / "capacity_seller.csv").read_bytes()

    # unchanged: no sweep starts and the report stands, byte for byte
    again = _reproduce(capsys, "--out", str(out), "--only", "capacity_table", jobs=1)
    assert again.returncode == 0, again.stderr
    assert "mpq reproduce: capacity_table: all 2 jobs done already, reused" in again.stdout
    assert "mpq reproduce: report kept" in again.stdout
    assert "capacity_table ..." not in again.stdout
    assert (out / "report" / "tables" / "capacity_seller.csv").read_bytes() == csv

    # one run gone (a job killed before it ended): only that job runs
    first_run, second_run = _job_dirs(out / "capacity_table")
    (second_run / "summary.json").unlink()
    # and a run of a grid larger once: no job has it, so it goes once the sweep has ended
    old = out / "capacity_table" / "7_seed=7"
    shutil.copytree(first_run, old)
    partial = _reproduce(capsys, "--out", str(out), "--only", "capacity_table", jobs=1)
    assert partial.returncode == 0, partial.stderr
    assert ("mpq reproduce: 2 jobs: 1 ran, 1 reused from an earlier invocation; 1 runs no "
            "sweep has any more removed") in partial.stdout, partial.stdout
    assert not old.exists()
    assert "(1 of 2 jobs reused)" in partial.stdout
    assert json.loads((second_run / "summary.json").read_text())["status"] == "complete"
    text = (out / "report" / "REPORT.md").read_text()
    assert "1 were made by the latest invocation" in text and "1 came from an earlier" in text
    made = pd.read_csv(out / "report" / "provenance.csv")
    assert sorted(made["earlier"]) == [False, True]

    # other code (as a one-line change to a learner would give): every job runs again
    fp = resume.fingerprint(CONF_DIR)
    for d in (out / "capacity_table", first_run, second_run):
        for name in (resume.SWEEP_RECORD, resume.JOB_RECORD):
            path = d / name
            if path.exists():
                path.write_text(path.read_text().replace(fp, "0.0.0+old"))
    stale = _reproduce(capsys, "--out", str(out), "--only", "capacity_table", jobs=1)
    assert "mpq reproduce: 2 jobs: 2 ran, 0 reused" in stale.stdout, stale.stdout
    # each sweep its own record (the unchanged invocation started none)
    assert sorted(p.name for p in (out / "capacity_table").glob("jobs*.jsonl")) == [
        "jobs.1.jsonl", "jobs.2.jsonl", "jobs.jsonl"]

    fresh = _reproduce(capsys, "--out", str(out), "--only", "capacity_table", "--fresh",
                       jobs=1)
    assert "mpq reproduce: 2 jobs: 2 ran, 0 reused" in fresh.stdout, fresh.stdout
    assert (out / "report" / "tables" / "capacity_seller.csv").read_bytes() != b""

    # mpq run -m itself never writes into a sweep that holds runs
    proc = mpq("run", "-m", "experiment=capacity_table",
               f"hydra.sweep.dir={out / 'capacity_table'}")
    assert proc.returncode == 2 and "never overwritten" in proc.stderr, proc.stderr
    # a quick reproduce's folder takes no full one (nor the other way round)
    full = mpq("reproduce", "--out", str(out), "--only", "capacity_table", timeout=60)
    assert full.returncode == 2
    assert full.stderr.strip().splitlines() == [
        f"mpq reproduce: error: --out: {out} holds a quick reproduce; run quick into it "
        f"(with --quick), or choose another --out"]


def test_an_interrupted_reproduce_finishes_only_what_was_left(tmp_path, capsys):
    import signal
    import time

    out = tmp_path / "cut"
    proc = subprocess.Popen([*MPQ, "reproduce", "--quick", "--jobs", "2", "--out", str(out),
                             "--only", "capacity"], start_new_session=True, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    jobs = out / "capacity" / "jobs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if jobs.exists() and jobs.read_text().count('"end"') >= 2:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C reaches the whole group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "mpq reproduce: interrupted after" in err and "Traceback" not in err, err
    done = jobs.read_text().count('"status": "complete"')
    assert 2 <= done < 8  # halfway

    # the rest, and the whole for comparison, one job at a time (no workers to start)
    rest = _reproduce(capsys, "--out", str(out), "--only", "capacity", jobs=1)
    assert rest.returncode == 0, rest.stderr
    assert f"mpq reproduce: 8 jobs: {8 - done} ran, {done} reused" in rest.stdout, rest.stdout
    whole = tmp_path / "whole"
    assert _reproduce(capsys, "--out", str(whole), "--only", "capacity", jobs=1).returncode == 0
    _same_tables(out, whole)


def test_a_launcher_that_is_not_there_is_one_line_before_anything_runs(tmp_path, monkeypatch,
                                                                     capsys):
    from mpq_cli import reproduce as R

    out = tmp_path / "none"
    started: list = []
    monkeypatch.setattr(R, "start_command", lambda *a, **k: started.append(a))
    assert R.reproduce_main(["--quick", "--out", str(out), "--launcher", "nosuch"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "mpq reproduce: error: --launcher nosuch: no such Hydra launcher here (installed: "), err
    assert "pip install 'mpq[cluster]'" in err[0]

    def missing(target: str) -> type:
        raise ModuleNotFoundError(f"No module named '{target.rsplit('.', 2)[0]}'")

    monkeypatch.setattr("hydra.utils.get_class", missing)
    assert R.reproduce_main(["--quick", "--out", str(out), "--launcher", "joblib"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--launcher joblib: its plugin cannot be loaded" in err[0], err
    for arg, says in (("partition", "give it as KEY=VALUE"),
                      ("n_jobs=4", "give --jobs instead"),
                      ("nosuchkey=1", "hydra.launcher.nosuchkey: unknown key")):
        assert R.reproduce_main(["--quick", "--out", str(out), "--launcher-arg", arg]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], err
    assert not out.exists() and not started


def test_another_launcher_takes_each_sweep_with_its_settings(monkeypatch, tmp_path,
                                                             sweeps_started):
    from mpq_cli import reproduce as R

    started, envs = sweeps_started
    monkeypatch.setattr(R, "check_launcher", lambda *a: None)  # the plugin need not be here
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert R.reproduce_main(["--out", str(tmp_path / "s"), "--launcher", "mpq_slurm",
                             "--launcher-arg", "partition=long", "--launcher-arg",
                             "hydra.launcher.timeout_min=5", "--only", "worm",
                             "pendulum"]) == 0
    for cmd in started:
        tail = cmd[cmd.index("run") + 4:]
        assert tail[:3] == ["hydra/launcher=mpq_slurm", "hydra.launcher.partition=long",
                            "hydra.launcher.timeout_min=5"], cmd
        assert not any("n_jobs" in c for c in cmd)
    # one CPU a job, as the launcher gives it
    assert {e["OMP_NUM_THREADS"] for e in envs} == {"1"}
