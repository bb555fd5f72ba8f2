"""Speed of one LSTDQ iteration on 1,902,621 pendulum-shaped samples, against plain numpy.

    python benchmarks/bench_lspi.py [--samples 1902621] [--repeats 3] [--seed 0]

Samples: angle uniform in [-pi/2, pi/2], angular velocity in [-5, 5], actions in {0, 1, 2},
next states a small step away, ~1% terminal; basis: Lagoudakis and Parr's pendulum basis
(k = 10, so 30 weights). Prints the time of the feature computation, of one LSTDQ solve on
those features (greedy next actions for non-zero weights, building A and b, solving), and
of both together (target <= 5 s); then, as a reference in the same run, one plain numpy
``X.T @ X`` on the ``(n, 30)`` block feature matrix, and the ratio. Figures are the best of
``--repeats`` runs.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import best_of_with_result

from mpq_cli.approx.lspi import LSPI, pendulum_basis

TARGET_S = 5.0


def pendulum_samples(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    s = np.column_stack([rng.uniform(-np.pi / 2, np.pi / 2, n), rng.uniform(-5.0, 5.0, n)])
    a = rng.integers(0, 3, n)
    s2 = s + rng.normal(0.0, [0.05, 0.3], (n, 2))
    t = rng.random(n) < 0.01
    r = np.where(t, -1.0, 0.0)
    return s, a, r, s2, t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_902_621)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n = args.samples
    s, a, r, s2, t = pendulum_samples(n, rng)
    lspi = LSPI(pendulum_basis(), n_actions=3, gamma=0.95, epsilon=1e-2, max_iterations=20)
    w = rng.normal(size=lspi.n_actions * lspi.k)  # a non-trivial policy to evaluate

    t_feat, prep = best_of_with_result(args.repeats, lambda: lspi._prepare(s, a, r, s2, t))
    phi, ai, rr, phi2, disc = prep

    def one_iteration() -> np.ndarray:
        na = np.argmax(lspi._q(phi2, w), axis=1)
        return lspi.lstdq_features(phi, ai, rr, phi2, disc, na)

    t_iter, w_new = best_of_with_result(args.repeats, one_iteration)
    assert np.all(np.isfinite(w_new))
    total = t_feat + t_iter

    k, nA = lspi.k, lspi.n_actions
    X = np.zeros((n, nA * k))
    X[np.arange(n)[:, None], ai[:, None] * k + np.arange(k)] = phi
    t_ref, _ = best_of_with_result(args.repeats, lambda: X.T @ X)

    print(f"LSPI one LSTDQ iteration, {n:,} pendulum samples, k = {k}, {nA} actions "
          f"(best of {args.repeats})")
    print(f"  features (s and s'):          {t_feat:8.3f} s")
    print(f"  LSTDQ on features:            {t_iter:8.3f} s")
    print(f"  total:                        {total:8.3f} s   target <= {TARGET_S:g} s  "
          f"{'OK' if total <= TARGET_S else 'MISSED'}")
    print(f"  reference numpy X.T @ X, X = ({n:,}, {nA * k}): {t_ref:8.3f} s")
    print(f"  ratio LSTDQ on features / reference: {t_iter / t_ref:6.2f}")
    print(f"  ratio total / reference:             {total / t_ref:6.2f}")


if __name__ == "__main__":
    main()
