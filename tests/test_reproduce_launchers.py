"""``mpq reproduce --quick`` through the cluster launchers, against joblib's.

Each is a whole quick reproduce (a minute or two), so these tests carry the ``launchers``
marker: the default suite skips them and ``.ci/run`` runs them on their own (``pytest -m
launchers``), with the ``[cluster]`` extra installed.

- ``--launcher submitit_local``: every job a local submitit process;
- ``--launcher mpq_ray``: every job on a local Ray cluster this test starts (``ray start
  --head``) and stops, joined with ``--launcher-arg ray.init.address=...``;
- ``--launcher mpq_slurm``: checked up to the job script it submits, through the stand-in
  SLURM commands of ``test_cluster_launchers.py``, which run the jobs here.

Every ``summary.json`` (times aside) and every table is the same as joblib's.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from test_cluster_launchers import _clean_env, _needs_ray, _needs_submitit, stand_in_slurm

pytestmark = pytest.mark.launchers

MPQ = [sys.executable, "-m", "mpq_cli.cli"]
TIMES = ("wall", "started", "finished", "_time", "seconds")
"""What a key names when its value is a time of this run (they differ from run to run)."""


def untimed(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: untimed(v) for k, v in obj.items() if not any(t in k for t in TIMES)}
    if isinstance(obj, list):
        return [untimed(v) for v in obj]
    return obj


def reproduce(out: Path, *args: str, env: dict[str, str] | None = None,
              timeout: float = 900) -> subprocess.CompletedProcess[str]:
    with subprocess.Popen([*MPQ, "reproduce", "--quick", "--out", str(out), *args],
                          env=env or _clean_env(), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, start_new_session=True) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            stdout, stderr = proc.communicate()
            pytest.fail(f"mpq reproduce {' '.join(args)} took over {timeout} s\n{stderr}")
    assert proc.returncode == 0, stdout + stderr
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def summaries(out: Path) -> dict[str, object]:
    found = {}
    for p in sorted(out.glob("*/*/summary.json")):
        found[str(p.parent.relative_to(out))] = untimed(json.loads(p.read_text()))
    return found


def tables(out: Path) -> dict[str, pd.DataFrame]:
    found = {}
    for p in sorted((out / "report" / "tables").glob("*.csv")):
        df = pd.read_csv(p)
        found[p.name] = df[[c for c in df.columns if "wall" not in c]]
    return found


def assert_same(a: Path, b: Path) -> None:
    sa, sb = summaries(a), summaries(b)
    assert sorted(sa) == sorted(sb) and len(sa) > 0
    for key in sa:
        assert sa[key] == sb[key], key
    ta, tb = tables(a), tables(b)
    assert sorted(ta) == sorted(tb) and len(ta) > 0
    for name in ta:
        pd.testing.assert_frame_equal(ta[name], tb[name], obj=name)


@pytest.fixture(scope="module")
def with_joblib(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("joblib") / "repro"
    reproduce(out, "--jobs", "2")
    return out


def test_submitit_local_reproduces_joblibs_tables(tmp_path, with_joblib):
    _needs_submitit()
    out = tmp_path / "repro"
    proc = reproduce(out, "--launcher", "submitit_local", "--jobs", "2")
    assert "mpq reproduce: 54 jobs: 54 ran, 0 reused" in proc.stdout, proc.stdout
    assert list(out.glob("*/.submitit"))  # the jobs went through submitit
    assert_same(with_joblib, out)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mpq_ray_on_a_local_cluster_reproduces_joblibs_tables(tmp_path, with_joblib):
    _needs_ray()
    ray = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    if ray is None:
        pytest.skip("no ray command")
    port = _free_port()
    env = _clean_env()
    started = subprocess.run([ray, "start", "--head", f"--port={port}", "--num-cpus=2",
                              "--include-dashboard=false", "--disable-usage-stats"],
                             capture_output=True, text=True, env=env, timeout=180)
    assert started.returncode == 0, started.stderr
    try:
        out = tmp_path / "repro"
        proc = reproduce(out, "--launcher", "mpq_ray", "--jobs", "2",
                         "--launcher-arg", f"ray.init.address=127.0.0.1:{port}", env=env)
        assert "mpq reproduce: 54 jobs: 54 ran, 0 reused" in proc.stdout, proc.stdout
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, env=env, timeout=120)
    assert_same(with_joblib, out)


def test_mpq_slurm_submits_each_sweep_as_a_job_array(tmp_path, with_joblib):
    env, state = stand_in_slurm(tmp_path)
    out = tmp_path / "repro"
    reproduce(out, "--launcher", "mpq_slurm", "--launcher-arg", "partition=long",
              "--launcher-arg", "timeout_min=7", "--only", "capacity_table", env=env)
    sbatch = (state / "sbatch_4242.sh").read_text()
    flags = {ln for ln in sbatch.splitlines() if ln.startswith("#SBATCH ")}
    for flag in ("--array=0-1%2", "--partition=long", "--time=7", "--cpus-per-task=1"):
        assert f"#SBATCH {flag}" in flags, sbatch
    made = summaries(out)
    assert len(made) == 2 and all(s["status"] == "complete" for s in made.values())
    assert made == {k: v for k, v in summaries(with_joblib).items()
                    if k.startswith("capacity_table/")}
