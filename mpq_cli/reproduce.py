"""``mpq reproduce``: every thesis experiment in ``experiments/``, then the report.

Each experiment runs as its own ``mpq run -m experiment=<name>`` sweep (joblib, all cores by
default) into ``OUT/<name>/``, and ``mpq report OUT`` follows. ``--quick`` shrinks every
experiment (fewer seeds, the small pendulum, short budgets) so that the whole loop runs in
about a minute; the test suite exercises it. A failed sweep is reported and the others
still run; the report then lists what is missing.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["EXPERIMENTS", "QUICK", "reproduce_main"]

EXPERIMENTS = ("table4_1", "table4_2", "table4_2_grid", "pendulum", "pendulum_lspi", "worm",
               "capacity", "capacity_table", "capacity_pendulum")
"""The experiment files ``mpq reproduce`` runs, in order."""

QUICK: dict[str, list[str]] = {
    "table4_1": ["seed=0,1", "agent.experiences=600"],
    "table4_2": ["+batch_setting=b441_x46", "approx.extra_iterations=1", "approx.sweeps=2",
                 "approx.min_samples=2,6", "seed=0,1"],
    "table4_2_grid": ["+batch_setting=b441_x46", "approx.extra_iterations=1",
                      "approx.sweeps=2", "approx.min_samples=2,6"],
    "pendulum": ["env.preset=small", "seed=0,1", "agent.experiences=216",
                 "protocol.eval_episodes=2", "protocol.eval_cap=100"],
    "pendulum_lspi": ["env.preset=small", "seed=0", "protocol.eval_episodes=2",
                      "protocol.eval_cap=100"],
    "worm": ["seed=0", "agent.experiences=200", "protocol.eval_every=100",
             "protocol.eval_steps=10", "protocol.eval_headings=1", "env.substeps_per_cycle=10",
             "protocol.reference_cycles=1"],
    "capacity": ["approx.capacity=20,60", "seed=0,1", "agent.experiences=300"],
    "capacity_table": ["seed=0", "agent.experiences=300"],
    "capacity_pendulum": ["env.preset=small", "approx.capacity=20,100", "seed=0",
                          "agent.experiences=216", "protocol.eval_episodes=2",
                          "protocol.eval_cap=100"],
}
"""Overrides that make each experiment small (``--quick``)."""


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
                        help="parallel jobs per sweep (joblib; default: all cores)")
    parser.add_argument("--only", nargs="+", choices=EXPERIMENTS, metavar="NAME",
                        help=f"run only these experiments ({', '.join(EXPERIMENTS)})")
    args = parser.parse_args(list(sys.argv[2:] if argv is None else argv))
    if args.jobs == 0 or args.jobs < -1:
        return _fail(f"--jobs must be -1 (all cores) or >= 1, got {args.jobs}")
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    out = Path(args.out) if args.out else Path("results") / (
        f"reproduce-quick-{stamp}" if args.quick else f"reproduce-{stamp}")
    if out.exists() and any(out.iterdir()):
        return _fail(f"{out} already exists and is not empty; results are never overwritten")
    out.mkdir(parents=True, exist_ok=True)

    failed: list[str] = []
    t0 = time.perf_counter()
    for name in args.only or EXPERIMENTS:
        cmd = [sys.executable, "-m", "mpq_cli.cli", "run", "-m", f"experiment={name}",
               f"hydra.sweep.dir={(out / name).resolve()}", f"hydra.launcher.n_jobs={args.jobs}",
               "logger.progress=off", *(QUICK[name] if args.quick else [])]
        t = time.perf_counter()
        print(f"mpq reproduce: {name} ...", flush=True)
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        took = time.perf_counter() - t
        if proc.returncode != 0:
            failed.append(name)
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
            print(f"mpq reproduce: {name} failed after {took:.0f} s: {last}", flush=True)
        else:
            print(f"mpq reproduce: {name} done in {took:.0f} s", flush=True)

    from mpq_cli.report.main import report

    report_path = report(out, out / "report")
    total = time.perf_counter() - t0
    print(f"mpq reproduce: {len(args.only or EXPERIMENTS) - len(failed)} experiments in "
          f"{total:.0f} s; report: {report_path}", flush=True)
    if failed:
        print(f"mpq reproduce: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
