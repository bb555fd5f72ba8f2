"""Speed of the pendulum environment's step, against a trivial gymnasium env in the same run.

    python benchmarks/bench_pendulum.py [--steps 100000] [--repeats 3] [--seed 0]

Times ``--steps`` calls of ``PendulumEnv.step`` with uniformly random actions (drawn up front,
so the sampling is not timed), resetting on termination, with the default config (noise
10 N, RK4 with the default sub-steps). The reference is the same number of ``step`` calls
(and the same resets) on a minimal ``gymnasium.Env`` that returns constants: the floor set
by Python's call and tuple overhead. Prints both rates, their ratio and the target
(>= 20,000 steps/s). Figures are the best of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse

import gymnasium
import numpy as np
from gymnasium import spaces
from timing import best_of

from mpq_cli.envs.pendulum import PendulumEnv

TARGET_STEPS_PER_S = 20_000


class ConstantEnv(gymnasium.Env):
    """The cheapest honest env: a Box(2,) observation returned from a preallocated array."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
        self.action_space = spaces.Discrete(3)
        self._obs = np.zeros(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs, {}

    def step(self, action):
        return self._obs, 0.0, False, False, {}


def drive(env: gymnasium.Env, actions: list[int], seed: int) -> None:
    env.reset(seed=seed)
    step, reset = env.step, env.reset
    for a in actions:
        if step(a)[2]:
            reset()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    actions = np.random.default_rng(args.seed).integers(0, 3, args.steps).tolist()

    env = PendulumEnv()
    ref = ConstantEnv()
    t_env = best_of(args.repeats, lambda: drive(env, actions, args.seed))
    t_ref = best_of(args.repeats, lambda: drive(ref, actions, args.seed))
    rate_env, rate_ref = args.steps / t_env, args.steps / t_ref
    print(f"pendulum (substeps={env.config.substeps}, noise={env.config.noise} N): "
          f"{rate_env:,.0f} steps/s over {args.steps:,} steps")
    print(f"reference (constant gymnasium.Env):      {rate_ref:,.0f} steps/s")
    print(f"ratio pendulum / reference: {rate_env / rate_ref:.3f}")
    verdict = "met" if rate_env >= TARGET_STEPS_PER_S else "NOT met"
    print(f"target >= {TARGET_STEPS_PER_S:,} steps/s: {verdict}")


if __name__ == "__main__":
    main()
