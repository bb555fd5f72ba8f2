"""Speed of whole ``mpq run`` jobs, each beside a reference measured in the same process.

    python benchmarks/bench_whole_runs.py [--repeats 3] [--experiences 108000]

- **Seller** (issue 14): ``mpq run env=seller approx=table|moving agent.experiences=108000``
  with full logging (every experience on /experience), composed as the command composes it
  and run by ``mpq_cli.runner.run`` into a temporary directory. The reference is a plain
  Python loop that updates a numpy Q-table with the same experiences, read back from the
  table run's own ``run.mcap``. Targets: the table run within 5x of the loop, Moving
  Prototypes within 8x.
- **The pendulum's main job** (``mpq run env=pendulum approx=moving``, the README's first
  command, full logging). The reference is the environment alone: as many
  ``PendulumEnv.step`` calls as the run made (its learning experiences and every greedy
  evaluation step), with a fixed action, so the ratio is what the learner, the protocol and
  the log add on top of the simulation.

Times are the runs' own ``wall_time_s`` (the protocol loop, evaluations included; set-up
and file closing are not), best of ``--repeats``, the runs interleaved with their
references so that other load on the machine hits both alike.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from hydra import compose, initialize_config_dir
from mcap.reader import make_reader

from mpq_cli.app import CONF_DIR
from mpq_cli.config import register
from mpq_cli.envs.pendulum import PendulumEnv
from mpq_cli.log import TOPIC_EXPERIENCE
from mpq_cli.runner import run

TARGETS = {"table": 5.0, "moving": 8.0}
"""The largest acceptable run time over the plain loop's, per approximator (issue 14)."""


def whole_run(overrides: list[str]) -> tuple[dict[str, Any], list[dict[str, Any]], Any]:
    """Run the composed job into a temporary directory: its summary, its /experience
    messages and its config."""
    cfg = compose("config", overrides=overrides)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        summary = run(cfg, out)
        with open(out / "run.mcap", "rb") as f:
            rows = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages()
                    if ch.topic == TOPIC_EXPERIENCE]
    return summary, rows, cfg


def numpy_table_loop(rows: list[dict[str, Any]], alpha: float, gamma: float) -> float:
    """Seconds for a plain Python loop of Q-learning updates on a 101 x 101 numpy table over
    ``rows`` (indices precomputed, outside the timing)."""
    s = np.array([round(r["s"][0]) for r in rows])
    a = np.array([round(r["a"][0]) for r in rows])
    s2 = np.array([round(r["s_next"][0]) for r in rows])
    rew = np.array([r["r"] for r in rows])
    q = np.zeros((101, 101))
    t0 = time.perf_counter()
    for k in range(len(rew)):
        i, j = s[k], a[k]
        q[i, j] += alpha * (rew[k] + gamma * q[s2[k]].max() - q[i, j])
    return time.perf_counter() - t0


def environment_alone(steps: int, preset: str) -> float:
    """Seconds for ``steps`` pendulum steps with a fixed action (restarting after a fall)."""
    env = PendulumEnv(experiment=preset)
    env.reset(seed=0, options={"state": [0.0, 0.0]})
    t0 = time.perf_counter()
    for _ in range(steps):
        if env.step(1)[2]:
            env.reset(options={"state": [0.0, 0.0]})
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--experiences", type=int, default=108_000)
    args = ap.parse_args()
    register()
    n = args.experiences
    seller = {name: ["env=seller", f"approx={name}", f"agent.experiences={n}",
                     "logger.every=1", "logger.progress=off"] for name in TARGETS}
    pendulum = ["env=pendulum", "approx=moving", "logger.progress=off"]
    best: dict[str, float] = {}
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        for overrides in (*seller.values(), pendulum):  # warm-up: numba's cache, imports
            whole_run(overrides)
        loop = float("inf")
        pend_summary: dict[str, Any] = {}
        env_alone = float("inf")
        for _ in range(args.repeats):
            for name, overrides in seller.items():
                summary, rows, cfg = whole_run(overrides)
                best[name] = min(best.get(name, float("inf")), summary["wall_time_s"])
                if name == "table":
                    assert len(rows) == n, len(rows)
                    loop = min(loop, numpy_table_loop(rows, cfg.agent.alpha, cfg.agent.gamma))
            pend_summary, _, pend_cfg = whole_run(pendulum)
            best["pendulum"] = min(best.get("pendulum", float("inf")),
                                   pend_summary["wall_time_s"])
            episodes = pend_cfg.protocol.eval_episodes  # balance_steps is their mean
            steps = pend_summary["experiences"] + sum(
                round(h["balance_steps"] * episodes) for h in pend_summary["history"])
            env_alone = min(env_alone, environment_alone(steps, pend_cfg.env.preset))
    print(f"whole runs, best of {args.repeats} (in-run wall_time_s):")
    print(f"  reference: plain Python loop on a numpy Q-table, the table run's {n:,} "
          f"experiences: {loop:.3f} s ({n / loop:,.0f} exp/s)")
    for name, bar in TARGETS.items():
        ratio = best[name] / loop
        print(f"  mpq run env=seller approx={name} agent.experiences={n} (full logging): "
              f"{best[name]:.3f} s ({n / best[name]:,.0f} exp/s), {ratio:.2f}x the loop "
              f"(target <= {bar:.0f}x: {'met' if ratio <= bar else 'NOT met'})")
    print(f"  mpq run env=pendulum approx=moving: {best['pendulum']:.3f} s in-run, "
          f"{pend_summary['experiences']:,} experiences and {steps:,} environment steps; "
          f"the environment alone {env_alone:.3f} s ({best['pendulum'] / env_alone:.2f}x)")


if __name__ == "__main__":
    main()
