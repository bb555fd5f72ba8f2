"""A small real sweep for the report's tests, built once per test session.

``sweep(tmp_path_factory)`` runs (through :func:`mpq_cli.runner.run`, with configs composed
as ``mpq run`` composes them) seller table / Moving Prototypes / batch over seeds 0-2
labelled ``table4_1``, three batch runs labelled ``table4_2``, a pendulum Moving Prototypes x
3 seeds + LSPI pair and a worm run, into one directory under the session's base temporary
directory; a later call (from another test module) finds it there and returns it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

SELLER = ["env=seller", "agent.experiences=300"]
BATCH = ["approx=batch", "approx.batch_size=100", "approx.sweeps=2"]
PENDULUM = ["env=pendulum", "protocol.eval_episodes=2", "protocol.eval_cap=10"]
WORM = ["env=worm", "approx=moving", "agent.experiences=20", "protocol.eval_every=10",
        "protocol.eval_steps=5", "protocol.eval_headings=1", "env.substeps_per_cycle=10"]

#: (run directory under the sweep, overrides, experiment label)
RUNS: list[tuple[str, list[str], str | None]] = [
    *[(f"seller/table4_1/{a}/seed{s}", [*SELLER, f"approx={a}", f"seed={s}"], "table4_1")
      for a in ("table", "moving") for s in range(3)],
    *[(f"seller/table4_1/batch/seed{s}", [*SELLER, *BATCH, f"seed={s}"], "table4_1")
      for s in range(3)],
    *[(f"seller/table4_2/st_100x0/seed{s}", [*SELLER, *BATCH, "approx.min_samples=6",
                                             f"seed={s}"], "table4_2") for s in range(2)],
    ("seller/table4_2/main_150x0/seed0",
     [*SELLER, "approx=batch", "approx.batch_size=150", "approx.sweeps=2", "seed=0"],
     "table4_2"),
    *[(f"pendulum/moving/seed{s}", [*PENDULUM, "approx=moving", "agent.experiences=216",
                                    f"seed={s}"], None) for s in range(3)],
    ("pendulum/lspi/seed0", [*PENDULUM, "approx=lspi", "protocol.thesis_experiences=false",
                            "agent.experiences=300", "seed=0"],
     None),
    ("worm/moving/seed0", [*WORM, "seed=0"], None),
]

_DONE = ".sweep-complete"


def run_all(root: Path, runs: list[tuple[str, list[str], str | None]], job_name: str,
            extra: tuple[str, ...] = ()) -> None:
    """Run each ``(directory, overrides, experiment label)`` into ``root / directory``, with
    configs composed as ``mpq run`` composes them (progress bar off, plus ``extra``)."""
    from hydra import compose, initialize_config_dir

    from mpq_cli.app import CONF_DIR
    from mpq_cli.config import register
    from mpq_cli.runner import run

    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3",
                               job_name=job_name):
        for rel, overrides, label in runs:
            cfg = compose("config", overrides=[*overrides, "logger.progress=off", *extra])
            run(cfg, root / rel, {"experiment": label})


def sweep(tmp_path_factory: Any) -> Path:
    """The sweep's directory (built on the first call of the session)."""
    root = Path(tmp_path_factory.getbasetemp()) / "report_sweep"
    if (root / _DONE).exists():
        return root
    shutil.rmtree(root, ignore_errors=True)
    run_all(root, RUNS, "report_tests", ("logger.writer=inline",))
    (root / _DONE).write_text("")
    return root


def copy_sweep(src: Path, dest: Path) -> Path:
    """A copy of the sweep (without any report in it) to add problems to."""
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("report", _DONE))
    return dest


def summaries(root: Path, prefix: str) -> list[dict[str, Any]]:
    """The summary.json of every run whose directory starts with ``prefix`` (read here with
    json, independently of the report's loader)."""
    return [json.loads(p.read_text()) for p in sorted(root.glob(f"{prefix}*/summary.json"))]


#: the summary.json of a made-up complete seller run (what :func:`write_run` starts from)
RUN: dict[str, Any] = {"env": "seller", "approx": "moving", "seed": 0, "experiences": 300,
                       "tuples_max": 10, "wall_time_s": 0.5, "status": "complete",
                       "experiment": None,
                       "eval": {"profit": 100.0, "fraction_of_best": 0.5, "best_profit": 200.0}}


def write_run(root: Path, rel: str, **summary: Any) -> Path:
    """A made-up run at ``root / rel``: a ``summary.json`` of :data:`RUN` with ``summary``
    over it (written as ``json`` writes it, so a NaN stands as ``NaN``), no log or config."""
    d = root / rel
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({**RUN, **summary}))
    return d
