"""The seller in a price war (thesis 4.1; Kephart and Tesauro's two-store market)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mpq_cli.approx.base import check_memory
from mpq_cli.constraints import Constraint, FieldError, Interval, Options, check
from mpq_cli.domain import Dim, Domain, on_grid
from mpq_cli.envs._config import with_overrides
from mpq_cli.envs.seller_market import SellerMarket


@dataclass
class SellerConfig:
    """Settings of the market (``env=seller``); every field is also a ``SellerEnv`` keyword.
    The market's fields mirror ``SellerMarket``'s, which stays frozen: it keys the cached
    reward tables."""

    shoppers: int = 90
    """Buyers who always buy from the cheaper store."""
    random_buyers_count: int = 10
    """Buyers who pick a store at random."""
    cost: float = 0.0
    """The seller's unit cost ($)."""
    max_price: float = 100.0
    """The highest price above cost ($): prices run over cost + 0 .. cost + max_price in
    steps of price_step (``SellerMarket.prices``)."""
    price_step: float = 1.0
    """The price grid's step ($): 1 is the thesis's 101 x 101 grid."""
    random_buyers: str = "expected"  # Literal is not an OmegaConf type; checked below
    """"expected": random buyers at their expectation (deterministic rewards, as the
    thesis's profit formula); "sampled": a binomial draw each step."""
    start_price: float | None = 100.0
    """The competitor's price at reset (the thesis's evaluation starts at 100); None draws
    it uniformly. The protocols set every start themselves."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "shoppers": Interval(int, 0), "random_buyers_count": Interval(int, 0),
        "cost": Interval(float), "max_price": Interval(float, 0, closed="neither"),
        "price_step": Interval(float, 0, closed="neither"),
        "random_buyers": Options(("expected", "sampled")),
        "start_price": Interval(float, none=True)}

    def __post_init__(self) -> None:
        check(self)
        if not self.max_price > self.price_step:
            raise FieldError("max_price", f"must be > price_step ({self.price_step:g}), "
                                          f"got {self.max_price:g}")
        if not on_grid(self.max_price, 0.0, self.price_step):
            raise FieldError("price_step", f"must divide max_price ({self.max_price:g}) into "
                                           f"whole steps, got {self.price_step:g} "
                                           f"({self.max_price / self.price_step:.6g} steps)")

    def grid_text(self) -> str:
        """The price grid in the user's units and keys, for a message."""
        return (f"{self.cost:g} .. {self.cost + self.max_price:g} in steps of "
                f"{self.price_step:g} (env.cost, env.max_price, env.price_step)")


def check_price(key: str, price: float, cfg: SellerConfig) -> None:
    """FieldError naming ``key`` unless ``price`` is a price of ``cfg``'s grid: the one check
    of every setting that names a price (``env.start_price``, ``protocol.eval_start``)."""
    if not (cfg.cost <= price <= cfg.cost + cfg.max_price
            and on_grid(price, cfg.cost, cfg.price_step)):
        raise FieldError(key, f"{price:g} is not a price of the grid {cfg.grid_text()}")


class SellerEnv(gym.Env):
    """## Description

    Two stores sell the same product, bought at cost C, to 100 buyers each period: the
    shoppers buy from the cheaper store (a tie splits them evenly), the random buyers pick
    either store. The competitor is *myopic*: it sets the price that maximises its immediate
    profit against the learner's current price (ties to the higher price). The stores move
    in turn; one step is the learner's move and the competitor's reply (thesis 4.1.1,
    docs/decisions.md D23).

    ## Observation space

    `Box([C], [C + max_price], (1,), float64)`: the competitor's current price.

    ## Action space

    `Discrete(n_prices)`: the learner's price index; the price is `C + price_step * index`.

    ## Reward

    The learner's profit over the period: at its new price `a` against the competitor's
    price `s`, plus at `a` against the competitor's reply `s'`. With
    `random_buyers="sampled"` the random buyers of each half are drawn (binomial, p = 1/2)
    instead of counted at their expectation.

    ## Starting state and episode end

    The competitor starts at `start_price` (the thesis's evaluation starts at 100), or at a
    uniformly drawn price when `start_price` is None, or at `options={"price": p}`. The
    market never ends; the registration truncates at 300 steps (the thesis's evaluation).

    ## Arguments

    A whole `config=SellerConfig(...)`, or any of its fields as a keyword.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, config: SellerConfig | None = None, **overrides: Any) -> None:
        cfg = with_overrides(config if config is not None else SellerConfig(), overrides,
                             "SellerEnv")
        self.config = cfg
        self.market = SellerMarket(shoppers=cfg.shoppers, random_buyers=cfg.random_buyers_count,
                                   cost=cfg.cost, max_price=cfg.max_price,
                                   price_step=cfg.price_step)
        self.random_buyers = cfg.random_buyers
        self.prices = self.market.prices()
        self.start_price = cfg.start_price  # checked where it is read: reset()
        self.observation_space = spaces.Box(self.prices[:1].copy(), self.prices[-1:].copy(),
                                            shape=(1,), dtype=np.float64)
        self.action_space = spaces.Discrete(len(self.prices))
        self._price = float(self.prices[-1])
        self._index = len(self.prices) - 1  # the grid index of _price
        # the competitor's replies and the expected rewards, from the market's tables: the
        # numbers step() would compute, to the bit, without numpy's cost on scalars
        n = len(self.prices)  # the table and its two terms while it is made: 3 n^2 floats
        check_memory("price_step", f"price_step {cfg.price_step:g} makes {n:,} prices, whose "
                     f"table of expected rewards ({n:,} x {n:,})", 3 * 8 * n * n,
                     "choose a larger price_step")
        self._rewards, self._reply = expected_rewards(self.market)

    def myopic_price(self, learner_price: float) -> float:
        """The competitor's reply to ``learner_price``."""
        return float(self.market.myopic_price(learner_price))

    def _profit(self, own: float, other: float) -> float:
        if self.random_buyers == "expected":
            return float(self.market.profit(own, other))
        m = self.market
        share = 1.0 if own < other else (0.5 if own == other else 0.0)
        buyers = m.shoppers * share + self.np_random.binomial(m.random_buyers, 0.5)
        return (own - m.cost) * buyers

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and "price" in options:
            self._index = self.snap_index(float(options["price"]))
        elif self.start_price is None:
            self._index = self.snap_index(float(self.np_random.choice(self.prices)))
        else:  # mpq run's protocols always give the price, so only here is it read
            check_price("start_price", self.start_price, self.config)
            self._index = self.snap_index(self.start_price)
        self._price = float(self.prices[self._index])
        return np.array([self._price]), {"competitor_price": self._price}

    def snap_index(self, price: float) -> int:
        """The index of the grid price nearest ``price``."""
        return int(np.argmin(np.abs(self.prices - price)))

    def snap(self, price: float) -> float:
        """The grid price nearest ``price``."""
        return float(self.prices[self.snap_index(price)])

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = int(action)
        own = float(self.prices[a])
        before = self._price
        reply_index = int(self._reply[a])  # myopic_price(own)'s index
        reply = float(self.prices[reply_index])
        if self.random_buyers == "expected":
            reward = float(self._rewards[self._index, a])
        else:
            reward = self._profit(own, before) + self._profit(own, reply)
        self._price, self._index = reply, reply_index
        info = {"price": own, "competitor_price": reply, "previous_competitor_price": before}
        return np.array([reply]), reward, False, False, info


