"""Speed of the batch regression tree against scikit-learn's ``DecisionTreeRegressor``.

    python benchmarks/bench_batch_tree.py [--repeats 5] [--seed 0] [--noise 0.01]

Fits :class:`mpq_cli.approx.batch_tree.RegressionTree` and scikit-learn's tree on the same
10,201 samples in the same run: the seller grid (competitor price x own price, 101 x 101) with
y the seller's two-step profit against the myopic competitor (a Q-like surface with a
discontinuity along the diagonal, where undercutting stops paying) plus Gaussian noise.
Both trees are grown fully (``min_samples=2`` / ``min_samples_split=2``, no variance stop), so
they grow the same number of leaves; the thesis setting (``variance_fraction=0.1``) is timed
too. Figures are the best of ``--repeats`` runs. Target: ours <= 3x scikit-learn. Then one
Sridharan-Tesauro batch (10,201 experiences, 10 sweeps) with the constant-leaf learner.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import best_of

from mpq_cli.approx.batch_tree import BatchTreeConfig, BatchTreeLearner, RegressionTree
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs.seller_market import SellerMarket

TARGET = 3.0


def seller_data(rng: np.random.Generator, noise: float) -> tuple[np.ndarray, ...]:
    m = SellerMarket()
    p = m.prices()
    s, a = (g.ravel() for g in np.meshgrid(p, p, indexing="ij"))
    s2 = m.myopic_price(a)
    r = m.profit(a, s) + m.profit(a, s2)
    y = r + rng.normal(0.0, noise * float(np.ptp(r)), r.shape)
    return np.stack([s, a], axis=1).astype(np.float64), y, s, a, r, s2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=0.01, help="noise sd / value range")
    args = ap.parse_args()
    try:
        from sklearn.tree import DecisionTreeRegressor
    except ImportError:  # pragma: no cover
        raise SystemExit("scikit-learn is needed: pip install scikit-learn") from None

    rng = np.random.default_rng(args.seed)
    X, y, s, a, r, s2 = seller_data(rng, args.noise)
    RegressionTree.fit(X[:50], y[:50])  # compile (numba caches on disk)

    ours_full = RegressionTree.fit(X, y, min_samples=2, variance_fraction=0.0)
    sk = DecisionTreeRegressor(min_samples_split=2, random_state=0).fit(X, y)
    t_ours = best_of(args.repeats, lambda: RegressionTree.fit(X, y, 2, 0.0))
    t_sk = best_of(args.repeats, lambda: DecisionTreeRegressor(
        min_samples_split=2, random_state=0).fit(X, y))
    ours_thesis = RegressionTree.fit(X, y, min_samples=2, variance_fraction=0.1)
    t_thesis = best_of(args.repeats, lambda: RegressionTree.fit(X, y, 2, 0.1))
    t_pred = best_of(args.repeats, lambda: ours_full.predict(X))
    t_skpred = best_of(args.repeats, lambda: sk.predict(X))
    same = np.allclose(ours_full.predict(X), sk.predict(X))

    print(f"seller grid 101x101 = {len(y):,} samples in 2-D, noise {args.noise:g} of the "
          f"value range, best of {args.repeats}")
    print(f"  {'fit':<48}{'ms':>9}{'leaves':>8}{'depth':>7}")
    print(f"  {'RegressionTree min_samples=2, variance_fraction=0':<48}{t_ours * 1e3:>9.2f}"
          f"{ours_full.n_leaves:>8}{ours_full.depth:>7}")
    print(f"  {'sklearn DecisionTreeRegressor(min_samples_split=2)':<48}{t_sk * 1e3:>9.2f}"
          f"{sk.get_n_leaves():>8}{sk.get_depth():>7}")
    print(f"  {'RegressionTree min_samples=2, variance_fraction=0.1':<48}{t_thesis * 1e3:>9.2f}"
          f"{ours_thesis.n_leaves:>8}{ours_thesis.depth:>7}")
    ratio = t_ours / t_sk
    verdict = "OK" if ratio <= TARGET else "OVER TARGET"
    print(f"  ratio ours / sklearn (full trees): {ratio:.2f}x (target <= {TARGET:g}x) {verdict}; "
          f"ours is {t_sk / t_ours:.1f}x as fast (split-finding by histograms over the grid's "
          f"values)")
    print(f"  predict 10,201 rows: ours {t_pred * 1e3:.2f} ms, sklearn {t_skpred * 1e3:.2f} ms; "
          f"same predictions: {same}")

    domain = Domain(state=[Dim("competitor_price", 0, 100, 1)], action=[Dim("price", 0, 100, 1)])
    cfg = BatchTreeConfig(batch_size=len(r), sweeps=10)

    def one_batch() -> BatchTreeLearner:
        learner = BatchTreeLearner(domain, cfg, alpha=0.5, gamma=0.7)
        for k in range(len(r)):
            learner.learn([s[k]], [a[k]], float(r[k]), [s2[k]], False)
        return learner

    learner = one_batch()
    t_batch = best_of(min(args.repeats, 3), one_batch)
    print(f"\none batch of {len(r):,} experiences, 10 sweeps (constant leaves): "
          f"{t_batch:.2f} s; T1 {learner.t1.n_leaves} leaves, tuples max {learner.tuples_peak:,}")


if __name__ == "__main__":
    main()
