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
line and exit 2 if it cannot be made, or is not empty); the report's progress bar is drawn
when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpq_cli.app import CONF_DIR, check_output_dir
from mpq_cli.config import ConfigError, ReproduceConfig, one_line
from mpq_cli.runlock import CLAIM, ClaimHeld, DirClaim

__all__ = ["Experiment", "ExperimentFileError", "experiments", "reproduce_main"]

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS",
               "NUMEXPR_NUM_THREADS")
"""The variables that cap a process's BLAS, OpenMP and numba threads: the ones joblib's
workers set (its private ``MAX_NUM_THREADS_VARS``, which tests/test_reproduce.py holds this
list to), so a sweep run in its own process is capped as a joblib worker would be."""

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


def reproduce_main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="mpq reproduce",
        description="Run every thesis experiment (experiments/*.yaml), then mpq report.")
    parser.add_argument("--quick", action="store_true",
                        help="small versions of every experiment (about a minute)")
    parser.add_argument("--out", default=None,
                        help="where the sweeps and the report go (default: "
                             "results/reproduce-<time>, or results/reproduce-quick-<time>)")
    parser.add_argument("--jobs", type=int, default=-1,
                        help="jobs at once, over all sweeps (default: all cores)")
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
        return _reproduce(args, out, found, list(dict.fromkeys(args.only or included)))


def _reproduce(args: argparse.Namespace, out: Path, found: dict[str, Experiment],
               chosen: list[str]) -> int:
    """Every experiment's sweep into ``out`` (claimed), then the report."""
    if any(p.name != CLAIM for p in out.iterdir()):
        return _fail(f"--out: {out} already exists and is not empty; results are never "
                     f"overwritten")
    from mpq_cli.report.quick import write_marker

    try:  # so that the report of these runs says whether they are quick ones
        write_marker(out, args.quick, chosen)
    except OSError as exc:
        return _fail(f"--out: cannot write into {out}: {exc.strerror or exc}")

    # the costliest first (each file's reproduce.cost), so that the lanes end close together
    names = sorted(chosen, key=lambda n: (-found[n].cost, n))
    cores = args.jobs if args.jobs > 0 else _cores()
    lanes = max(1, min(cores, len(names)))
    per_sweep = max(1, cores // lanes)
    # the threads each job's BLAS and OpenMP may start: the cores over the jobs running at
    # once, as joblib's workers would set them (a variable the user set is kept). Without
    # it, a sweep running its jobs in its own process lets OpenBLAS use every core: too
    # many threads beside the other lanes, and LSPI's weights change in their last bits
    threads = str(max(1, cores // (lanes * per_sweep)))
    env = {**{var: threads for var in THREAD_VARS}, **os.environ}
    failed: list[str] = []
    t0 = time.perf_counter()
    running: dict[str, tuple[subprocess.Popen[str], IO[str], float]] = {}
    try:
        while names or running:
            while names and len(running) < lanes:
                name = names.pop(0)
                cmd = [sys.executable, "-m", "mpq_cli.cli", "run", "-m", f"experiment={name}",
                       f"hydra.sweep.dir={(out / name).resolve()}",
                       f"hydra.launcher.n_jobs={per_sweep}", "logger.progress=off",
                       *(found[name].quick if args.quick else [])]
                print(f"mpq reproduce: {name} ...", flush=True)
                # stderr to a file: a pipe nobody reads while other sweeps run would fill up
                err: IO[str] = tempfile.TemporaryFile("w+")
                proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True,
                                        env=env)
                running[name] = (proc, err, time.perf_counter())
            time.sleep(0.05)
            for name, (proc, err, started) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[name]
                took = time.perf_counter() - started
                err.seek(0)
                if proc.returncode != 0:
                    failed.append(name)
                    last = (err.read().strip().splitlines() or ["(no message)"])[-1]
                    print(f"mpq reproduce: {name} failed after {took:.0f} s: {last}",
                          flush=True)
                else:
                    print(f"mpq reproduce: {name} done in {took:.0f} s", flush=True)
                err.close()
    finally:  # interrupted: the sweeps got the same signal; let them write what they have
        for proc, err, _ in running.values():
            proc.wait()
            err.close()

    from mpq_cli.report.main import NoRunsError, ReportError, ReportResult, build_report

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
        print(f"mpq reproduce: {len(chosen) - len(failed)} experiments in "
              f"{time.perf_counter() - t0:.0f} s; report: {result.path}", flush=True)
        if result.figure_error is not None:  # as mpq report says it, and exits 1
            print(f"mpq reproduce: the figures failed ({result.figure_error}); the tables "
                  f"are written", file=sys.stderr)
    if failed:
        print(f"mpq reproduce: failed: {', '.join(sorted(failed, key=chosen.index))}",
              file=sys.stderr)
    return 1 if failed or result is None or result.figure_error is not None else 0


def _cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