@functools.lru_cache(maxsize=8)
def expected_rewards(market: SellerMarket) -> tuple[np.ndarray, np.ndarray]:
    """``R[s, a]``, the expected reward of price index ``a`` against competitor index ``s``,
    and ``nxt[a]``, the index of the competitor's reply to ``a``: the same numbers as
    ``SellerEnv.step`` (with expected random buyers) gives, to the bit. Read-only arrays,
    made once per market, since a run's evaluations and experiences all look them up."""
    p = market.prices()
    reply = market.myopic_price(p)
    nxt = np.rint((reply - p[0]) / market.price_step).astype(int)
    rewards = market.profit(p[None, :], p[:, None]) + market.profit(p[None, :], reply[None, :])
    rewards.setflags(write=False)
    nxt.setflags(write=False)
    return rewards, nxt


def optimal_q(market: SellerMarket, gamma: float, tol: float = 1e-9,
              max_iterations: int = 100_000) -> np.ndarray:
    """The optimal discounted ``Q[s, a]`` of the known model, by value iteration."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1) for an infinite horizon, got {gamma}")
    rewards, nxt = expected_rewards(market)
    q = np.zeros_like(rewards)
    for _ in range(max_iterations):
        new = rewards + gamma * q.max(axis=1)[nxt][None, :]
        if np.max(np.abs(new - q)) < tol:
            return new
        q = new
    return q


MARKET_SETTINGS = {"shoppers": "shoppers", "random_buyers": "random_buyers_count",
                   "cost": "cost", "max_price": "max_price", "price_step": "price_step"}
"""Each ``SellerMarket`` field and the ``env.*`` setting that gives it."""


class PriceGridQ(NamedTuple):
    """Q over the seller's price grid: ``values[other, own]`` at prices ``low + k step``."""

    values: np.ndarray
    low: float
    step: float


def oracle_q(env: Mapping[str, Any], gamma: float) -> PriceGridQ:
    """Q* of the market a run's ``env.*`` settings describe (the market's own defaults for
    any not given), by value iteration at ``gamma``: the oracle the report draws the learned
    Q against."""
    given = {k: env.get(key) for k, key in MARKET_SETTINGS.items()}
    market = SellerMarket(**{k: v for k, v in given.items() if v is not None})
    return PriceGridQ(optimal_q(market, gamma), market.cost, market.price_step)


def policy_profit(market: SellerMarket, policy: np.ndarray, start_price: float = 100.0,
                  steps: int = 300) -> float:
    """Total expected profit of ``policy`` (price index per competitor index) over ``steps``
    against the myopic store, from the competitor at ``start_price``."""
    rewards, nxt = expected_rewards(market)
    s = int(round((start_price - market.cost) / market.price_step))
    total = 0.0
    for _ in range(steps):
        a = int(policy[s])
        total += float(rewards[s, a])
        s = int(nxt[a])
    return total


@functools.lru_cache(maxsize=64)  # every evaluation of a run asks for the same number
def best_profit(market: SellerMarket, start_price: float = 100.0, steps: int = 300) -> float:
    """The best achievable total expected profit over ``steps`` from ``start_price``: finite-
    horizon dynamic programming on the known model (the reference learners are held to)."""
    rewards, nxt = expected_rewards(market)
    v = np.zeros(rewards.shape[0])
    for _ in range(steps):
        v = (rewards + v[nxt][None, :]).max(axis=1)
    return float(v[int(round((start_price - market.cost) / market.price_step))])


def make_seller(config: SellerConfig) -> tuple[SellerEnv, Domain]:
    """The market ``config`` describes and the learners' domain over it: the competitor's
    price, then the learner's own, each on the price grid."""
    env = SellerEnv(config)
    p = env.prices
    step = float(p[1] - p[0])
    return env, Domain([Dim("competitor_price", float(p[0]), float(p[-1]), step)],
                       [Dim("price", float(p[0]), float(p[-1]), step)])
