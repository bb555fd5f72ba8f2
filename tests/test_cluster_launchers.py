"""The ``[cluster]`` extra with our example launcher configs (conf/hydra/launcher/).

Each test skips unless its Hydra plugin is installed (``pip install -e '.[cluster,test]'``), so
the normal CI environment, which has no extra, skips them all. Where the plugins are present:

- ``hydra/launcher=submitit_local`` runs a two-job sweep end to end (jobs as local subprocesses);
- ``hydra/launcher=mpq_slurm`` composes, and runs the same sweep through stand-in ``sbatch``,
  ``srun`` and ``sacct`` scripts, which check the sbatch file submitit writes from our config;
- ``hydra/launcher=mpq_ray`` composes, and runs the sweep on a local Ray instance.

The CLI is always started as ``sys.executable -m mpq_cli.cli``, never through ``mpq`` on PATH:
an ``mpq`` found there may belong to another environment, one without the plugins.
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
import yaml

MPQ = [sys.executable, "-m", "mpq_cli.cli"]
SWEEP = ["env=gridworld", "approx=table", "seed=0,1", "agent.experiences=50",
         "logger.progress=off"]
ONE_JOB = ["env=gridworld", "approx=table", "seed=0", "agent.experiences=50",
           "logger.progress=off"]
SLURM_TARGET = "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
RAY_TARGET = "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"


def _needs_submitit() -> None:
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher",
                        reason="the [cluster] extra (hydra-submitit-launcher) is not installed")


def _needs_ray() -> None:
    pytest.importorskip("hydra_plugins.hydra_ray_launcher",
                        reason="the [cluster] extra (hydra-ray-launcher) is not installed")


def _clean_env(**extra: str) -> dict[str, str]:
    # no outside scheduler or Ray cluster: RAY_ADDRESS would send the jobs to another cluster,
    # and SLURM_*/SUBMITIT_* from an enclosing job would confuse submitit's job environment
    env = {k: v for k, v in os.environ.items()
           if k != "RAY_ADDRESS" and not k.startswith(("SLURM_", "SUBMITIT_"))}
    env.update(extra)
    return env


def mpq(*args: str, cwd: Path, timeout: float = 180,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    # its own process group, so that a run which hangs is ended with all it started (Ray's
    # raylet and workers, submitit's job processes) rather than left behind
    with subprocess.Popen([*MPQ, "run", *args], cwd=cwd, env=env or _clean_env(),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
            pytest.fail(f"mpq run {' '.join(args)} took over {timeout} s\n{out}\n{err}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_dirs(root: Path) -> list[Path]:
    return sorted(p.parent for p in root.rglob("config.yaml") if p.parent.name != ".hydra")


def assert_two_complete_runs(tmp_path: Path, proc: subprocess.CompletedProcess[str]) -> None:
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sweeps = list((tmp_path / "results" / "sweeps").iterdir())
    assert len(sweeps) == 1, sweeps
    dirs = run_dirs(sweeps[0])
    assert len(dirs) == 2, (dirs, proc.stdout + proc.stderr)
    summaries = [json.loads((d / "summary.json").read_text()) for d in dirs]
    assert sorted(s["seed"] for s in summaries) == [0, 1]
    assert all(s["status"] == "complete" and s["experiences"] == 50 for s in summaries)
    assert all((d / "run.mcap").stat().st_size > 0 for d in dirs)


def launcher_cfg(tmp_path: Path, launcher: str) -> dict:
    # --cfg cannot be combined with -m in Hydra 1.3, so this composes one job of the sweep
    proc = mpq(f"hydra/launcher={launcher}", *ONE_JOB, "--cfg", "hydra", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    hydra_cfg = yaml.safe_load(proc.stdout)["hydra"]
    assert hydra_cfg["runtime"]["choices"]["hydra/launcher"] == launcher
    assert not (tmp_path / "results").exists()  # composed, nothing launched
    return hydra_cfg["launcher"]


# ------------------------------------------------------------------------------ submitit / SLURM
@pytest.mark.slow  # submitit's processes start one by one; .ci/run runs the slow tests on their own
def test_submitit_local_runs_a_two_job_sweep(tmp_path):
    _needs_submitit()
    proc = mpq("-m", "hydra/launcher=submitit_local", *SWEEP, cwd=tmp_path)
    assert_two_complete_runs(tmp_path, proc)
    assert "Submitit 'local' sweep output dir" in proc.stdout + proc.stderr
    # the jobs' own stderr goes to .submitit/: the launching process says their lines
    said = sorted(ln.split(" ", 3)[2] for ln in proc.stderr.splitlines()
                  if ln.startswith("mpq run: [") and " complete: gridworld x table" in ln)
    assert said == ["[1/2]", "[2/2]"], proc.stderr


def test_mpq_slurm_composes_to_the_submitit_slurm_launcher(tmp_path):
    _needs_submitit()
    launcher = launcher_cfg(tmp_path, "mpq_slurm")
    assert launcher["_target_"] == SLURM_TARGET
    assert launcher["partition"] is None
    assert (launcher["timeout_min"], launcher["cpus_per_task"], launcher["mem_gb"]) == (60, 1, 4)
    assert launcher["array_parallelism"] == 64
    assert launcher["submitit_folder"] == "${hydra.sweep.dir}/.submitit/%j"


# Stand-ins for the three SLURM commands submitit calls. sbatch answers with a job id at once and
# runs the array's tasks in the background, one after the other (submitit moves each task's
# pickle into place only after sbatch has answered); sacct reports each task's state from the
# files sbatch keeps; srun drops its options and runs the task with the logs submitit asked for.
FAKE_SBATCH = r"""#!/bin/bash
set -eu
script="$1"
jid=4242
cp "$script" "$FAKE_SLURM_DIR/sbatch_$jid.sh"
last=$(sed -n 's/^#SBATCH --array=0-\([0-9]*\)%.*/\1/p' "$script")
last=${last:-0}
for i in $(seq 0 "$last"); do echo PENDING > "$FAKE_SLURM_DIR/state_${jid}_$i"; done
(
  sleep 0.5
  for i in $(seq 0 "$last"); do
    echo RUNNING > "$FAKE_SLURM_DIR/state_${jid}_$i"
    env SLURM_NTASKS=1 SLURM_JOB_NUM_NODES=1 SLURM_NODEID=0 SLURM_PROCID=0 SLURM_LOCALID=0 \
      SLURM_JOB_NODELIST=localhost SLURM_JOB_ID=$((jid + 1 + i)) SLURM_ARRAY_JOB_ID=$jid \
      SLURM_ARRAY_TASK_ID=$i bash "$script" && s=COMPLETED || s=FAILED
    echo $s > "$FAKE_SLURM_DIR/state_${jid}_$i"
  done
) </dev/null >/dev/null 2>&1 &
echo "Submitted batch job $jid"
"""
FAKE_SACCT = r"""#!/bin/bash
echo "JobID|State|NodeList"
for f in "$FAKE_SLURM_DIR"/state_*; do
  [ -e "$f" ] || continue
  n=$(basename "$f")
  echo "${n#state_}|$(cat "$f")|localhost"
