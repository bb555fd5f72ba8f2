"""``mpq reproduce``: every experiment in ``experiments/`` whose file includes it (the
thesis's; not MountainCar), then the report.

Each experiment runs as its own ``mpq run -m experiment=<name>`` sweep into ``OUT/<name>/``,
and ``mpq report OUT`` follows. The sweeps share the cores (``--jobs``, all by default): up
to that many sweeps run at once, each in a lane of its own with ``jobs // lanes`` joblib
workers (one each on a machine with fewer cores than experiments, where a sweep then runs
its jobs in its own process), the longest first, and a lane that finishes takes the next
experiment. So no core waits for the last job of a sweep, nor for a sweep's start-up
(docs/decisions.md D51). Each experiment file says, in its ``reproduce:`` section
(:class:`~mpq_cli.config.ReproduceConfig`), whether ``mpq reproduce`` runs it, its rough
cost (the lanes take the costliest first) and its quick version: ``--quick`` shrinks every
experiment (fewer seeds, the small pendulum, short budgets) so that the whole loop runs in
about a minute; the test suite exercises it. A failed sweep is reported and the others still
run; the report then lists what is missing. ``--out`` is checked before the first sweep (one
line and exit 2 if it cannot be made, or holds something that is not a reproduce); the
report's progress bar is drawn when stderr is a terminal.

Into an ``--out`` that holds a reproduce, only the jobs that are missing, failed, killed or
stale run (:mod:`mpq_cli.resume`; ``--fresh`` runs them all), a sweep whose jobs are all
done is not started, and an invocation that ran nothing keeps the report. ``--launcher``
sends every sweep through another Hydra launcher, with ``--launcher-arg`` settings
(``docs/decisions.md`` D72).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpq_cli.app import CONF_DIR, EXIT_INTERRUPTED, check_output_dir
from mpq_cli.config import ConfigError, ReproduceConfig, one_line
from mpq_cli.interrupts import interrupts
from mpq_cli.runlock import CLAIM, ClaimHeld, DirClaim
from mpq_cli.workers import THREAD_VARS, Command, start_command, usable_cores

if TYPE_CHECKING:
    from mpq_cli.report.main import ReportResult

__all__ = ["LAUNCHERS", "Experiment", "ExperimentFileError", "check_launcher", "experiments",
           "launcher_overrides", "reproduce_main"]

@dataclass(frozen=True)
class Experiment:
    """One experiment file of ``experiments/`` and its ``reproduce:`` section."""

    name: str
    include: bool
    """Whether a plain ``mpq reproduce`` runs it."""
    cost: float
    """Its rough wall time in a full reproduce (s): the lanes take the costliest first."""
    quick: tuple[str, ...]
    """Its ``--quick`` overrides."""


class ExperimentFileError(ValueError):
    """An experiment file whose ``reproduce:`` section cannot be read; one line naming it."""


def experiments(folder: Path | None = None) -> dict[str, Experiment]:
    """Every experiment file in ``folder`` (the package's ``experiment`` group by default),
    by name, with what its ``reproduce:`` section says (a file without one is not part of
    ``mpq reproduce``)."""
    folder = folder if folder is not None else CONF_DIR / "experiment"
    out: dict[str, Experiment] = {}
    for path in sorted(folder.glob("*.yaml")):
        try:
            section = (yaml.safe_load(path.read_text()) or {}).get("reproduce") or {}
            merged = OmegaConf.merge(OmegaConf.structured(ReproduceConfig), section)
            cfg: ReproduceConfig = OmegaConf.to_object(merged)  # type: ignore[assignment]
        except (OSError, yaml.YAMLError, OmegaConfBaseException, AttributeError) as exc:
            raise ExperimentFileError(f"{path.name}: reproduce: {one_line(exc)}") from None
        out[path.stem] = Experiment(path.stem, bool(cfg.include), float(cfg.cost),
                                    tuple(str(q) for q in cfg.quick))
    return out


def _fail(msg: str) -> int:
    sys.stderr.write(f"mpq reproduce: error: {msg}\n")
    return 2


LAUNCHERS = ("joblib", "submitit_local", "mpq_slurm", "mpq_ray")
"""The Hydra launchers ``--launcher`` names in its help (any installed one is taken)."""


def reproduce_main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="mpq reproduce",
        description="Run every thesis experiment (experiments/*.yaml), then mpq report. "
                    "Into an --out that holds a reproduce, only the jobs that are missing, "
                    "failed, killed or stale run.")
    parser.add_argument("--quick", action="store_true",
                        help="small versions of every experiment (about a minute)")
    parser.add_argument("--out", default=None,
                        help="where the sweeps and the report go (default: "
                             "results/reproduce-<time>, or results/reproduce-quick-<time>)")
    parser.add_argument("--jobs", type=int, default=-1,
                        help="joblib: jobs at once, over all sweeps (default: all cores); "
                             "another launcher: sweeps submitted at once (default: 1)")
    parser.add_argument("--fresh", action="store_true",
                        help="run every job again, even where --out holds its finished run")
    parser.add_argument("--launcher", default="joblib", metavar="NAME",
                        help=f"the Hydra launcher every sweep goes through (default: joblib; "
                             f"also {', '.join(LAUNCHERS[1:])})")
    parser.add_argument("--launcher-arg", action="append", default=[], metavar="KEY=VALUE",
                        help="a setting of the launcher (hydra.launcher.KEY), repeatable: "
                             "e.g. partition=gpu, ray.init.address=auto")
    try:
        found = experiments()
    except ExperimentFileError as exc:
        return _fail(str(exc))
    included = [name for name, e in found.items() if e.include]
    parser.add_argument("--only", nargs="+", choices=list(found), metavar="NAME",
                        help=f"run only these experiments (default: {', '.join(included)}; "
                             f"also: {', '.join(n for n in found if n not in included)})")
    args = parser.parse_args(list(sys.argv[2:] if argv is None else argv))
    if args.jobs == 0 or args.jobs < -1:
        return _fail(f"--jobs must be -1 (all cores) or >= 1, got {args.jobs}")
    chosen = list(dict.fromkeys(args.only or included))
    try:  # before any folder is made: a launcher that is not installed runs nothing
        launcher_args = launcher_overrides(args.launcher, args.launcher_arg)
        check_launcher(args.launcher, launcher_args, chosen[0])
    except ConfigError as exc:
        return _fail(str(exc))
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    out = Path(args.out) if args.out else Path("results") / (
        f"reproduce-quick-{stamp}" if args.quick else f"reproduce-{stamp}")
    # before any sweep runs: a folder we cannot make would fail every sweep, then the report
    try:
        check_output_dir("--out", str(out))
    except ConfigError as exc:
        return _fail(str(exc))
    try:
        out.mkdir(parents=True, exist_ok=True)
        claim = DirClaim(out / CLAIM, "mpq reproduce")
    except ClaimHeld as exc:  # another reproduce into the same folder, running now
        return _fail(f"--out: {out}: {exc}; results are never overwritten")
    except OSError as exc:  # the check passed, the folder still refused (a race, a full disk)
        return _fail(f"--out: cannot make {out}: {exc.strerror or exc}")
    with claim:  # one writer per directory: until the report is written
        return _reproduce(args, out, found, chosen, launcher_args)


def launcher_overrides(name: str, given: Sequence[str]) -> list[str]:
    """The overrides that put a sweep on launcher ``name`` with the ``--launcher-arg``
    settings ``given`` (``key=value`` each); ConfigError for a malformed one."""
    out = [] if name == "joblib" else [f"hydra/launcher={name}"]
    for arg in given:
        key, eq, value = arg.partition("=")
        key = key.strip().removeprefix("hydra.launcher.")
        if not eq or not key:
            raise ConfigError(f"--launcher-arg {arg!r}: give it as KEY=VALUE, a setting of "
                              f"the launcher (hydra.launcher.KEY)")
        if name == "joblib" and key == "n_jobs":
            raise ConfigError("--launcher-arg n_jobs: mpq reproduce sets joblib's workers "
                              "from --jobs (its lanes); give --jobs instead")
        out.append(f"hydra.launcher.{key}={value}")
    return out


def check_launcher(name: str, overrides: list[str], experiment: str) -> None:
    """ConfigError (one line) unless a sweep of ``experiment`` composes with launcher
    ``name`` and ``overrides`` and the launcher's class can be imported: a missing plugin or
    an unknown setting stops ``mpq reproduce`` before anything runs."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import get_class

    from mpq_cli.app import hydra_message
    from mpq_cli.config import register

    register()
    extra = "pip install 'mpq[cluster]' adds submitit_local, mpq_slurm and mpq_ray"
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="mpq"):
        options = GlobalHydra.instance().config_loader().get_group_options("hydra/launcher")
        if name not in options:
            raise ConfigError(f"--launcher {name}: no such Hydra launcher here (installed: "
                              f"{', '.join(sorted(options))}); {extra}")
        try:
            cfg = compose("config", overrides=[f"experiment={experiment}", *overrides],
                          return_hydra_config=True)
        except Exception as exc:  # noqa: BLE001 - a bad setting, a base config not installed
            msg = hydra_message(exc, overrides)
            hint = f"; {extra}" if "hydra/launcher/" in msg else ""  # the plugin's configs
            raise ConfigError(f"--launcher {name}: {msg}{hint}") from None
    target = str(cfg.hydra.launcher.get("_target_", ""))
    try:
        get_class(target)
    except Exception as exc:  # noqa: BLE001 - the plugin's package is not importable
        raise ConfigError(f"--launcher {name}: its plugin cannot be loaded ({target}: "
                          f"{one_line(exc)}); {extra}") from None


