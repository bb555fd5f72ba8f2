"""The seller protocol (README "Protocols", docs/decisions.md D23): learn Q over
(competitor price, own price) from experiences the market generates, then judge the greedy
policy's profit against the myopic store."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.constraints import Constraint, FieldError, Interval, Options, check
from mpq_cli.envs.seller import (
    SellerConfig,
    SellerEnv,
    best_profit,
    check_price,
    expected_rewards,
    make_seller,
    oracle_q,
)
from mpq_cli.logfields import NUM, LogFields
from mpq_cli.protocols.base import (
    EvaluatesEvery,
    NullRecorder,
    Outcome,
    Recorder,
    evaluate_and_record,
)
from mpq_cli.registry import EnvSpec, FigureSpec, Reference

SAMPLINGS = ("uniform", "sweep", "price_sweep", "grid", "grid_shifted", "online")
"""The seller protocol's ways of choosing experiences (``protocol.sampling``)."""

GRID_SAMPLINGS = ("grid", "grid_shifted")
"""The samplings that walk a grid of every ``grid_step``-th price."""


@dataclass
class SellerProtocolConfig(EvaluatesEvery):
    """Settings of the seller protocol (``protocol.*`` for ``env=seller``)."""

    experiences: int = 10_800
    """Learning experiences to feed the approximator (the thesis: 10,800)."""
    sampling: str = "uniform"  # Literal is not an OmegaConf type; checked below
    """How experiences are chosen: "uniform" draws (competitor price, own price) uniformly
    over the grid (Sridharan-Tesauro); "sweep" visits every grid pair in order (competitor
    price outer, own price inner), repeated until ``experiences`` are used; "price_sweep"
    visits every pair once with the own price outer and the competitor's inner, both
    ascending (one reading of the thesis's protocol, and an order-sensitive test of on-line
    learning), then draws uniformly until ``experiences`` are used; "grid" visits every pair
    of the grid of every ``grid_step``-th price (competitor price outer, own price inner),
    repeated until ``experiences`` are used, so a batch learner refits the same batch on
    each extra iteration; "grid_shifted" moves that grid up by one price on each repetition
    (wrapping past the top), so repeated batches cover new pairs; "online" follows one
    trajectory from ``eval_start`` with prices chosen by the explorer."""
    grid_step: int | None = None
    """Spacing of "grid" and "grid_shifted" in price steps; it must divide the number of
    price steps (100 on the default grid). None: the batch learner's ``batch_size`` sets it
    (441 = 21 x 21 prices -> 5, 2,601 -> 2, 10,201 -> 1), and every price for other
    learners."""
    eval_every: int = 0
    """Evaluate the greedy policy every this many experiences as well as at the end (0:
    only at the end)."""
    eval_steps: int = 300
    """Steps of the greedy policy's evaluation against the myopic store."""
    eval_start: float = 100.0
    """The competitor's price at the start of the evaluation (and of "online" sampling)."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "experiences": Interval(int, 0), "sampling": Options(SAMPLINGS),
        "grid_step": Interval(int, 1, none=True), "eval_every": Interval(int, 0),
        "eval_steps": Interval(int, 1), "eval_start": Interval(float)}

    def __post_init__(self) -> None:
        check(self)

    def unread(self) -> dict[str, str]:
        out = {"env.start_price": "protocol=seller sets every start itself "
                                  "(protocol.eval_start for the evaluation)"}
        if self.sampling != "online":  # the other samplings choose every price themselves
            out["agent.exploration"] = (f"protocol=seller reads it only with "
                                        f"protocol.sampling=online (this run: {self.sampling})")
        if self.sampling not in ("grid", "grid_shifted"):
            out["protocol.grid_step"] = (f"read only with protocol.sampling=grid or "
                                         f"grid_shifted (this run: {self.sampling})")
        return out


def grid_step_for(n_prices: int, batch_size: int | None) -> int:
    """The grid step whose grid of the ``n_prices`` prices holds ``batch_size`` pairs (1, every
    price, when ``batch_size`` is None). ValueError when no grid has that many pairs."""
    if batch_size is None:
        return 1
    side = math.isqrt(batch_size)
    if side < 2 or side * side != batch_size or (n_prices - 1) % (side - 1) != 0:
        sizes = ", ".join(str(k * k) for k in range(2, n_prices + 1)
                          if (n_prices - 1) % (k - 1) == 0)
        raise FieldError(
            "batch_size", f"{batch_size} is not the number of pairs of a grid of the "
            f"{n_prices} prices ({sizes}); set protocol.grid_step for the grid samplings",
            group="approx")
    return (n_prices - 1) // (side - 1)


def check_grid(n_prices: int, step: int) -> None:
    """ValueError unless ``step`` divides the ``n_prices - 1`` price steps."""
    if (n_prices - 1) % step != 0:
        raise FieldError("grid_step", f"must divide the {n_prices - 1} price steps, got {step}")


def grid_axis(n_prices: int, step: int, offset: int = 0) -> np.ndarray:
    """Price indices of one axis of the grid: every ``step``-th from ``offset``, ascending,
    those past the top wrapped round to the bottom, so every offset has the same
    ``(n_prices - 1) // step + 1`` points."""
    return np.sort((offset + step * np.arange((n_prices - 1) // step + 1)) % n_prices)


def evaluate_seller(approx: Approximator, env: SellerEnv,
                    cfg: SellerProtocolConfig) -> dict[str, Any]:
    """The greedy policy's total profit over ``eval_steps`` from ``eval_start``, and that as
    a fraction of the best achievable (finite-horizon DP on the known model).

    The profit is the expected one (random buyers at their expectation), computed on the
    market model, so judging a policy is deterministic and leaves the environment, and its
    random stream, untouched."""
    rewards, reply = expected_rewards(env.market)
    prices = env.prices
    s = env.snap_index(cfg.eval_start)
    policy: dict[int, int] = {}  # the greedy price per competitor price, asked once each
    profit = 0.0
    for _ in range(cfg.eval_steps):
        a = policy.get(s)
        if a is None:
            a = policy[s] = approx.greedy_index([float(prices[s])])
        profit += float(rewards[s, a])
        s = int(reply[a])
    best = best_profit(env.market, cfg.eval_start, cfg.eval_steps)
    fraction = profit / best if best != 0 else float("nan")
    return {"profit": profit, "fraction_of_best": fraction, "best_profit": best}


def _pairs(cfg: SellerProtocolConfig, n: int, axes: np.ndarray, rng: np.random.Generator,
           start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Competitor and own price indices of experiences ``start .. stop - 1`` of a sampling
    other than "online": the pairs the one-at-a-time loop visits, with "uniform" drawing
    from ``rng`` in the same order (competitor, own, competitor, ...), so the stream and
    the pairs are identical. ``axes[k]`` is the grid axis at offset ``k`` (grid samplings)."""
    i = np.arange(start, stop, dtype=np.int64)
    if cfg.sampling == "sweep":
        return np.divmod(i % (n * n), n)
    if cfg.sampling in GRID_SAMPLINGS:
        offsets, side = axes.shape
        rounds, j = np.divmod(i, side * side)
        shifts = rounds % offsets
        return axes[shifts, j // side], axes[shifts, j % side]
    s_idx, a_idx = np.empty_like(i), np.empty_like(i)
    ordered = i < n * n if cfg.sampling == "price_sweep" else np.zeros(len(i), dtype=np.bool_)
    a_idx[ordered], s_idx[ordered] = np.divmod(i[ordered], n)
    drawn = int(np.count_nonzero(~ordered))
    draws = rng.integers(n, size=2 * drawn)  # one draw at a time gives the same numbers
    s_idx[~ordered], a_idx[~ordered] = draws[0::2], draws[1::2]
    return s_idx, a_idx


def _learn_in_blocks(approx: Approximator, env: SellerEnv, cfg: SellerProtocolConfig,
                     rng: np.random.Generator, rec: Recorder, eval_every: int, step: int,
                     evaluate: Callable[[int], dict[str, Any]]) -> None:
    """``run_seller``'s experiences in blocks, up to (not including) the final evaluation."""
    prices = env.prices
    rewards, reply = expected_rewards(env.market)
    # the grid's axis at every offset, once ("grid" uses offset 0 only)
    offsets = step if cfg.sampling == "grid_shifted" else 1
    axes = np.stack([grid_axis(len(prices), step, offset) for offset in range(offsets)])
    done = 0
    while done < cfg.experiences:
        due = cfg.experiences
        if eval_every > 0:
            due = min(due, (done // eval_every + 1) * eval_every)
        end = rec.block_end(done, due)
        s_idx, a_idx = _pairs(cfg, len(prices), axes, rng, done, end)
        s, a = prices[s_idx].reshape(-1, 1), prices[a_idx].reshape(-1, 1)
        r, s_next = rewards[s_idx, a_idx], prices[reply[a_idx]].reshape(-1, 1)
        terminal = np.zeros(len(r), dtype=np.bool_)
        rec.experience_block(done, 0, s, a, r, s_next, terminal,
                             approx.learn_block(s, a, r, s_next, terminal))
        done = end
        if eval_every > 0 and done % eval_every == 0 and done < cfg.experiences:
            evaluate(done)
    if cfg.experiences:  # leave the environment where the last experience left it
        env.reset(options={"price": float(s[-1, 0])})
        env.step(int(a_idx[-1]))


def run_seller(approx: Approximator, env: SellerEnv, cfg: SellerProtocolConfig,
               rng: np.random.Generator, explorer: Explorer, recorder: Recorder | None = None,
               eval_every: int | None = None, blocks: bool = True) -> Outcome:
    """Feed ``cfg.experiences`` experiences to ``approx`` and evaluate its greedy policy:
    every ``eval_every`` experiences (None: ``cfg.eval_every``; 0: none) and at the end
    (``approx.finish()`` first).

    ``rng`` draws the "uniform" pairs; ``explorer`` chooses the prices of "online" sampling
    (the other modes do not use it). Where the experiences do not depend on the learner
    (every sampling but "online") and the rewards are the expected ones, they are made in
    numpy blocks from the market's tables and handed over with ``approx.learn_block``
    (``blocks=False``: one at a time through the environment; the results, the log and
    the random stream are identical, and tested so)."""
    rec: Recorder = recorder if recorder is not None else NullRecorder()
    prices = env.prices
    n = len(prices)
    eval_every = cfg.eval_every if eval_every is None else eval_every
    if eval_every < 0:
        raise ValueError(f"eval_every must be >= 0, got {eval_every}")
    history: list[dict[str, Any]] = []

    def evaluate(index: int) -> dict[str, Any]:
        return evaluate_and_record(approx, rec, history, index,
                                   lambda: evaluate_seller(approx, env, cfg))

    step = 1 if cfg.grid_step is None else cfg.grid_step
    if cfg.sampling in GRID_SAMPLINGS:
        check_grid(n, step)

    if blocks and cfg.sampling != "online" and env.random_buyers == "expected":
        _learn_in_blocks(approx, env, cfg, rng, rec, eval_every, step, evaluate)
        final = evaluate(cfg.experiences)
        return Outcome(experiences=cfg.experiences, eval=final, history=history)

    side = (n - 1) // step + 1
    axis, axis_round = grid_axis(n, step), 0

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
            elif cfg.sampling in GRID_SAMPLINGS:
                grid_round, j = divmod(i, side * side)
                if cfg.sampling == "grid_shifted" and grid_round != axis_round:
                    axis, axis_round = grid_axis(n, step, grid_round % step), grid_round
                s_idx, a_idx = int(axis[j // side]), int(axis[j % side])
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


# ------------------------------------------------------------------------- registration
def _prepare(proto: SellerProtocolConfig, env_config: SellerConfig, env: Any,
             approx: Approximator) -> SellerProtocolConfig:
    """The evaluation's start checked against the price grid, and the "grid" samplings'
    step: given, or one whole batch of a batch learner."""
    check_price("eval_start", proto.eval_start, env_config)
    if proto.sampling not in GRID_SAMPLINGS:
        return proto
    step = proto.grid_step
    if step is None:  # a batch learner's batch is one whole grid
        step = grid_step_for(len(env.prices), approx.batch_size)
    check_grid(len(env.prices), step)  # "grid_step must divide ...": the runner adds the group
    return replace(proto, grid_step=step)


COMPONENT = EnvSpec(
    name="seller", config=SellerConfig, make=make_seller, protocol=SellerProtocolConfig,
    run=run_seller, headline="fraction_of_best", smoke=("agent.experiences=300",),
    prepare=_prepare, terminates=False,
    # the rewards are deterministic (expected buyers), so alpha = 1 takes each target whole;
    # gamma = 0.7 is where DP on the model matches the thesis's table policy (D18)
    agent={"alpha": 1.0, "gamma": 0.7},
    eval=LogFields(properties={
        "profit": {**NUM, "description": "the greedy policy's profit"},
        "fraction_of_best": {**NUM, "description": "profit / best_profit (null if the best "
                                                   "is 0)"},
        "best_profit": {**NUM, "description": "the dynamic-programming best"},
    }, required=("profit", "fraction_of_best", "best_profit")),
    figures=FigureSpec(
        headline_label="fraction of the best response's profit (300 greedy steps)",
        panel_by=("protocol.sampling",),
        apart=(("table4_2", "seller_table4_2", "seller, Table 4.2 batches"),
               ("table4_2_grid", "seller_table4_2", "seller, Table 4.2 batches")),
        reference=Reference("the best response (1)", value=1.0), oracle_q=oracle_q,
        dims={"competitor_price": "competitor's price ($)", "price": "own price ($)"},
        value_label="Q: discounted profit ($)"))
"""``env=seller``: its registration (mpq_cli.registry)."""