done
"""
FAKE_SRUN = r"""#!/bin/bash
out=/dev/null; err=/dev/null
while [ $# -gt 0 ]; do
  case "$1" in
    --output) out="$2"; shift 2;;
    --error) err="$2"; shift 2;;
    --*) shift;;
    *) break;;
  esac
done
sub() {
  local s="$1"
  s="${s//%A/${SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}}"; s="${s//%a/${SLURM_ARRAY_TASK_ID:-0}}"
  s="${s//%j/$SLURM_JOB_ID}"; s="${s//%t/0}"
  echo "$s"
}
exec "$@" >>"$(sub "$out")" 2>>"$(sub "$err")"
"""


def stand_in_slurm(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """An environment whose PATH finds the stand-in sbatch, sacct and srun first, and the
    folder where they keep their state (each sbatch file, each task's state); the test is
    skipped without submitit or bash."""
    _needs_submitit()
    if shutil.which("bash") is None:
        pytest.skip("the stand-in SLURM commands are bash scripts")
    bin_dir, state = tmp_path / "fake-slurm-bin", tmp_path / "fake-slurm-state"
    bin_dir.mkdir()
    state.mkdir()
    for name, text in (("sbatch", FAKE_SBATCH), ("sacct", FAKE_SACCT), ("srun", FAKE_SRUN)):
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    env = _clean_env(FAKE_SLURM_DIR=str(state))
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return env, state


@pytest.mark.slow  # each job a submitit process of its own; .ci/run runs the slow tests
def test_mpq_slurm_sweep_through_stand_in_slurm_commands(tmp_path):
    env, state = stand_in_slurm(tmp_path)
    proc = mpq("-m", "hydra/launcher=mpq_slurm", *SWEEP, cwd=tmp_path, env=env)
    assert_two_complete_runs(tmp_path, proc)
    assert "Submitit 'slurm' sweep output dir" in proc.stdout + proc.stderr
    # one sbatch call for the whole sweep: a job array sized by our config
    sbatch = (state / "sbatch_4242.sh").read_text()
    flags = {ln for ln in sbatch.splitlines() if ln.startswith("#SBATCH ")}
    for flag in ("--array=0-1%2", "--cpus-per-task=1", "--mem=4GB", "--time=60", "--nodes=1",
                 "--ntasks-per-node=1", "--job-name=mpq"):
        assert f"#SBATCH {flag}" in flags, sbatch
    assert not any(f.startswith("#SBATCH --partition") for f in flags)  # partition: null
    assert "srun " in sbatch and "submitit.core._submit" in sbatch
    # submitit returns once a task's result is written; the stand-in sbatch marks the task
    # COMPLETED only after its script has exited, a moment later
    deadline = time.monotonic() + 30
    while True:
        states = sorted(p.read_text().strip() for p in state.glob("state_*"))
        if "RUNNING" not in states or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert states == ["COMPLETED"] * 2


# ------------------------------------------------------------------------------------------ Ray
def test_mpq_ray_composes_to_the_ray_launcher(tmp_path):
    _needs_ray()
    launcher = launcher_cfg(tmp_path, "mpq_ray")
    assert launcher["_target_"] == RAY_TARGET
    assert launcher["ray"]["init"]["address"] is None
    assert launcher["ray"]["remote"]["num_cpus"] == 1


@pytest.mark.slow  # Ray's start alone is most of it; .ci/run runs the slow tests on their own
def test_mpq_ray_runs_a_two_job_sweep_on_a_local_ray(tmp_path):
    _needs_ray()
    # address: null starts a local Ray for the sweep, shut down when mpq exits; its dashboard
    # is not needed here and takes a few seconds to start
    proc = mpq("-m", "hydra/launcher=mpq_ray", *SWEEP,
               "++hydra.launcher.ray.init.include_dashboard=false", cwd=tmp_path, timeout=300)
    assert_two_complete_runs(tmp_path, proc)
    out = proc.stdout + proc.stderr
    assert "Ray Launcher is launching 2 jobs" in out
    assert "'address': None" in out  # a local instance, not somebody's cluster
