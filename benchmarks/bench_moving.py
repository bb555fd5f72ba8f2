"""Speed of Q-learning with Moving Prototypes, against a numpy Q-table in the same run.

    python benchmarks/bench_moving.py [--experiences 10800] [--repeats 3] [--seed 0]

Prints experiences per second on the seller grid (101 x 101, one exact max over the 101
actions per experience, capacity 400) for the per-experience call the runner makes, the
compiled batch call (the learner's defaults, and the seller's own setting from
conf/tuning/seller_moving.yaml), and a numpy Q-table fed the same experiences; then the cost per
update at capacity 1,000 vs 100,000, and for 2 to 6 dimensions. Figures are the best of
``--repeats`` runs (the least disturbed by other load on the machine).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from typing import Any

import numpy as np
import yaml
from timing import best_of

from mpq_cli.app import CONF_DIR
from mpq_cli.approx.moving import MovingConfig, MovingPrototypes
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs.seller_market import SellerMarket

ALPHA = 0.5
GAMMA = 0.7


def seller_experiences(n: int, rng: np.random.Generator,
                       market: SellerMarket | None = None) -> tuple[np.ndarray, ...]:
    """Uniform (competitor price, own price) pairs, as Sridharan and Tesauro trained."""
    m = market if market is not None else SellerMarket()
    prices = m.prices()
    s = rng.choice(prices, n)
    a = rng.choice(prices, n)
    s2 = m.myopic_price(a)
    r = m.profit(a, s) + m.profit(a, s2)
    return s.reshape(-1, 1), a.reshape(-1, 1), r, s2.reshape(-1, 1), np.zeros(n, dtype=bool)


def seller_domain() -> Domain:
    return Domain(state=[Dim("competitor_price", 0, 100, 1)], action=[Dim("price", 0, 100, 1)])


def seller_setting() -> dict[str, Any]:
    """The approximator settings of conf/tuning/seller_moving.yaml (what ``env=seller
    approx=moving`` adds to the learner's defaults)."""
    text = (CONF_DIR / "tuning" / "seller_moving.yaml").read_text()
    return dict(yaml.safe_load(text)["approx"])


def run_moving_loop(domain: Domain, cfg: MovingConfig, exp: tuple[np.ndarray, ...]) -> None:
    mp = MovingPrototypes(domain, cfg, alpha=ALPHA, gamma=GAMMA)
    s, a, r, s2, t = exp
    learn = mp.learn
    for k in range(len(r)):
        learn(s[k], a[k], r[k], s2[k], t[k])


def run_moving_batch(domain: Domain, cfg: MovingConfig, exp: tuple[np.ndarray, ...]) -> None:
    MovingPrototypes(domain, cfg, alpha=ALPHA, gamma=GAMMA).learn_batch(*exp)


def run_table(exp: tuple[np.ndarray, ...]) -> None:
    q = np.zeros((101, 101))
    s, a, r, s2, t = exp
    si, ai, s2i = s[:, 0].astype(int), a[:, 0].astype(int), s2[:, 0].astype(int)
    for k in range(len(r)):
        target = r[k] + (0.0 if t[k] else GAMMA * q[s2i[k]].max())
        q[si[k], ai[k]] += ALPHA * (target - q[si[k], ai[k]])


def capacity_rows(domain: Domain, exp: tuple[np.ndarray, ...], repeats: int,
                  target: bool) -> None:
    """Cost per update at capacity 1,000 and 100,000 on the same experiences, and the ratio."""
    n = len(exp[2])
    per = {}
    for capacity in (1_000, 100_000):
        c = MovingConfig(capacity=capacity)
        t = best_of(repeats, lambda c=c: run_moving_batch(domain, c, exp))
        per[capacity] = t / n * 1e6
        mp = MovingPrototypes(domain, c, alpha=ALPHA, gamma=GAMMA)
        mp.learn_batch(*exp)
        print(f"  capacity {capacity:>7,}: {per[capacity]:7.2f} us/update "
              f"({mp.tree.n_prototypes} prototypes held at the end)")
    note = " (target <= 2)" if target else ""
    print(f"  ratio 100,000 / 1,000: {per[100_000] / per[1_000]:.2f}{note}")


def random_experiences(domain: Domain, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Experiences on a d-dimensional grid with a smooth reward, for the dimension sweep."""
    ns = domain.n_state
    hi = np.array([d.n - 1 for d in domain.dims])
    x = rng.integers(0, hi + 1, size=(n, domain.d)).astype(np.float64)
    s, a = x[:, :ns], x[:, ns:]
    s2 = np.clip(s + rng.integers(-1, 2, size=s.shape), 0, hi[:ns])
    r = np.sin(s.sum(axis=1) / 3.0) * 10.0 + a[:, 0]
    return s, a, r, s2, np.zeros(n, dtype=bool)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiences", type=int, default=10_800)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n = args.experiences
    dom = seller_domain()
    exp = seller_experiences(n, rng)
    cfg = MovingConfig(capacity=400)
    # compile (or load the cache) outside the timings
    run_moving_loop(dom, cfg, tuple(e[:50] for e in exp))
    run_moving_batch(dom, cfg, tuple(e[:50] for e in exp))

    # the seller's own setting (conf/tuning/seller_moving.yaml, what env=seller runs)
    seller = seller_setting()
    tuned = MovingConfig(**{**asdict(cfg), **seller})
    run_moving_batch(dom, tuned, tuple(e[:50] for e in exp))

    t_loop = best_of(args.repeats, lambda: run_moving_loop(dom, cfg, exp))
    t_batch = best_of(args.repeats, lambda: run_moving_batch(dom, cfg, exp))
    t_tuned = best_of(args.repeats, lambda: run_moving_batch(dom, tuned, exp))
    t_table = best_of(args.repeats, lambda: run_table(exp))
    mp = MovingPrototypes(dom, cfg, alpha=ALPHA, gamma=GAMMA)
    mp.learn_batch(*exp)
    st = mp.tree.stats
    print(f"seller 101x101, {n} uniform experiences, capacity 400, best of {args.repeats}")
    print(f"  tree after: {mp.tree.n_prototypes} prototypes, {mp.tree.n_leaves} leaves, "
          f"{st['ruptures']} ruptures, {st['merges']} merges "
          f"({st['nonsibling_merges']} non-sibling), {st['fallback_spreads']} capacity fallbacks")
    print(f"  {'learner':<36}{'exp/s':>12}{'vs table':>10}")
    rows = [("moving prototypes, learn() per call", t_loop),
            ("moving prototypes, learn_batch()", t_batch),
            ("  the seller's setting, learn_batch()", t_tuned),
            ("numpy Q-table, per experience", t_table)]
    for name, t in rows:
        print(f"  {name:<36}{n / t:>12,.0f}{t_table / t:>10.2f}")
    print(f"  (the seller's setting: {seller})")

    print("\ncost per update against capacity (seller grid, compiled batch call)")
    capacity_rows(dom, seller_experiences(max(n, 30_000), rng), args.repeats, target=True)
    # The seller grid has 10,201 points, so capacity 100,000 never binds there; with 10-cent
    # prices (1001 x 1001, the thesis's remark in 4.1.6) both capacities fill.
    print("\ncost per update against capacity, 10-cent seller grid (1001 x 1001)")
    fine = Domain(state=[Dim("competitor_price", 0, 100, 0.1)],
                  action=[Dim("price", 0, 100, 0.1)])
    exp_fine = seller_experiences(60_000, rng, SellerMarket(price_step=0.1))
    capacity_rows(fine, exp_fine, args.repeats, target=False)

    print("\ncost per update against dimensions (11 points per dim, 1 action dim, "
          "capacity 2,000, compiled batch call)")
    n_dim = min(n, 5_000)
    for d in range(2, 7):
        dom_d = Domain(state=[Dim(f"s{i}", 0, 10, 1) for i in range(d - 1)],
                       action=[Dim("a", 0, 10, 1)])
        exp_d = random_experiences(dom_d, n_dim, rng)
        c = MovingConfig(capacity=2_000)
        run_moving_batch(dom_d, c, tuple(e[:20] for e in exp_d))
        t = best_of(args.repeats, lambda dom_d=dom_d, c=c, exp_d=exp_d:
                    run_moving_batch(dom_d, c, exp_d))
        print(f"  d = {d}: {t / n_dim * 1e6:8.2f} us/update")


if __name__ == "__main__":
    main()
