"""Speed of the swimming worm environment, against a bare pymunk space in the same run.

    python benchmarks/bench_worm.py [--steps 2000] [--repeats 3] [--seed 0]

Prints learning steps per second of ``WormEnv`` (default config, random actions; one step is
one gait cycle of ``substeps_per_cycle`` physics sub-steps) against the thesis's budget of
25,000 steps in 2 minutes (about 210 steps/s), and as a reference a bare pymunk space with
the same four bodies and three pivot joints stepped the same number of sub-steps, with no
drag and no muscles: the ratio is the cost of the worm's drag and servos. ``WormEnv`` runs
its sub-steps compiled (``worm_cycles``); the line "pymunk-API sub-steps" times the same
steps through the sub-step it falls back to when its check at first use fails
(``WormEnv._substep``, the same results to the bit). Figures are the best of ``--repeats``
runs.
"""

from __future__ import annotations

import argparse

import numpy as np
import pymunk
from timing import best_of

from mpq_cli.envs.worm import WormEnv

THESIS_STEPS_PER_S = 25_000 / 120.0


def run_env(steps: int, seed: int, compiled: bool = True) -> None:
    env = WormEnv()
    env._compiled = env._compiled and compiled
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, steps)
    for a in actions:
        env.step(int(a))


def run_bare(substeps: int, dt: float) -> None:
    space = pymunk.Space()
    space.gravity = (0.0, 0.0)
    bodies = []
    for i in range(4):
        body = pymunk.Body(1.0, 1.0 / 12.0)
        body.position = (1.5 - i, 0.0)
        body.angular_velocity = 0.1 * (i + 1)
        bodies.append(body)
        space.add(body)
    for a, b in zip(bodies[:-1], bodies[1:], strict=True):
        space.add(pymunk.PivotJoint(a, b, (-0.5, 0.0), (0.5, 0.0)))
    for _ in range(substeps):
        space.step(dt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    cfg = WormEnv().config
    n = cfg.substeps_per_cycle * cfg.cycles_per_step
    dt = cfg.cycle_period / cfg.substeps_per_cycle
    t_env = best_of(args.repeats, lambda: run_env(args.steps, args.seed))
    t_python = best_of(args.repeats, lambda: run_env(args.steps, args.seed, compiled=False))
    t_bare = best_of(args.repeats, lambda: run_bare(args.steps * n, dt))
    env_sps = args.steps / t_env
    python_sps = args.steps / t_python
    bare_sps = args.steps / t_bare
    print(f"physics sub-steps per cycle: {cfg.substeps_per_cycle} "
          f"(dt = {dt:g} s, {cfg.cycles_per_step} cycle(s) per step)")
    print(f"WormEnv:            {env_sps:9.0f} steps/s ({env_sps * n:,.0f} sub-steps/s, "
          f"{1e6 / env_sps:.1f} us a step)")
    print(f"  pymunk-API sub-steps: {python_sps:5.0f} steps/s ({1e6 / python_sps:.1f} us a step; "
          f"compiled {env_sps / python_sps:.1f}x faster)")
    print(f"bare pymunk space:  {bare_sps:9.0f} steps/s ({bare_sps * n:,.0f} sub-steps/s)")
    print(f"ratio bare / env:   {bare_sps / env_sps:9.1f}x")
    verdict = "meets" if env_sps >= THESIS_STEPS_PER_S else "MISSES"
    print(f"target (25,000 steps in 2 min): {THESIS_STEPS_PER_S:.0f} steps/s -> {verdict} "
          f"({env_sps / THESIS_STEPS_PER_S:.1f}x); 25,000 steps take {25_000 / env_sps:.0f} s")


if __name__ == "__main__":
    main()
