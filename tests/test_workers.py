"""``mpq_cli.workers``: a sweep's joblib workers forked from a server that has imported and
loaded what jobs use, with the thread caps loky gives its own workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import joblib
import pytest

import mpq_cli.workers as W
from mpq_cli.workers import THREAD_VARS, loky_processes, spare_core, thread_caps

JOBLIB = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"


def test_the_thread_caps_are_the_ones_joblibs_workers_set():
    # our own list (no private import); joblib's is the reference it follows
    from joblib._parallel_backends import ParallelBackendBase

    assert list(THREAD_VARS) == list(ParallelBackendBase.MAX_NUM_THREADS_VARS)


@pytest.mark.parametrize(("launcher", "expected"), [
    ({"_target_": JOBLIB, "n_jobs": 2, "backend": None}, 2),
    ({"_target_": JOBLIB, "n_jobs": 3, "backend": "loky", "prefer": "processes"}, 3),
    ({"_target_": JOBLIB, "n_jobs": -1, "backend": None}, joblib.cpu_count()),
    ({"_target_": JOBLIB, "n_jobs": 1, "backend": None}, None),  # joblib runs them in-process
    ({"_target_": JOBLIB, "n_jobs": 2, "backend": "multiprocessing"}, None),
    ({"_target_": JOBLIB, "n_jobs": 2, "backend": None, "prefer": "threads"}, None),
    ({"_target_": JOBLIB, "n_jobs": 2, "backend": None, "require": "sharedmem"}, None),
    ({"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher"},
     None),
    ({}, None),
])
def test_only_loky_worker_processes_are_counted(launcher, expected):
    if expected is not None and expected < 2:
        pytest.skip("one core: joblib runs -1 jobs in-process")
    assert loky_processes(launcher) == expected


def test_thread_caps_are_the_cores_shared_unless_set():
    share = str(max(joblib.cpu_count() // 2, 1))
    assert thread_caps(2, {}) == dict.fromkeys(THREAD_VARS, share)
    caps = thread_caps(2, {"OMP_NUM_THREADS": "7"})
    assert caps["OMP_NUM_THREADS"] == "7" and caps["MKL_NUM_THREADS"] == share
    assert thread_caps(10**6, {})["OPENBLAS_NUM_THREADS"] == "1"


@pytest.mark.parametrize(("cores", "environ", "expected"), [
    (2, {}, True),  # a run alone: the other core is the helper's
    (1, {}, False),
    (8, {"OMP_NUM_THREADS": "1"}, False),  # one job of as many as there are cores
    (8, {"OMP_NUM_THREADS": "2"}, True),  # 4 jobs on 8 cores
    (1, {"OMP_NUM_THREADS": "4"}, False),  # a cap above the cores it may run on
    (4, {"OMP_NUM_THREADS": ""}, True),  # set but empty: no cap
    (4, {"OMP_NUM_THREADS": "many"}, True),  # no number: no cap anyone reads
])
def test_a_core_is_spare_where_the_runs_share_leaves_one(monkeypatch, cores, environ, expected):
    monkeypatch.setattr(W, "usable_cores", lambda: cores)
    assert spare_core(environ) is expected


def test_the_usable_cores_are_the_affinity():
    if hasattr(os, "sched_getaffinity"):
        assert W.usable_cores() == len(os.sched_getaffinity(0))
    else:
        assert W.usable_cores() == (os.cpu_count() or 1)


PROBE = r"""
import gc, json, os, sys
from joblib import Parallel, delayed
from joblib.externals.loky.backend import context
from mpq_cli.workers import forked_workers

