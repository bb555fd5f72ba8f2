"""Speed of ``mpq report`` over a directory of 100 runs.

    python benchmarks/bench_report.py [--runs 100] [--repeats 3]

Makes six small real runs (seller table / Moving Prototypes / batch labelled table4_1, a
pendulum Moving Prototypes + LSPI pair, a worm run) with ``mpq_cli.runner.run``, copies them
into ``--runs`` run directories with different seeds in ``summary.json`` (and
``config.yaml``), then times ``mpq_cli.report.main.report`` on them, best of ``--repeats``,
against the 10 s target. In the same process it times, as references, json-loading the 100
summaries alone, ``load_runs``, and building and writing the tables without the figures, so
the report's own overhead and the figures' share can be told apart.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import best_of, best_of_with_result  # noqa: E402

from mpq_cli.app import CONF_DIR  # noqa: E402
from mpq_cli.config import register  # noqa: E402
from mpq_cli.report.catalog import build_tables  # noqa: E402
from mpq_cli.report.kit import write_table  # noqa: E402
from mpq_cli.report.main import report  # noqa: E402
from mpq_cli.report.runs import load_runs  # noqa: E402
from mpq_cli.runner import run  # noqa: E402

TARGET_S = 10.0

SELLER = ["env=seller", "agent.experiences=300"]
PENDULUM = ["env=pendulum", "protocol.eval_episodes=2", "protocol.eval_cap=50"]
BASE = {
    "seller_table": ([*SELLER, "approx=table"], "table4_1"),
    "seller_moving": ([*SELLER, "approx=moving"], "table4_1"),
    "seller_batch": ([*SELLER, "approx=batch", "approx.batch_size=100", "approx.sweeps=2"],
                     "table4_1"),
    "pendulum_moving": ([*PENDULUM, "approx=moving", "agent.experiences=216"], None),
    "pendulum_lspi": ([*PENDULUM, "approx=lspi", "protocol.thesis_experiences=false",
                       "agent.experiences=300"], None),
    "worm_moving": (["env=worm", "approx=moving", "agent.experiences=20",
                     "protocol.eval_every=10", "protocol.eval_steps=5",
                     "protocol.eval_headings=1", "env.substeps_per_cycle=10"], None),
}


def make_runs(root: Path, n: int) -> list[Path]:
    """``n`` run directories under ``root/runs``: copies of the six base runs, seeds 0, 1, ..."""
    register()
    base = root / "base"
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="bench"):
        for name, (overrides, label) in BASE.items():
            cfg = compose("config", overrides=[*overrides, "seed=0", "logger.progress=off"])
            run(cfg, base / name, {"experiment": label})
    names = list(BASE)
    dirs = []
    for i in range(n):
        name, seed = names[i % len(names)], i // len(names)
        d = root / "runs" / name / f"seed{seed}"
        shutil.copytree(base / name, d)
        summary = json.loads((d / "summary.json").read_text())
        summary["seed"] = seed
        (d / "summary.json").write_text(json.dumps(summary, indent=2))
        cfg_text = (d / "config.yaml").read_text()
        (d / "config.yaml").write_text(cfg_text.replace("seed: 0\n", f"seed: {seed}\n", 1))
        dirs.append(d)
    return dirs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        dirs = make_runs(Path(tmp), args.runs)
        print(f"made {len(dirs)} run directories in {time.perf_counter() - t0:.1f} s")
        root = Path(tmp) / "runs"
        paths = sorted(root.rglob("summary.json"))

        t_json = best_of(args.repeats, lambda: [json.loads(p.read_text()) for p in paths])
        t_load, (runs, problems) = best_of_with_result(args.repeats, lambda: load_runs(root))
        assert len(runs) == args.runs and not problems, (len(runs), problems)

        def tables_only() -> None:
            tables, _ = build_tables(runs, root)
            for t in tables:
                write_table(t, Path(tmp) / "tables_only")

        t_tables = best_of(args.repeats, tables_only)
        out = Path(tmp) / "report"
        times = []
        for _ in range(args.repeats):
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            report(root, out)
            times.append(time.perf_counter() - t0)
        t_report = min(times)

    print(f"runs: {args.runs}")
    print(f"json-load the {len(paths)} summaries (reference): {t_json * 1e3:8.1f} ms")
    print(f"load_runs (summary.json + config.yaml):     {t_load * 1e3:8.1f} ms")
    print(f"tables: build + write md/tex/csv:           {t_tables * 1e3:8.1f} ms")
    print(f"report() whole (tables + figures + REPORT.md): {t_report:6.2f} s "
          f"(runs: {', '.join(f'{t:.2f}' for t in times)} s)")
    verdict = "OK" if t_report <= TARGET_S else "OVER"
    print(f"target: {TARGET_S:.0f} s for {args.runs} runs -> {verdict} "
          f"({t_report / TARGET_S:.0%} of the target); the figures' share: "
          f"{max(t_report - t_load - t_tables, 0.0):.2f} s")


if __name__ == "__main__":
    main()
