"""The seller protocol (README "Protocols", docs/decisions.md D23): learn Q over
(competitor price, own price) from experiences the market generates, then judge the greedy
policy's profit against the myopic store."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.envs.seller import SellerEnv, best_profit
from mpq_cli.protocols.base import NullRecorder, Outcome, Recorder, action_index

SAMPLINGS = ("uniform", "sweep", "price_sweep", "online")
"""The seller protocol's ways of choosing experiences (``protocol.sampling``)."""


@dataclass
class SellerProtocolConfig:
    """Settings of the seller protocol (``protocol.*`` for ``env=seller``)."""

    experiences: int = 10_800
    """Learning experiences to feed the approximator (the thesis: 10,800)."""
    sampling: str = "uniform"  # Literal is not an OmegaConf type; checked below
    """How experiences are chosen: "uniform" draws (competitor price, own price) uniformly
    over the grid (Sridharan-Tesauro); "sweep" visits every grid pair in order (competitor
    price outer, own price inner), repeated until ``experiences`` are used; "price_sweep"
    visits every pair once with the own price outer and the competitor's inner, both
    ascending (one reading of the thesis's protocol, and an order-sensitive test of on-line
    learning), then draws uniformly until ``experiences`` are used; "online" follows one
    trajectory from ``eval_start`` with prices chosen by the explorer."""
    eval_steps: int = 300
    """Steps of the greedy policy's evaluation against the myopic store."""
    eval_start: float = 100.0
    """The competitor's price at the start of the evaluation (and of "online" sampling)."""

    def __post_init__(self) -> None:
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {', '.join(map(repr, SAMPLINGS))}, "
                             f"got {self.sampling!r}")
        if self.experiences < 0 or self.eval_steps < 1:
            raise ValueError("experiences must be >= 0 and eval_steps >= 1")


def _greedy_index(approx: Approximator, price: float) -> int:
    action, _ = approx.greedy([price])
    return action_index(approx.domain.action[0], action[0])


def evaluate_seller(approx: Approximator, env: SellerEnv,
                    cfg: SellerProtocolConfig) -> dict[str, Any]:
    """The greedy policy's total profit over ``eval_steps`` from ``eval_start``, and that as
    a fraction of the best achievable (finite-horizon DP on the known model).

    The profit is the expected one (random buyers at their expectation), computed on the
    market model, so judging a policy is deterministic and leaves the environment, and its
    random stream, untouched."""
    m = env.market
    s = env.snap(cfg.eval_start)
    profit = 0.0
    for _ in range(cfg.eval_steps):
        own = float(env.prices[_greedy_index(approx, s)])
        reply = float(m.myopic_price(own))
        profit += float(m.profit(own, s) + m.profit(own, reply))
        s = reply
    best = best_profit(env.market, cfg.eval_start, cfg.eval_steps)
    fraction = profit / best if best != 0 else float("nan")
    return {"profit": profit, "fraction_of_best": fraction, "best_profit": best}


def run_seller(approx: Approximator, env: SellerEnv, cfg: SellerProtocolConfig,
               rng: np.random.Generator, explorer: Explorer, recorder: Recorder | None = None,
               eval_every: int = 0) -> Outcome:
    """Feed ``cfg.experiences`` experiences to ``approx`` and evaluate its greedy policy:
    every ``eval_every`` experiences (if > 0) and at the end (``approx.finish()`` first).

    ``rng`` draws the "uniform" pairs; ``explorer`` chooses the prices of "online" sampling
    (the other modes do not use it)."""
    rec: Recorder = recorder if recorder is not None else NullRecorder()
    prices = env.prices
    n = len(prices)
    if eval_every < 0:
        raise ValueError(f"eval_every must be >= 0, got {eval_every}")
    history: list[dict[str, Any]] = []

    def evaluate(index: int) -> dict[str, Any]:
        rec.evaluating(index)
        approx.finish()
        results = evaluate_seller(approx, env, cfg)
        rec.evaluation(index, results)
        history.append({"index": index, **results})
        return results

    online_state = 0.0
    if cfg.sampling == "online":
        obs, _ = env.reset(options={"price": cfg.eval_start})
        online_state = float(obs[0])

    for i in range(cfg.experiences):
        if cfg.sampling == "online":
            s = online_state
            a_idx = explorer.choose(approx, [s], i)
        else:
            if cfg.sampling == "sweep":
                s_idx, a_idx = divmod(i % (n * n), n)
            elif cfg.sampling == "price_sweep" and i < n * n:
                a_idx, s_idx = divmod(i, n)
            else:  # uniform, and price_sweep once every pair has been visited
                s_idx, a_idx = int(rng.integers(n)), int(rng.integers(n))
            s = float(prices[s_idx])
            env.reset(options={"price": s})
        obs, r, _, _, _ = env.step(a_idx)
        s_next = float(obs[0])
        a = float(prices[a_idx])
        update = approx.learn([s], [a], float(r), [s_next], False)
        rec.experience(i, 0, np.array([s]), np.array([a]), float(r), np.array([s_next]),
                       False, update)
        online_state = s_next
        done = i + 1
        if eval_every > 0 and done % eval_every == 0 and done < cfg.experiences:
            evaluate(done)

    final = evaluate(cfg.experiences)
    return Outcome(experiences=cfg.experiences, eval=final, history=history)
