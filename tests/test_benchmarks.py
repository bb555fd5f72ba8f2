"""The benchmarks still run against the current interfaces (one repeat, not timed)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_runner_runs_once():
    proc = subprocess.run([sys.executable, str(BENCHMARKS / "bench_runner.py"), "--repeats", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "bare protocol" in proc.stdout and "logging off" in proc.stdout


def test_bench_whole_runs_runs_once():
    proc = subprocess.run([sys.executable, str(BENCHMARKS / "bench_whole_runs.py"),
                           "--repeats", "1", "--experiences", "2000"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "plain Python loop" in proc.stdout and "approx=moving" in proc.stdout
    assert "environment alone" in proc.stdout


def test_bench_log_runs_once():
    proc = subprocess.run([sys.executable, str(BENCHMARKS / "bench_log.py"), "--repeats", "1",
                           "--rows", "3000"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "mcap's add_message" in proc.stdout and "the same" in proc.stdout
