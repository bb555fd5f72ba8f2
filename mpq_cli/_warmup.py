"""Compile every numba kernel that runs use, into numba's on-disk cache (issue 14).

Each kernel is compiled for the argument types of the first call, so this makes the calls
runs make, through the same classes, on tiny problems: the cache then holds exactly the
signatures a run asks for. The build backend (``_build/mpq_backend.py``) runs it while pip
builds the package, so the first ``mpq run`` loads the kernels (about 0.4 s) instead of
compiling them (about 20 s). ``python -m mpq_cli._warmup`` does the same by hand, e.g. after
numba was upgraded (the cache is per numba version, Python version and CPU).

It imports only numpy, numba and gymnasium (for the pendulum's module; skipped without it):
the packages the build backend puts in pip's build environment.
"""

from __future__ import annotations

import numpy as np

__all__ = ["warm_up"]


def warm_up() -> None:
    """One call of each compiled entry point (the public kernels of ``approx._tree`` through
    ``PrototypeTree`` and ``MovingPrototypes``, the table's and the regression tree's batch
    kernels, the pendulum's integrator, its compiled greedy episode and its random-action
    steps, the worm's sub-steps). Loads whatever is cached already."""
    from mpq_cli.approx.batch_tree import RegressionTree
    from mpq_cli.approx.moving import MovingPrototypes
    from mpq_cli.approx.table import QTable
    from mpq_cli.domain import Dim, Domain

    domain = Domain(state=[Dim("s", 0, 8, 1)], action=[Dim("a", 0, 2, 1)])
    rng = np.random.default_rng(0)
    n = 32
    s = rng.integers(0, 9, (n, 1)).astype(np.float64)
    a = rng.integers(0, 3, (n, 1)).astype(np.float64)
    r = rng.normal(size=n)
    s2 = rng.integers(0, 9, (n, 1)).astype(np.float64)
    done = np.zeros(n, dtype=np.bool_)

    # Moving Prototypes: the constructor (allocate's _init_root, the bound q_update), the
    # per-experience and batch updates, the greedy max and the look-ups
    mp = MovingPrototypes(domain)
    for k in range(n):
        mp.learn(s[k], a[k], float(r[k]), s2[k], bool(done[k]))
    mp.learn_block(s, a, r, s2, done)
    mp.greedy(s[0])
    mp.value(s[0], a[0])
    # the tree's own entry points: batch_tree, the capacity report and the demo use them
    tree = mp.tree
    tree.values(np.hstack([s, a]))
    tree.write((1.0, 1.0), 2.0)
    tree.merge_pass()
    _ = tree.thresholds
    tree.check()

    QTable(domain).learn_block(s, a, r, s2, done)
    fitted = RegressionTree.fit(np.hstack([s, a]), r)
    fitted.predict(np.hstack([s, a]))
    fitted.max_over(s, a)

    try:
        from mpq_cli.envs.pendulum import PendulumConfig, PendulumEnv, dynamics, rk4_step
        from mpq_cli.protocols.pendulum import evaluate, pendulum_domain
    except ImportError:  # gymnasium missing: an environment the package is not installed in yet
        return
    cfg = PendulumConfig().physics()
    rk4_step((0.1, 0.0), 10.0, cfg.dt, cfg.substeps, cfg)
    dynamics((0.1, 0.0), 10.0, cfg)
    # the compiled greedy evaluation episode, as the pendulum protocol calls it
    env = PendulumEnv(config=cfg)
    evaluate(MovingPrototypes(pendulum_domain(cfg)), env, np.zeros((1, 2)), [0], 5)
    # the random-action steps of a block, as the pendulum protocol takes them
    env.reset(seed=0)
    env.random_steps(np.random.default_rng(0), 3, 0.2, env.observation())

    # the worm's compiled sub-steps (their module imports no pymunk)
    from mpq_cli.envs import warm_up_worm_kernels

    warm_up_worm_kernels()


if __name__ == "__main__":
    warm_up()