@dataclass
class _Sweep:
    """What one experiment's sweep did in this invocation."""

    ran: int = 0
    reused: int = 0
    removed: int = 0


def _reproduce(args: argparse.Namespace, out: Path, found: dict[str, Experiment],
               chosen: list[str], launcher_args: list[str]) -> int:
    """Every experiment's sweep into ``out`` (claimed), then the report."""
    from mpq_cli import resume
    from mpq_cli.report.quick import MARKER, read_marker, write_marker

    earlier: list[str] = []
    if any(p.name != CLAIM for p in out.iterdir()):
        marker = read_marker(out)
        if marker is None:
            return _fail(f"--out: {out} already exists and is not empty, and holds no "
                         f"mpq reproduce ({MARKER}); results are never overwritten")
        if marker.quick != args.quick:
            kind = "quick" if marker.quick else "full"
            return _fail(f"--out: {out} holds a {kind} reproduce; run {kind} into it "
                         f"({'with' if marker.quick else 'without'} --quick), or choose "
                         f"another --out")
        earlier = list(marker.experiments)
    try:  # so that the report of these runs says whether they are quick ones
        write_marker(out, args.quick, list(dict.fromkeys([*earlier, *chosen])))
    except OSError as exc:
        return _fail(f"--out: cannot write into {out}: {exc.strerror or exc}")

    fingerprint = resume.fingerprint(CONF_DIR)
    invocation = time.strftime("%Y-%m-%dT%H:%M:%S")
    done: dict[str, _Sweep] = {}
    names = []
    for name in chosen:
        overrides = (f"experiment={name}", "logger.progress=off",
                     *(found[name].quick if args.quick else ()))
        reused = 0 if args.fresh else _done_jobs(out / name, fingerprint, overrides)
        if reused:
            done[name] = _Sweep(reused=reused)  # every job done: the sweep is not started
            print(f"mpq reproduce: {name}: all {reused} jobs done already, reused", flush=True)
            continue
        try:
            (out / name).mkdir(exist_ok=True)
            resume.write_sweep_record(out / name, resume.SweepRecord(
                fingerprint, not args.fresh, overrides, invocation))
        except OSError as exc:
            return _fail(f"--out: cannot write into {out / name}: {exc.strerror or exc}")
        names.append(name)

    # the costliest first (each file's reproduce.cost), so that the lanes end close together
    names.sort(key=lambda n: (-found[n].cost, n))
    joblib = args.launcher == "joblib"
    cores = args.jobs if args.jobs > 0 else usable_cores()
    if joblib:
        lanes = max(1, min(cores, len(names)))
        per_sweep = max(1, cores // lanes)
        # the threads each job's BLAS and OpenMP may start: the cores over the jobs running
        # at once, as joblib's workers would set them (a variable the user set is kept).
        # Without it, a sweep running its jobs in its own process lets OpenBLAS use every
        # core: too many threads beside the other lanes, and LSPI's weights change in their
        # last bits
        threads = str(max(1, cores // (lanes * per_sweep)))
    else:
        # another launcher schedules each sweep's jobs itself (one CPU each: SLURM's
        # cpus_per_task, Ray's num_cpus), so the sweeps go one at a time unless --jobs says
        lanes = max(1, min(args.jobs if args.jobs > 0 else 1, len(names)))
        per_sweep, threads = 0, "1"
    base_env = {**{var: threads for var in THREAD_VARS}, **os.environ}
    failed: list[str] = []
    t0 = time.perf_counter()
    running: dict[str, tuple[Command | subprocess.Popen[bytes], IO[str], float]] = {}
    interrupted = False
    # SIGINT and SIGTERM as an interrupt even where the parent ignored them (a shell's
    # background job ignores SIGINT, and Python then installs no handler), as mpq run does
    with interrupts(_interrupt):
        try:
            while names or running:
                while names and len(running) < lanes:
                    name = names.pop(0)
                    sweep_dir = (out / name).resolve()
                    workers = [f"hydra.launcher.n_jobs={per_sweep}"] if joblib else []
                    cmd = ["run", "-m", f"experiment={name}", f"hydra.sweep.dir={sweep_dir}",
                           *workers, *launcher_args, "logger.progress=off",
                           *(found[name].quick if args.quick else [])]
                    print(f"mpq reproduce: {name} ...", flush=True)
                    # stderr to a file: a pipe nobody reads while other sweeps run would fill up
                    err: IO[str] = tempfile.NamedTemporaryFile("w+", prefix="mpq-sweep-",
                                                               suffix=".err")
                    # `mpq run -m ...` forked from a server that has imported and loaded what
                    # a sweep needs, rather than a new interpreter (mpq_cli.workers)
                    proc = start_command("mpq_cli.cli", cmd,
                                         {**base_env, resume.RESUME_ENV: str(sweep_dir)},
                                         err.name)
                    running[name] = (proc, err, time.perf_counter())
                time.sleep(0.05)
                for name, (proc, err, started) in list(running.items()):
                    if proc.poll() is None:
                        continue
                    del running[name]
                    took = time.perf_counter() - started
                    done[name] = _settle(out / name)
                    _start_beside(out / name)
                    err.seek(0)
                    if proc.returncode != 0:
                        failed.append(name)
                        last = (err.read().strip().splitlines() or ["(no message)"])[-1]
                        print(f"mpq reproduce: {name} failed after {took:.0f} s: {last}",
                              flush=True)
                    else:
                        d = done[name]
                        print(f"mpq reproduce: {name} done in {took:.0f} s"
                              + (f" ({d.reused} of {d.ran + d.reused} jobs reused)" if d.reused
                                 else ""), flush=True)
                    err.close()
        except KeyboardInterrupt:
            interrupted = True
        finally:  # interrupted: the sweeps got the same signal; let them write what they have
            for name, (proc, err, _) in running.items():
                while proc.poll() is None:
                    try:
                        proc.wait()
                    except KeyboardInterrupt:  # again: the sweeps stop at once on their own
                        interrupted = True
                err.close()
                done[name] = _settle(out / name)
    if interrupted:
        ran = sum(d.ran for d in done.values())
        print(f"mpq reproduce: interrupted after {ran} jobs ran; the same command finishes "
              f"what is left, reusing every finished run", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED

    ran = sum(d.ran for d in done.values())
    reused = sum(d.reused for d in done.values())
    removed = sum(d.removed for d in done.values())
    print(f"mpq reproduce: {ran + reused} jobs: {ran} ran, {reused} reused from an earlier "
          f"invocation" + (f"; {removed} runs no sweep has any more removed" if removed else ""),
          flush=True)
    result = _report(out, fingerprint, keep=not ran and not removed and not args.fresh)
    if result is not None:
        print(f"mpq reproduce: {len(chosen) - len(failed)} experiments in "
              f"{time.perf_counter() - t0:.0f} s; report: {result.path}", flush=True)
        if result.figure_error is not None:  # as mpq report says it, and exits 1
            print(f"mpq reproduce: the figures failed ({result.figure_error}); the tables "
                  f"are written", file=sys.stderr)
    if failed:
        print(f"mpq reproduce: failed: {', '.join(sorted(failed, key=chosen.index))}",
              file=sys.stderr)
    return 1 if failed or result is None or result.figure_error is not None else 0


def _start_beside(sweep_dir: Path) -> None:
    """Start, from the runs of a sweep that has just finished, what the report's figures
    need that depends on no table (``report.catalog.start_beside``: the capacity oracle,
    about 6 s of one core, from the capacity sweep's runs), beside the sweeps still running:
    the report, made in this process at the end, then takes it instead of waiting for it
    while its figures need the cores."""
    from mpq_cli.report import catalog
    from mpq_cli.report.runs import load_runs

    try:
        runs, _ = load_runs(sweep_dir)
        catalog.start_beside(runs)
    except Exception as exc:  # noqa: BLE001 - a head start only: the report makes it
        logging.getLogger(__name__).debug("%s: nothing started beside: %s", sweep_dir, exc)


def _interrupt() -> None:
    raise KeyboardInterrupt


def _done_jobs(sweep_dir: Path, fingerprint: str, overrides: Sequence[str]) -> int:
    """How many jobs the sweep in ``sweep_dir`` has if every one of them is done with this
    code and these overrides (so its sweep need not start: its configs are the same, since
    the fingerprint covers every setting file); 0 otherwise."""
    from mpq_cli import resume, sweep

    record = resume.read_sweep_record(sweep_dir)
    if record is None or record.fingerprint != fingerprint or record.overrides != tuple(
            overrides):
        return 0
    jobs, ends = sweep.ended(sweep_dir)
    dirs = {e.get("dir") for e in ends if e.get("status") in (sweep.COMPLETE, sweep.REUSED)}
    if not jobs or len(ends) != jobs or len(dirs) != jobs:
        return 0
    if any(resume.completed_by(sweep_dir / str(d), fingerprint) is None for d in dirs):
        return 0
    return jobs


def _settle(sweep_dir: Path) -> _Sweep:
    """What the sweep in ``sweep_dir`` just did: jobs run and reused, from its
    ``jobs.jsonl``; when every job ended, the run folders of an earlier invocation that no
    job of this sweep has (its grid was larger) are removed, so the report never counts
    them."""
    import shutil

    from mpq_cli import sweep
    from mpq_cli.runner import CONFIG, MCAP, SUMMARY

    jobs, ends = sweep.ended(sweep_dir)
    reused = sum(e.get("status") == sweep.REUSED for e in ends)
    result = _Sweep(ran=len(ends) - reused, reused=reused)
    if not jobs or len(ends) != jobs or sweep.interrupted(sweep_dir):
        return result
    named = {str(e.get("dir")) for e in ends}
    for child in sorted(sweep_dir.iterdir()):
        if (child.is_dir() and not child.name.startswith(".") and child.name not in named
                and any((child / n).exists() for n in (SUMMARY, MCAP, CONFIG))):
            shutil.rmtree(child, ignore_errors=True)
            result.removed += 1
    return result


REPORT_RECORD = ".report.json"
"""In ``--out`` (the report replaces its own folder whole): the fingerprint and the runs
the report was built from, so that an invocation that ran nothing keeps it."""


def _runs_digest(out: Path) -> str:
    """A digest of the runs under ``out`` as they stand: each run folder, its summary and
    its job record."""
    import hashlib

    from mpq_cli import resume
    from mpq_cli.runner import SUMMARY

    digest = hashlib.sha256()
    for path in sorted(out.glob(f"*/*/{SUMMARY}")):
        digest.update(str(path.relative_to(out)).encode() + b"\0" + path.read_bytes())
        record = path.parent / resume.JOB_RECORD
        digest.update(record.read_bytes() if record.exists() else b"-")
    return digest.hexdigest()


def _report(out: Path, fingerprint: str, keep: bool) -> ReportResult | None:
    """``mpq report OUT``, or (``keep``: nothing ran) the report already there if this code
    built it from these same runs."""
    from mpq_cli.report.main import (
        REPORT,
        NoRunsError,
        ReportError,
        ReportResult,
        build_report,
    )

    record_path = out / REPORT_RECORD
    digest = _runs_digest(out)
    if keep:
        try:
            record = json.loads(record_path.read_text())
        except (OSError, ValueError):
            record = None
        if record == {"fingerprint": fingerprint, "runs": digest} and (
                out / "report" / REPORT).is_file():
            print("mpq reproduce: report kept: this code built it from these same runs",
                  flush=True)
            return ReportResult(out / "report" / REPORT, [], [], [], [], [])
    # the report takes 20 s of its own: a line for it, and its bar on a terminal
    print("mpq reproduce: report ...", flush=True)
    started = time.perf_counter()
    result: ReportResult | None = None
    try:
        result = build_report(out, out / "report")
    except NoRunsError as exc:  # every sweep failed before its first run
        print(f"mpq reproduce: {exc}", file=sys.stderr)
    except ReportError as exc:  # the runs stay; mpq report OUT tries again
        print(f"mpq reproduce: error: report: {exc}", file=sys.stderr)
    if result is not None:
        print(f"mpq reproduce: report done in {time.perf_counter() - started:.0f} s",
              flush=True)
        with contextlib.suppress(OSError):  # without it, the next invocation rebuilds it
            record_path.write_text(json.dumps({"fingerprint": fingerprint, "runs": digest}))
    return result
