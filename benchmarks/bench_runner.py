"""Speed of a whole ``mpq run``: seller with Moving Prototypes, 10,800 experiences.

    python benchmarks/bench_runner.py [--repeats 5] [--env seller] [--approx moving]

Composes the run's config exactly as ``mpq run env=seller approx=moving`` does and calls
``mpq_cli.runner.run`` into a fresh temporary directory, three ways:
- full logging (``logger.every=1``: every experience on /experience, stats every 100),
  written by the helper process (the default, ``logger.writer=process``) and inline;
- logging off (``logger=off``: no run.mcap; summary.json, config.yaml and run.log only);
- the bare protocol: the same approximator, environment and protocol with no recorder.
The run's own ``wall_time_s`` (the protocol loop, evaluation included) and the whole call
(set-up, files) are reported, best of ``--repeats``. Targets: the full-logging run under
5 s (the thesis took 10 minutes) and logging overhead (full / off) at most 1.20.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir

from mpq_cli.agent import Explorer
from mpq_cli.app import CONF_DIR
from mpq_cli.config import register, validate
from mpq_cli.protocols.base import NullRecorder
from mpq_cli.runner import _run_protocol, build, run

TARGET_S = 5.0
TARGET_OVERHEAD = 1.20


def timed_run(overrides: list[str], repeats: int) -> tuple[float, float, dict]:
    """Best ``wall_time_s`` and best whole-call time over ``repeats`` runs, last summary."""
    cfg = compose("config", overrides=overrides)
    walls, calls, summary = [], [], {}
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            summary = run(cfg, Path(tmp) / "run")
            calls.append(time.perf_counter() - t0)
            walls.append(summary["wall_time_s"])
    return min(walls), min(calls), summary


def bare(overrides: list[str], repeats: int) -> float:
    cfg = compose("config", overrides=overrides)
    best = float("inf")
    for _ in range(repeats):
        s = validate(cfg)
        b = build(s)
        rng = np.random.default_rng(s.seed)
        explorer = Explorer(s.agent.exploration, np.random.default_rng([s.seed, 1]))

        t0 = time.perf_counter()
        _run_protocol(s, b, rng, explorer, NullRecorder())  # type: ignore[arg-type]
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--env", default="seller")
    ap.add_argument("--approx", default="moving")
    args = ap.parse_args()
    register()
    base = [f"env={args.env}", f"approx={args.approx}", "logger.progress=off"]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        timed_run(base, 1)  # warm-up: numba's cache, imports
        # interleaved, so a burst of other load on the machine hits both alike
        full, inline, off, bares = [], [], [], []
        for _ in range(args.repeats):
            full.append(timed_run(base + ["logger.every=1"], 1))
            inline.append(timed_run(base + ["logger.every=1", "logger.writer=inline"], 1))
            off.append(timed_run(base + ["logger=off"], 1))
            bares.append(bare(base, 1))
        full_wall, full_call = min(f[0] for f in full), min(f[1] for f in full)
        in_wall, in_call = min(f[0] for f in inline), min(f[1] for f in inline)
        off_wall, off_call = min(f[0] for f in off), min(f[1] for f in off)
        bare_s, summary = min(bares), full[-1][2]
    n = summary["experiences"]
    print(f"{args.env} x {args.approx}, {n} experiences, best of {args.repeats}:")
    print(f"  full logging (every=1): run {full_wall:.3f} s, whole call {full_call:.3f} s "
          f"({n / full_wall:,.0f} exp/s)   target < {TARGET_S:.0f} s")
    print(f"  same, writer inline   : run {in_wall:.3f} s, whole call {in_call:.3f} s")
    print(f"  logging off           : run {off_wall:.3f} s, whole call {off_call:.3f} s")
    print(f"  bare protocol         : {bare_s:.3f} s (no recorder at all)")
    print(f"  logging overhead full/off: {full_wall / off_wall:.3f}x (whole call "
          f"{full_call / off_call:.3f}x)   target <= {TARGET_OVERHEAD:.2f}x")
    print(f"  inline writer overhead: {in_wall / off_wall:.3f}x (whole call "
          f"{in_call / off_call:.3f}x)")
    print(f"  recorder overhead off/bare: {off_wall / bare_s:.3f}x")


if __name__ == "__main__":
    main()