def probe():
    from hydra.core.plugins import Plugins

    batch = sys.modules.get("mpq_cli.approx.batch_tree")
    scan = Plugins.__dict__["_scan_all_plugins"].__func__
    return {"preloaded": "mpq_cli._preload" in sys.modules,
            "kernels": batch is not None and bool(batch._fit_kernel.overloads),
            "frozen": gc.get_freeze_count() > 10_000,
            "plugins": getattr(scan, "mpq_kept", False),
            "caps": [os.environ.get(v) for v in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS")]}

with forked_workers(2):
    inside = Parallel(n_jobs=2)(delayed(probe)() for _ in range(4))
after = context.get_start_method()
print(json.dumps({"inside": inside, "after": after,
                  "caps_here": os.environ.get("OMP_NUM_THREADS")}))
"""


def test_workers_start_from_the_preloaded_server_with_the_caps():
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    share = str(max(joblib.cpu_count() // 2, 1))
    # each worker scans Hydra's plugins once, not once a job (hydra_hooks.scan_plugins_once)
    assert got["inside"] == [{"preloaded": True, "kernels": True, "frozen": True,
                              "plugins": True, "caps": [share, share]}] * 4
    assert got["after"] is None  # loky's own start method again
    assert got["caps_here"] is None  # the caps went to the server, not to this process


def test_none_leaves_the_workers_as_loky_starts_them():
    proc = subprocess.run([sys.executable, "-c", PROBE.replace(
        "forked_workers(2)", "forked_workers(None)")], capture_output=True, text=True,
        timeout=300)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not any(w["preloaded"] or w["kernels"] or w["frozen"] or w["plugins"]
                   for w in got["inside"])



def test_a_command_forked_from_the_server_runs_as_mpq_would(tmp_path):
    from mpq_cli.workers import start_command

    err = tmp_path / "err.txt"
    sweep = tmp_path / "sweep"
    # two loky workers that stay idle after the last job: the command still ends at once
    cmd = start_command("mpq_cli.cli", [
        "run", "-m", "env=gridworld", "agent.experiences=100", "seed=0,1", "logger=off",
        "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"], dict(os.environ), str(err))
    assert cmd.wait(timeout=120) == 0, err.read_text()
    assert cmd.poll() == cmd.returncode == 0
    assert "mpq run: 2 jobs: 2 completed, 0 interrupted, 0 failed" in err.read_text()
    assert len(list(sweep.glob("*/summary.json"))) == 2

    bad = start_command("mpq_cli.cli", ["run", "nosuch=1"], dict(os.environ), str(err))
    assert bad.wait(timeout=120) == 2
    assert err.read_text().strip().splitlines()[-1].startswith("mpq run: error: ")


@pytest.mark.parametrize("forkserver", [True, False])
def test_a_commands_output_and_folder_are_the_ones_given(tmp_path, monkeypatch, forkserver):
    from mpq_cli import workers

    monkeypatch.setattr(workers, "FORKSERVER", forkserver and workers.FORKSERVER)
    (tmp_path / "here").mkdir()
    out, err = tmp_path / "out.txt", tmp_path / "err.txt"
    cmd = workers.start_command("mpq_cli.cli", [
        "run", "env=gridworld", "agent.experiences=10", "logger=off", "hydra.run.dir=r",
        "--cfg", "job"], dict(os.environ), str(err), str(out), cwd=str(tmp_path / "here"))
    assert cmd.wait(timeout=120) == 0, err.read_text()
    assert "experiences: 10" in out.read_text()  # --cfg job prints the config to stdout
    slow = workers.start_command("mpq_cli.cli", ["run", "env=gridworld", "logger=off",
                                                 "agent.experiences=10", "hydra.run.dir=r"],
                                 dict(os.environ), str(err), cwd=str(tmp_path / "here"))
    assert slow.wait(timeout=120) == 0, err.read_text()
    assert (tmp_path / "here" / "r" / "summary.json").is_file()  # run in the folder given
    if forkserver:  # a command that does not end in time is ended
        hung = workers.start_command("mpq_cli.cli", ["run", "env=worm", "logger=off",
                                                     f"hydra.run.dir={tmp_path / 'w'}"],
                                     dict(os.environ), str(err))
        assert hung.wait(timeout=0.5) is None
        hung.kill()
        assert hung.wait(timeout=30) == -9


def test_without_a_fork_server_a_command_is_a_process_of_its_own(tmp_path, monkeypatch):
    from mpq_cli import workers

    monkeypatch.setattr(workers, "FORKSERVER", False)
    assert workers.loky_processes({"_target_": JOBLIB, "n_jobs": 2}) is None
    err = tmp_path / "err.txt"
    bad = workers.start_command("mpq_cli.cli", ["run", "nosuch=1"], dict(os.environ), str(err))
    assert bad.wait(timeout=120) == 2
    assert err.read_text().strip().splitlines()[-1].startswith("mpq run: error: ")


TERM_SCRIPT = r"""
import json, os, signal, sys
from mpq_cli.workers import start_command

signal.signal(signal.SIGTERM, lambda *a: None)  # as mpq reproduce, this process goes on
sweep, err = sys.argv[1], sys.argv[2]
cmd = start_command("mpq_cli.cli", ["run", "-m", "env=seller", "approx=table", "seed=0,1",
                                    "agent.experiences=50000000", "logger=off",
                                    "hydra.launcher.n_jobs=1", f"hydra.sweep.dir={sweep}"],
                    dict(os.environ), err)
print("started", flush=True)
print(json.dumps({"code": cmd.wait(timeout=120)}), flush=True)
"""


def test_sigterm_to_the_group_stops_a_forked_command_which_tells_its_end(tmp_path):
    import signal
    import time

    sweep, err = tmp_path / "sweep", tmp_path / "err.txt"
    proc = subprocess.Popen([sys.executable, "-c", TERM_SCRIPT, str(sweep), str(err)],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(sweep.glob("*/summary.json")):
        time.sleep(0.05)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGTERM)  # the command, and the server it was forked from
    out, _ = proc.communicate(timeout=120)
    got = json.loads(out.strip().splitlines()[-1])
    # the command's own end (an interrupted sweep), not the fork server's death (255)
    assert got["code"] == 130, err.read_text()
    summaries = [json.loads(p.read_text()) for p in sweep.glob("*/summary.json")]
    assert [s["status"] for s in summaries] == ["interrupted"], summaries


def test_the_start_up_is_frozen_once_and_its_garbage_collected_first():
    probe = r"""
import gc, weakref
from mpq_cli.workers import freeze_start_up
class Node: pass
a, b = Node(), Node()
a.other, b.other = b, a  # a cycle: garbage only a collection finds
gone = weakref.ref(a)
del a, b
freeze_start_up()
count = gc.get_freeze_count()
kept = Node()
freeze_start_up()  # once a process: a second call freezes nothing more
print(gone() is None, count > 0, gc.get_freeze_count() == count)
"""
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", "True", "True"]


@pytest.mark.parametrize("argv, expected", [
    (["-m", "env=seller", "seed=0,1"], "cores"),
    (["--multirun", "hydra.launcher.n_jobs=3", "seed=0,1"], 3),
    (["env=seller"], None),  # one run: no workers
    (["-m", "hydra.launcher.n_jobs=1", "seed=0,1"], None),  # one job at a time, in-process
    (["-m", "hydra/launcher=mpq_ray", "seed=0,1"], None),  # another launcher
    (["-m", "hydra.launcher.backend=threading", "seed=0,1"], None),
    (["-m", "--config-dir", "mine", "seed=0,1"], None),  # a launcher we cannot read here
    (["-m", "hydra.launcher.n_jobs=x"], None),
    (["-m", "hydra.launcher.n_jobs=0"], None),  # refused by pre-flight, not here
])
def test_the_workers_a_sweep_will_start_are_guessed_from_its_command_line(argv, expected):
    import joblib

    from mpq_cli import workers

    cores = joblib.cpu_count()
    if expected == "cores":
        expected = cores if cores > 1 else None
    assert workers.guessed_workers(argv) == (expected if workers.FORKSERVER else None)


AHEAD_SCRIPT = r"""
import json, os
import multiprocessing.forkserver as fs
from mpq_cli import workers

os.environ.pop("OMP_NUM_THREADS", None)
workers.serve_ahead(2)
first = fs._forkserver._forkserver_pid
with workers.forked_workers(2):  # the same caps: the server started ahead
    same = fs._forkserver._forkserver_pid
workers._AHEAD = None
workers.serve_ahead(2)  # a server runs already: nothing started
again = fs._forkserver._forkserver_pid
workers._AHEAD = workers.thread_caps(2)
os.environ["OMP_NUM_THREADS"] = "7"  # the sweep wants other caps than the guess had
with workers.forked_workers(2):
    other = fs._forkserver._forkserver_pid
print(json.dumps([first, same, again, other]))
"""


@pytest.mark.skipif(not W.FORKSERVER, reason="needs the fork server")
def test_a_server_started_ahead_is_the_sweeps_unless_its_thread_caps_differ():
    proc = subprocess.run([sys.executable, "-c", AHEAD_SCRIPT], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    first, same, again, other = json.loads(proc.stdout)
    assert first == same == again and other not in (None, first)
