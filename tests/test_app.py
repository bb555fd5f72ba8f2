"""``mpq run`` as a command: Hydra flags, one-line errors with exit code 2, joblib sweeps,
and what SIGKILL and SIGINT leave behind. Most commands here are forks of the fork server
(tests/mpq_commands.py); those about the console script, signals and process groups start
a new interpreter."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mpq_commands
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

MPQ = [shutil.which("mpq")] if shutil.which("mpq") else [sys.executable, "-m", "mpq_cli.cli"]
QUIET = ["logger.progress=off"]


def mpq(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``mpq run ARGS`` in ``cwd``, forked from the fork server (tests/mpq_commands.py)."""
    return mpq_commands.mpq("run", *args, cwd=cwd, timeout=timeout)


def console_script(*args: str, cwd: Path,
                   timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``mpq run ARGS`` in ``cwd`` through the installed console script: a new interpreter."""
    return subprocess.run([*MPQ, "run", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def run_dirs(root: Path) -> list[Path]:
    return sorted(p.parent for p in root.rglob("config.yaml") if p.parent.name != ".hydra")


def test_a_run_writes_its_own_directory_under_results(tmp_path):
    for _ in range(2):
        proc = mpq("env=gridworld", "approx=table", "agent.experiences=100", *QUIET,
                   cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    dirs = run_dirs(tmp_path / "results" / "runs")
    assert len(dirs) == 2  # a second run never reuses the first one's directory
    for d in dirs:
        s = json.loads((d / "summary.json").read_text())
        assert s["status"] == "complete" and s["experiences"] == 100
        assert (d / "run.mcap").stat().st_size > 0 and (d / "run.log").read_text()
        assert yaml.safe_load((d / "config.yaml").read_text())["env"]["name"] == "gridworld"


BAD = [
    (["env=nowhere"], "env: unknown option 'nowhere'"),
    (["approx=nothing"], "approx: unknown option"),
    (["agent.alpha=0"], "agent.alpha:"),
    (["agent.alpha=1.5"], "agent.alpha:"),
    (["agent.alpha=fast"], "agent.alpha:"),
    (["agent.gamma=2"], "agent.gamma:"),
    (["approx.capacity=-1"], "approx.capacity:"),
    (["approx.capacity=4"], "approx.capacity:"),
    (["agent.experiences=-5"], "agent.experiences:"),
    (["agent.speed=3"], "agent.speed: unknown key"),
    (["+colour=red"], "colour: unknown key"),
    (["seed=-2"], "seed:"),
    (["seed=0,1"], "a sweep needs -m"),
    (["-m", "seed=0,1", "agent.gamma=7"], "agent.gamma:"),
    # pre-flight skips composing a job whose only difference is a valid seed, not others
    (["-m", "seed=0,1,x"], "seed: must be an integer, got 'x'"),
    (["-m", "seed=0,1,-3"], "seed: must be an integer >= 0, got -3"),
    (["experiment=no_such_table"], "experiment: unknown option"),
    (["env=gym", "env.id=Nope-v9"], "env.id:"),
    (["logger.compression=rar"], "logger.compression:"),
    (["-m", "seed=0,1", "--cfg", "job"], "-m/--multirun and --cfg cannot be combined"),
    # every out-of-range budget names its key
    (["env=pendulum", "agent.experiences=0"],
     "agent.experiences: must be an integer >= 1 or null, got 0"),
    (["env=seller", "agent.experiences=0"],
     "agent.experiences: must be an integer >= 1 or null, got 0"),
    # the budget has one key: the old one is named with the new (issue 36)
    (["env=seller", "protocol.experiences=5000"],
     "protocol.experiences: no longer a key; the budget is agent.experiences: give "
     "agent.experiences=5000"),
    (["env=worm", "+protocol.experiences=5000"],
     "protocol.experiences: no longer a key; the budget is agent.experiences: give "
     "agent.experiences=5000"),
    (["-m", "env=seller", "protocol.experiences=5000,6000"],
     "protocol.experiences: no longer a key; the budget is agent.experiences: give "
     "agent.experiences=5000,6000"),
    (["env=seller", "agent.gamma=1"], "agent.gamma: must be < 1 for env=seller, a continuing"),
    (["env=pendulum", "protocol.eval_cap=0"], "protocol.eval_cap: must be an integer >= 1"),
    (["env=seller", "protocol.eval_steps=0"], "protocol.eval_steps: must be an integer >= 1"),
    (["env=worm", "protocol.eval_steps=0"], "protocol.eval_steps: must be an integer >= 1"),
    # run directories that cannot be made
    (["hydra.run.dir=/proc/nope"], "hydra.run.dir: cannot make /proc/nope"),
    (["-m", "seed=0,1", "hydra.sweep.dir=/proc/nope/x"], "hydra.sweep.dir: cannot make"),
    # an experiment's grid needs -m: without it Hydra would run one default job
    (["experiment=table4_1"], "experiment=table4_1 is a sweep over approx, protocol.sampling, "
                              "seed (hydra.sweeper.params): add -m to run it"),
    # an experiment file that fixes its env refuses another one
    (["experiment=pendulum", "env=seller"],
     "env=seller: experiment=pendulum is an env=pendulum experiment"),
    (["-m", "experiment=pendulum", "env=seller"], "experiment=pendulum is an env=pendulum"),
    # what Hydra's override grammar cannot read, with what to do
    (["hydra.run.dir=/tmp/caf\u00e9"],
     "hydra.run.dir: Hydra cannot read '/tmp/caf\u00e9' unquoted; quote the value: "
     "'hydra.run.dir=\"/tmp/caf\u00e9\"'"),
    (["hydra.run.dir=my", "runs"], "'runs' is not key=value: quote a value with spaces"),
    # a key added with + is checked as a plain one is
    (["env=seller", "+approx.capcity=100"], "approx.capcity: unknown key; allowed here: "),
    (["-m", "env=seller", "++approx.capcity=100,200"], "approx.capcity: unknown key"),
    # a setting the run does not read is refused, naming what reads it
    (["env=seller", "agent.exploration.epsilon=0.9"],
     "agent.exploration.epsilon: not read by this run; protocol=seller reads it only with "
     "protocol.sampling=online (this run: uniform)"),
    (["env=pendulum", "agent.exploration.kind=uniform"],
     "agent.exploration.kind: not read by this run; protocol=pendulum reads it only with "
     "protocol.actions=agent"),
    (["env=pendulum", "approx=lspi", "agent.alpha=0.2"], "agent.alpha: not read by this run"),
    (["env=seller", "approx.guard_states=true"],
     "approx.guard_states: not read by this run; read only with approx.rupture=point"),
    # launch settings, before a sweep directory exists
    (["-m", "seed=0,1", "hydra.launcher.n_jobs=0"], "hydra.launcher.n_jobs: must be a whole "
                                                   "number other than 0"),
    (["-m", "seed=range(0,0)"], "seed: the sweep range(0,0) has no values"),
    (["-m", "seed=0,1", "logger.live=true"],
     "logger.live_port: 2 jobs of the sweep would each serve the live view on port 8765"),
    # a price off the grid is blamed on the key that names it, in dollars
    (["env=seller", "env.price_step=0.3"],
     "env.price_step: must divide max_price (100) into whole steps, got 0.3"),
    (["env=seller", "protocol.eval_start=100.5"],
     "protocol.eval_start: 100.5 is not a price of the grid 0 .. 100 in steps of 1"),
]


def _one_line_exit_2(code: int, out: str, err: str, expected: str, tmp_path: Path) -> None:
    assert code == 2, (out, err)
    assert "Traceback" not in err + out
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("mpq run: error: ") and expected in lines[0], lines[0]
    assert not (tmp_path / "results").exists()  # nothing half-made


@pytest.mark.parametrize("args, expected", BAD)
def test_bad_overrides_are_one_line_and_exit_2(tmp_path, monkeypatch, capfd, args, expected):
    # in this process (``mpq``'s own main, file descriptors captured): a new interpreter
    # a case costs 2-3 s of start-up, which the console-script cases below pay once each
    from mpq_cli.cli import main

    monkeypatch.chdir(tmp_path)
    code = main(["run", *args])
    out, err = capfd.readouterr()
    _one_line_exit_2(code, out, err, expected, tmp_path)


@pytest.mark.parametrize("args, expected", [BAD[0], BAD[3], BAD[14], BAD[-3]])
def test_bad_overrides_through_the_console_script_are_one_line_and_exit_2(tmp_path, args,
                                                                          expected):
    proc = console_script(*args, cwd=tmp_path)
    _one_line_exit_2(proc.returncode, proc.stdout, proc.stderr, expected, tmp_path)


def test_a_config_file_with_an_unknown_or_old_key_is_one_line_naming_it(tmp_path):
    from mpq_cli.app import CONF_DIR

    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    # the old budget key, and any unknown key a file sets, named with its file (and, for
    # an unknown one, what is allowed there)
    for name, setting, expected in (
            ("old", "experiences: 5000",
             "protocol.experiences: no longer a key; the budget is agent.experiences: give "
             "agent.experiences instead (set in experiment/old)"),
            ("typo", "eval_stpes: 5",
             "protocol.eval_stpes: unknown key; allowed here: sampling, grid_step, "
             "eval_every, eval_steps, eval_start, name (set in experiment/typo)")):
        (conf / "experiment" / f"{name}.yaml").write_text(
            "# @package _global_\ndefaults:\n  - override /env: seller\nprotocol:\n"
            f"  {setting}\n")
        proc = mpq("--config-dir", str(conf), f"experiment={name}", cwd=tmp_path)
        assert proc.returncode == 2
        assert proc.stderr == f"mpq run: error: {expected}\n"


def test_a_run_directory_under_a_file_is_one_line(tmp_path):
    (tmp_path / "a_file").write_text("not a folder")
    proc = mpq("env=gridworld", f"hydra.run.dir={tmp_path / 'a_file' / 'run'}", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (f"mpq run: error: hydra.run.dir: cannot make "
                                   f"{tmp_path / 'a_file' / 'run'}: {tmp_path / 'a_file'} is "
                                   f"not a folder")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root may write into a read-only folder")
def test_a_read_only_results_folder_is_one_line(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = mpq("env=gridworld", f"hydra.run.dir={ro / 'run'}", cwd=tmp_path)
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("mpq run: error: hydra.run.dir: cannot make")
    assert list(ro.iterdir()) == []


def test_a_folder_that_refuses_new_folders_is_refused_before_the_run(tmp_path, monkeypatch):
    # what a read-only folder does for a user who is not root
    import tempfile

    from mpq_cli.app import check_output_dir
    from mpq_cli.config import ConfigError

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    with pytest.raises(ConfigError, match=r"^hydra.run.dir: cannot make .*: Permission denied"):
        check_output_dir("hydra.run.dir", str(tmp_path / "results" / "${now:%H}"))
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_mid_run_is_one_line_and_keeps_a_whole_summary(tmp_path, monkeypatch,
                                                                   capsys):
    import errno

    from mpq_cli import runner
    from mpq_cli.app import main

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "r" / "run.mcap"))

    monkeypatch.setattr(runner, "_run_protocol", full)
    assert main(["env=gridworld", "approx=table", f"hydra.run.dir={tmp_path / 'r'}",
                 *QUIET]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[")]
    assert lines == [f"mpq run: error: {tmp_path / 'r'}: No space left on device "
                     f"({tmp_path / 'r' / 'run.mcap'})"]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())  # whole, not half
    assert summary["status"].startswith("failed: ") and "No space left" in summary["status"]
    assert not list((tmp_path / "r").glob("*.tmp"))


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_a_refused_run_leaves_the_run_it_refused_untouched(tmp_path):
    d = tmp_path / "D"
    assert mpq("env=gridworld", "agent.experiences=100", "logger=off", "seed=0",
               f"hydra.run.dir={d}", *QUIET, cwd=tmp_path).returncode == 0
    before = _files(d)
    assert ".hydra/overrides.yaml" in before
    proc = mpq("env=gridworld", "approx=tiles", "agent.experiences=100", "logger=off", "seed=5",
               f"hydra.run.dir={d}", *QUIET, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"mpq run: error: hydra.run.dir: {d} already holds a run "
                                   f"({d / 'summary.json'}); runs are never overwritten: "
                                   f"choose another hydra.run.dir")
    assert _files(d) == before  # Hydra's own record of the run too


def test_a_refused_sweep_leaves_the_sweep_it_refused_untouched(tmp_path):
    d = tmp_path / "S"
    sweep = ["-m", "env=gridworld", "agent.experiences=100", "logger=off", "seed=0,1",
             f"hydra.sweep.dir={d}", "hydra/launcher=basic", *QUIET]
    assert mpq(*sweep, cwd=tmp_path).returncode == 0
    before = _files(d)
    proc = mpq(*sweep, "approx=tiles", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith(f"mpq run: error: hydra.sweep.dir: {d} already "
                                          f"holds a sweep ({d / 'multirun.yaml'})")
    assert _files(d) == before


def test_hydra_flags_pass_through(tmp_path):
    job = mpq("env=seller", "agent.alpha=0.3", "--cfg", "job", cwd=tmp_path)
    assert job.returncode == 0, job.stderr
    cfg = yaml.safe_load(job.stdout)
    assert cfg["agent"]["alpha"] == 0.3 and cfg["env"]["name"] == "seller"
    assert cfg["protocol"]["name"] == "seller"
    helped = mpq("--help", cwd=tmp_path)
    assert helped.returncode == 0 and "mpq run" in helped.stdout
    assert "env: gridworld, gym, pendulum, seller, worm" in helped.stdout
    info = mpq("--info", cwd=tmp_path)
    assert info.returncode == 0 and "Config search path" in info.stdout
    assert not (tmp_path / "results").exists()


def test_help_documents_every_setting_of_the_chosen_options(tmp_path):
    helped = mpq("env=seller", "approx=table", "--help", cwd=tmp_path)
    assert helped.returncode == 0, helped.stderr
    text = helped.stdout.split("== Settings of the chosen options ==")[1]
    assert "env.cost: The seller's unit cost ($)." in text  # a literal $ survives Hydra
    for key in ("approx.initial_value:", "protocol.sampling:", "agent.alpha:", "logger.every:"):
        assert key in text


def test_joblib_multirun_over_two_seeds(tmp_path):
    proc = mpq("-m", "env=seller", "approx=table", "seed=0,1", "agent.experiences=200",
               "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", *QUIET, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Joblib.Parallel(n_jobs=2" in proc.stdout + proc.stderr
    sweeps = list((tmp_path / "results" / "sweeps").iterdir())
    assert len(sweeps) == 1
    dirs = run_dirs(sweeps[0])
    assert len(dirs) == 2
    summaries = [json.loads((d / "summary.json").read_text()) for d in dirs]
    assert sorted(s["seed"] for s in summaries) == [0, 1]
    assert all(s["status"] == "complete" for s in summaries)
    assert all(s["tuning"] is None for s in summaries)  # no conf/tuning/seller_table.yaml
    # off a terminal: no bars, a [k/N] line per finished job, then the sweep's own line
    assert "exp/s" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("mpq run: ")]
    assert [ln.split()[2] for ln in lines[:2]] == ["[1/2]", "[2/2]"]
    assert all(" complete: seller x table seed " in ln for ln in lines[:2])
    assert lines[-1] == (f"mpq run: 2 jobs: 2 completed, 0 interrupted, 0 failed; sweep: "
                         f"{Path('results/sweeps') / sweeps[0].name}; next: mpq report "
                         f"{Path('results/sweeps') / sweeps[0].name}")
    ends = [json.loads(ln) for ln in (sweeps[0] / "jobs.jsonl").read_text().splitlines()]
    assert ends[0] == {"event": "start", "jobs": 2}
    assert sorted(e["num"] for e in ends[1:]) == [0, 1]
    assert all(e["status"] == "complete" for e in ends[1:])


@pytest.mark.skipif(os.name != "posix", reason="signals")
def test_an_interrupted_sweep_exits_130_and_starts_no_new_job(tmp_path):
    d = tmp_path / "S"
    proc = subprocess.Popen(
        [*MPQ, "run", "-m", "env=worm", "approx=moving", "agent.experiences=1000000",
         "protocol.eval_every=0", "logger=off", "seed=0,1,2", "hydra.launcher.n_jobs=2",
         f"hydra.sweep.dir={d}", *QUIET],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    deadline = time.monotonic() + 90
    while len(list(d.glob("*/summary.json"))) < 2:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the jobs did not start"
        time.sleep(0.1)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole foreground group
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        f"mpq run: 3 jobs: 0 completed, 2 interrupted, 0 failed, 1 not run; sweep: {d}; "
        f"next: mpq report {d}")
    statuses = sorted(json.loads(p.read_text())["status"] for p in d.glob("*/summary.json"))
    assert statuses == ["interrupted", "interrupted"]  # the third job never ran


def test_a_failed_job_fails_the_sweep_but_not_the_other_jobs(tmp_path, monkeypatch, capsys):
    from mpq_cli import runner
    from mpq_cli.app import main

    real = runner._run_protocol

    def second_fails(s, *args, **kwargs):
        if s.seed == 1:
            raise RuntimeError("a bug in the protocol")
        return real(s, *args, **kwargs)

    monkeypatch.setattr(runner, "_run_protocol", second_fails)
    d = tmp_path / "S"
    code = main(["-m", "hydra/launcher=basic", "env=gridworld", "agent.experiences=100",
                 "logger=off", "seed=0,1,2", f"hydra.sweep.dir={d}", *QUIET])
    assert code == 1
    err = capsys.readouterr().err
    assert (f"mpq run: 3 jobs: 2 completed, 0 interrupted, 1 failed; sweep: {d}; next: mpq "
            f"report {d}") == err.strip().splitlines()[-1]
    failed = [ln for ln in err.splitlines() if " failed: gridworld" in ln]
    assert len(failed) == 1 and failed[0].endswith("(a bug in the protocol)")
    bad = next(p.parent for p in d.glob("*/summary.json")
               if json.loads(p.read_text())["seed"] == 1)
    assert json.loads((bad / "summary.json").read_text())["status"].startswith("failed: ")
    assert "RuntimeError: a bug in the protocol" in (bad / "run.log").read_text()


def test_a_cluster_launcher_without_its_plugin_says_what_to_install(monkeypatch, capsys):
    from hydra.core.config_store import ConfigStore
    from hydra.core.plugins import Plugins

    from mpq_cli.app import main

    Plugins.instance()  # the plugins' configs are in the store now: take the cluster's out
    launchers = ConfigStore.instance().repo["hydra"]["launcher"]
    for name in [n for n in launchers if n.startswith(("submitit", "ray"))]:
        monkeypatch.delitem(launchers, name)
    assert main(["-m", "hydra/launcher=mpq_slurm", "env=gridworld", "seed=0,1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "mpq run: error: hydra/launcher=mpq_slurm needs Hydra's submitit_slurm launcher, "
        "which is not installed: pip install 'mpq[cluster]'")


def test_a_run_records_the_tuning_file_it_composed(tmp_path):
    proc = mpq("env=seller", "approx=moving", "agent.experiences=50", "logger=off", *QUIET,
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (d,) = run_dirs(tmp_path / "results" / "runs")
    s = json.loads((d / "summary.json").read_text())
    assert s["tuning"] == "tuning/seller_moving.yaml"
    assert yaml.safe_load((d / "config.yaml").read_text())["approx"]["fallback"] == "counts"


def _start_long_run(tmp_path: Path, *more: str,
                    learn_s: float = 3.0) -> tuple[subprocess.Popen[str], Path]:
    # the worm learns about 1,000 steps/s: a 10^6-step budget runs until we stop it
    proc = subprocess.Popen(
        [*MPQ, "run", "env=worm", "approx=moving", "agent.experiences=1000000",
         "protocol.eval_every=0", "hydra.run.dir=run", *more, *QUIET],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)  # its own process group, as a terminal's job would be
    summary = tmp_path / "run" / "summary.json"
    deadline = time.monotonic() + 90
    while not summary.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.1)
    time.sleep(learn_s)  # 3 s: about three flush intervals of experiences
    return proc, tmp_path / "run"


def _stream_experiences(path: Path) -> tuple[list[int], list[int]]:
    """Indices and log times of the /experience messages mcap's stream reader gets through
    (a killed run's file ends mid-record: reading stops there)."""
    indices, times, channels = [], [], {}
    with open(path, "rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                kind = type(record).__name__
                if kind == "Channel":
                    channels[record.id] = record.topic
                elif kind == "Message" and channels.get(record.channel_id) == "/experience":
                    indices.append(json.loads(record.data)["index"])
                    times.append(record.log_time)
        except Exception:  # noqa: BLE001 - the file ends mid-chunk: that is the point
            pass
    return indices, times


@pytest.mark.parametrize("writer", ["process", "inline"])
def test_sigkill_loses_at_most_the_last_second(tmp_path, writer):
    proc, d = _start_long_run(tmp_path, f"logger.writer={writer}")
    killed_ns = time.time_ns()
    os.killpg(proc.pid, signal.SIGKILL)  # the run and its log writer, all at once
    proc.communicate(timeout=30)
    indices, times = _stream_experiences(d / "run.mcap")
    assert len(indices) > 500, len(indices)  # ~3 s of learning at ~1,000 steps/s
    assert indices == list(range(len(indices)))
    lost_s = (killed_ns - max(times)) / 1e9
    assert lost_s < 1.5, f"the last logged experience is {lost_s:.2f} s old"
    assert json.loads((d / "summary.json").read_text())["status"] == "running"
    inspected = mpq_commands.mpq("inspect", str(d / "run.mcap"))
    assert inspected.returncode == 0 and "unfinished" in inspected.stdout


def test_sigkill_of_the_run_alone_lets_the_writer_finish_the_file(tmp_path):
    proc, d = _start_long_run(tmp_path, "logger.writer=process")
    killed_ns = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 30
    while True:  # the writer notices the closed pipe and finishes the file
        with open(d / "run.mcap", "rb") as fh:
            try:
                summary = make_reader(fh).get_summary()
            except Exception:  # noqa: BLE001 - not finished yet
                summary = None
        if summary is not None or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert summary is not None
    indices, times = _stream_experiences(d / "run.mcap")
    assert indices == list(range(len(indices))) and len(indices) > 500
    assert (killed_ns - max(times)) / 1e9 < 1.5


def test_sigint_finishes_the_file_and_says_interrupted(tmp_path):
    proc, d = _start_long_run(tmp_path)  # 3 s: well past the 500 experiences asked, loaded
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole foreground group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    summary = json.loads((d / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert 500 < summary["experiences"] < 1_000_000
    with open(d / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None  # a finished file, with its summary section
        n = sum(1 for _, ch, _ in reader.iter_messages() if ch.topic == "/experience")
    assert n == summary["experiences"]


@pytest.mark.skipif(os.name != "posix", reason="signals")
def test_sigterm_is_an_interrupt_too(tmp_path):
    proc, d = _start_long_run(tmp_path, learn_s=0.5)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert json.loads((d / "summary.json").read_text())["status"] == "interrupted"


# One command per env through the console script, the approximators rotated so that each
# appears (every pair also runs in-process in tests/test_runner.py).
COMMANDS = {
    "seller": ["approx=batch", "approx.batch_size=100", "approx.sweeps=2",
               "agent.experiences=300"],
    "pendulum": ["approx=lspi", "agent.experiences=216", "protocol.eval_episodes=2",
                 "protocol.eval_cap=50"],
    "worm": ["approx=moving", "agent.experiences=20", "protocol.eval_every=10",
             "protocol.eval_steps=5", "protocol.eval_headings=1", "env.substeps_per_cycle=10"],
    "gridworld": ["approx=table", "agent.experiences=200"],
    "gym": ["approx=moving", "env.id=CartPole-v1",
            "env.bounds=[[-2.4,2.4],[-3,3],[-0.21,0.21],[-3,3]]", "env.bins=6",
            "agent.experiences=300", "protocol.eval_every=150", "protocol.eval_episodes=1"],
}


@pytest.mark.parametrize("env", list(COMMANDS))
def test_each_env_runs_through_the_console_script(tmp_path, env):
    proc = console_script(f"env={env}", *COMMANDS[env], "hydra.run.dir=out", *QUIET,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["status"] == "complete" and s["env"] == env
    assert s["approx"] == COMMANDS[env][0].split("=")[1]
    assert s["experiences"] > 0 and s["eval"]


def test_a_run_that_fails_after_it_started_is_one_line_naming_its_log(tmp_path):
    # gymnasium's human rendering needs pygame, which the test install leaves out
    pytest.importorskip("gymnasium")
    try:
        import pygame  # noqa: F401
        pytest.skip("pygame is installed: the render mode works")
    except ImportError:
        pass
    d = tmp_path / "r"
    proc = mpq("env=gym", "+env.kwargs.render_mode=human", "agent.experiences=50",
               "logger=off", f"hydra.run.dir={d}", *QUIET, cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    status = json.loads((d / "summary.json").read_text())["status"]
    assert status.startswith("failed: ")
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("mpq run: error: ")]
    assert lines == [f"mpq run: error: {status.removeprefix('failed: ')} "
                     f"(traceback in {d / 'run.log'})"]
    assert "Traceback (most recent call last)" in (d / "run.log").read_text()


def _file_limit(kib: int):
    import resource

    def limit() -> None:  # what `ulimit -f` does: a write past it fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (kib * 1024, kib * 1024))
    return limit


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE semantics as on Linux")
def test_a_log_too_large_for_the_disk_is_one_line_and_keeps_what_was_written(tmp_path):
    d = tmp_path / "r"
    proc = subprocess.run([*MPQ, "run", "env=seller", "approx=moving", f"hydra.run.dir={d}",
                           *QUIET], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          preexec_fn=_file_limit(100))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("mpq run: error: ")]
    assert errors == [f"mpq run: error: {d}: {d / 'run.mcap'}: OSError: [Errno 27] File too "
                      f"large"]
    summary = json.loads((d / "summary.json").read_text())
    assert summary["status"] == f"failed: {d / 'run.mcap'}: OSError: [Errno 27] File too large"
    # what reached the disk is readable
    seen = mpq_commands.mpq("inspect", str(d))
    assert seen.returncode == 0 and "/experience" in seen.stdout, seen.stderr
    back = mpq_commands.mpq("recover", str(d))
    assert back.returncode == 0 and back.stdout.startswith(
        f"mpq recover: wrote {d / 'run.recovered.mcap'}: "), back.stdout + back.stderr


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE semantics as on Linux")
def test_a_sweep_goes_on_past_a_job_whose_log_is_too_large(tmp_path):
    d = tmp_path / "S"
    proc = subprocess.run([*MPQ, "run", "-m", "env=seller", "approx=moving",
                           "agent.experiences=10800,300", f"hydra.sweep.dir={d}",
                           "hydra/launcher=basic", *QUIET], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, preexec_fn=_file_limit(100))
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith(
        f"mpq run: 2 jobs: 1 completed, 0 interrupted, 1 failed; sweep: {d}")
    statuses = sorted(json.loads(p.read_text())["status"].split(":")[0]
                      for p in d.glob("*/summary.json"))
    assert statuses == ["complete", "failed"]


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE semantics as on Linux")
def test_a_full_disk_while_hydra_writes_its_record_is_one_line(tmp_path):
    d = tmp_path / "r"
    proc = subprocess.run([*MPQ, "run", "env=seller", "approx=table", "agent.experiences=50",
                           "logger=off", f"hydra.run.dir={d}", *QUIET], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          preexec_fn=_file_limit(1))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"mpq run: error: {d}: File too large"]


def test_the_mountain_car_experiment_passes_pre_flight(tmp_path):
    # not in mpq reproduce, so its file is checked here: it sets decay_experiences: 0 beside
    # epsilon_end: null, both "no schedule" (back to their defaults, so not refused)
    from mpq_cli.app import preflight
    from mpq_cli.config import register

    register()  # the schemas the config tree starts from, as main() stores them
    found = preflight(["-m", "experiment=mountain_car", "approx=moving,tiles",
                       f"hydra.sweep.dir={tmp_path / 'S'}"])
    assert (found.n_jobs, found.multirun) == (6, True)
    assert not (tmp_path / "S").exists()  # pre-flight writes nothing
