"""One writer per directory: a command claims its run, sweep, report or reproduce folder
before it writes anything, and a second command into the same folder, started while the
first runs, is refused with one line and touches no file of the first.

Each test starts the first command as a real process, waits for its claim, and stops it
(SIGSTOP) so that the second one certainly meets it running; then it lets the first go on.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mpq_commands import mpq

from mpq_cli.runlock import CLAIM

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP")

MPQ = [shutil.which("mpq")] if shutil.which("mpq") else [sys.executable, "-m", "mpq_cli.cli"]
SHORT = ["logger=off", "logger.progress=off"]


def _start(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([*MPQ, *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _claimed(first: subprocess.Popen[str], claim: Path) -> None:
    """Wait until ``first`` holds ``claim`` and has written who it is (the file exists a
    moment before its text: CI once stopped the first command in between), then stop it."""
    deadline = time.monotonic() + 120
    while not (claim.exists() and claim.stat().st_size > 0):
        assert first.poll() is None, first.communicate()
        assert time.monotonic() < deadline, "the first command never claimed its folder"
        time.sleep(0.01)
    os.killpg(first.pid, signal.SIGSTOP)


def _go_on(first: subprocess.Popen[str]) -> tuple[int, str]:
    os.killpg(first.pid, signal.SIGCONT)
    out, err = first.communicate(timeout=300)
    return first.returncode, err


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != CLAIM}


def _refused(args: list[str], cwd: Path, what: str) -> str:
    second = mpq(*args, cwd=cwd)
    lines = [ln for ln in second.stderr.splitlines() if ln.strip()]
    assert second.returncode == 2, second.stderr
    assert len(lines) == 1 and "Traceback" not in second.stderr, second.stderr
    assert "another command is writing it" in lines[0] and what in lines[0], lines[0]
    return lines[0]


def test_a_second_run_into_a_running_runs_folder_is_refused(tmp_path):
    d = tmp_path / "D"
    first = _start(["run", "env=seller", "approx=table", "seed=1", "agent.experiences=300",
                    f"hydra.run.dir={d}", *SHORT], tmp_path)
    try:
        _claimed(first, d / CLAIM)
        before = _files(d)
        line = _refused(["run", "env=gridworld", "approx=tiles", "seed=5",
                         f"hydra.run.dir={d}", *SHORT], tmp_path, "(mpq run, pid")
        assert line.startswith(f"mpq run: error: hydra.run.dir: {d}: ")
        assert _files(d) == before  # nothing of the second command's
    finally:
        code, err = _go_on(first)
    assert code == 0, err
    summary = json.loads((d / "summary.json").read_text())
    assert (summary["env"], summary["seed"], summary["status"]) == ("seller", 1, "complete")
    assert "env=seller" in (d / ".hydra" / "overrides.yaml").read_text()
    assert not (d / CLAIM).exists()  # let go when the command ended


def test_a_second_sweep_into_a_running_sweeps_folder_is_refused(tmp_path):
    s = tmp_path / "S"
    sweep = ["run", "-m", "env=seller", "approx=table", "seed=0,1", "agent.experiences=300",
             "hydra/launcher=basic", *SHORT]
    first = _start([*sweep, f"hydra.sweep.dir={s}"], tmp_path)
    try:
        _claimed(first, s / CLAIM)
        before = _files(s)
        _refused([*sweep, "seed=2,3", f"hydra.sweep.dir={s}"], tmp_path, "(mpq run -m, pid")
        assert _files(s) == before
    finally:
        code, err = _go_on(first)
    assert code == 0, err
    jobs = [json.loads(ln) for ln in (s / "jobs.jsonl").read_text().splitlines()]
    assert sorted(j.get("num") for j in jobs if "num" in j) == [0, 1]  # the first's alone
    assert "seed=0,1" in (s / "multirun.yaml").read_text()


def test_a_second_report_into_one_being_written_is_refused(tmp_path):
    runs = tmp_path / "runs"
    done = mpq("run", "-m", "env=seller", "approx=table", "seed=0,1", "agent.experiences=200",
               f"hydra.sweep.dir={runs}", "hydra/launcher=basic", *SHORT, cwd=tmp_path,
               timeout=300)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "OUT"
    first = _start(["report", str(runs), "--out", str(out)], tmp_path)
    try:
        _claimed(first, tmp_path / f".{out.name}.claim")
        before = _files(tmp_path)
        line = _refused(["report", str(runs), "--out", str(out)], tmp_path, "(mpq report, pid")
        assert line.startswith(f"mpq report: error: --out: {out}: ")
        assert _files(tmp_path) == before
    finally:
        code, err = _go_on(first)
    assert code == 0, err
    assert (out / "REPORT.md").is_file()


def test_a_second_reproduce_into_one_running_is_refused(tmp_path):
    out = tmp_path / "R"
    cmd = ["reproduce", "--quick", "--only", "table4_1", "--out", str(out)]
    first = _start(cmd, tmp_path)
    try:
        _claimed(first, out / CLAIM)
        before = _files(out)
        _refused(cmd, tmp_path, "(mpq reproduce, pid")
        assert _files(out) == before
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # its own result is not what is tested here
        os.killpg(first.pid, signal.SIGCONT)
        first.communicate(timeout=60)
