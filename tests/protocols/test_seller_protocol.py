"""The seller protocol: sampling modes, evaluation and the DP reference."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Update
from mpq_cli.approx.batch_tree import BatchTreeConfig, BatchTreeLearner
from mpq_cli.approx.moving import MovingConfig, MovingPrototypes
from mpq_cli.approx.table import QTable
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs.seller import SellerEnv, best_profit, optimal_q, policy_profit
from mpq_cli.protocols.base import BaseRecorder
from mpq_cli.protocols.seller import SellerProtocolConfig, grid_step_for, run_seller

N = 101


class CountingRecorder(BaseRecorder):
    def __init__(self) -> None:
        self.experiences: list[tuple[int, float, float, float]] = []
        self.evaluations: list[tuple[int, dict[str, Any]]] = []
        self.evaluating_calls: list[int] = []

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.experiences.append((index, float(s[0]), float(a[0]), float(s_next[0])))

    def evaluating(self, index: int) -> None:
        self.evaluating_calls.append(index)

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        assert self.evaluating_calls[-1:] == [index]  # announced before it ran
        self.evaluations.append((index, results))


def explorer(seed: int = 0, epsilon: float = 0.1, kind: str = "epsilon_greedy") -> Explorer:
    return Explorer(ExplorationConfig(kind=kind, epsilon=epsilon), np.random.default_rng(seed))


def domain() -> Domain:
    return Domain([Dim("competitor_price", 0, 100, 1)], [Dim("price", 0, 100, 1)])


def test_four_sweeps_reach_the_dp_optimum_policy_profit() -> None:
    env = SellerEnv()
    q = QTable(domain(), alpha=1.0, gamma=0.7)
    cfg = SellerProtocolConfig(experiences=4 * N * N, sampling="sweep")
    out = run_seller(q, env, cfg, np.random.default_rng(0), explorer())
    reference = policy_profit(env.market, optimal_q(env.market, 0.7).argmax(1))
    assert out.experiences == 4 * N * N
    assert out.eval["profit"] == pytest.approx(reference, rel=1e-9)
    assert out.eval["best_profit"] == pytest.approx(best_profit(env.market, 100.0, 300))
    assert 0 < out.eval["fraction_of_best"] <= 1.0


def test_sweep_visits_pairs_in_order() -> None:
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=N + 3, sampling="sweep", eval_steps=5)
    run_seller(QTable(domain()), SellerEnv(), cfg, np.random.default_rng(0), explorer(), rec)
    pairs = [(s, a) for _, s, a, _ in rec.experiences]
    assert pairs[:3] == [(0.0, 0.0), (0.0, 1.0), (0.0, 2.0)]
    assert pairs[N] == (1.0, 0.0)
    assert [i for i, *_ in rec.experiences] == list(range(N + 3))


def test_price_sweep_visits_each_pair_once_own_price_outer_then_draws_uniformly() -> None:
    rec = CountingRecorder()
    extra = 400
    cfg = SellerProtocolConfig(experiences=N * N + extra, sampling="price_sweep", eval_steps=5)
    run_seller(QTable(domain()), SellerEnv(), cfg, np.random.default_rng(0), explorer(), rec)
    pairs = [(s, a) for _, s, a, _ in rec.experiences]
    assert pairs[:3] == [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]  # competitor price inner
    assert pairs[N] == (0.0, 1.0)
    assert pairs[: N * N] == [(float(s), float(a)) for a in range(N) for s in range(N)]
    tail = pairs[N * N:]
    assert len(tail) == extra
    # after the sweep the pairs are uniform draws, not a second sweep
    assert tail != pairs[:extra]
    assert len(set(tail)) > 0.9 * extra


def test_the_table_on_price_sweep_earns_what_a_plain_q_learning_loop_earns() -> None:
    """Table 4.1's explicit table under price_sweep, against Q-learning and the market written
    out here by hand: 90 shoppers buy from the cheaper store (a tie splits them), 10 random
    buyers split evenly, the competitor replies with its most profitable price (ties: the
    higher), alpha 1, gamma 0.7, 10,800 experiences, 300 greedy steps from 100."""
    def profit(own: int, other: int) -> float:
        share = 1.0 if own < other else 0.5 if own == other else 0.0
        return own * (90 * share + 5)

    def reply(own: int) -> int:
        return max(range(N), key=lambda p: (profit(p, own), p))

    replies = [reply(a) for a in range(N)]
    rng = np.random.default_rng(5)
    pairs = [(s, a) for a in range(N) for s in range(N)]
    pairs += [(int(rng.integers(N)), int(rng.integers(N))) for _ in range(10_800 - N * N)]
    q = [[0.0] * N for _ in range(N)]
    for s, a in pairs:
        s2 = replies[a]
        q[s][a] = profit(a, s) + profit(a, s2) + 0.7 * max(q[s2])
    total, s = 0.0, 100
    for _ in range(300):
        a = max(range(N), key=lambda b: (q[s][b], -b))  # ties: the lowest price
        total += profit(a, s) + profit(a, replies[a])
        s = replies[a]

    cfg = SellerProtocolConfig(experiences=10_800, sampling="price_sweep")
    out = run_seller(QTable(domain(), alpha=1.0, gamma=0.7), SellerEnv(), cfg,
                     np.random.default_rng(5), explorer())
    assert out.eval["profit"] == pytest.approx(total, rel=1e-12)


def test_price_sweep_then_uniform_draws_follow_the_seed() -> None:
    def tail(seed: int) -> list[tuple[float, float]]:
        rec = CountingRecorder()
        cfg = SellerProtocolConfig(experiences=N * N + 50, sampling="price_sweep", eval_steps=5)
        run_seller(QTable(domain()), SellerEnv(), cfg, np.random.default_rng(seed), explorer(),
                   rec)
        return [(s, a) for _, s, a, _ in rec.experiences[N * N:]]

    assert tail(3) == tail(3)
    assert tail(3) != tail(4)


def grid_pairs(sampling: str, step: int, experiences: int) -> list[tuple[float, float]]:
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=experiences, sampling=sampling, grid_step=step,
                               eval_steps=5)
    run_seller(QTable(domain()), SellerEnv(), cfg, np.random.default_rng(0), explorer(), rec)
    return [(s, a) for _, s, a, _ in rec.experiences]


def test_grid_visits_every_pair_of_every_step_th_price_then_repeats() -> None:
    pairs = grid_pairs("grid", 5, 3 * 441)
    axis = [float(p) for p in range(0, 101, 5)]
    first = [(s, a) for s in axis for a in axis]  # competitor price outer
    assert len(first) == 441
    assert pairs == first * 3  # every extra iteration refits the same batch


def test_grid_shifted_moves_the_grid_up_one_price_per_repetition() -> None:
    pairs = grid_pairs("grid_shifted", 5, 6 * 441)
    rounds = [pairs[k * 441:(k + 1) * 441] for k in range(6)]
    assert rounds[0] == grid_pairs("grid", 5, 441)
    for k, batch in enumerate(rounds):
        prices = sorted({s for s, _ in batch})
        # every price congruent to k (mod 5), and those past 100 wrapped to the bottom
        assert prices == sorted({float((k % 5 + 5 * j) % 101) for j in range(21)})
        assert len(set(batch)) == 441 and sorted({a for _, a in batch}) == prices
    assert rounds[5] == rounds[0]  # the offsets cycle with the step
    assert len(set(pairs)) > 4 * 441  # repeated batches cover new pairs


def test_grid_at_step_one_is_the_sweep() -> None:
    assert grid_pairs("grid", 1, N * N + 7) == grid_pairs("sweep", 1, N * N + 7)
    assert grid_pairs("grid_shifted", 1, N * N + 7) == grid_pairs("grid", 1, N * N + 7)


@pytest.mark.parametrize("step", [0, -1, True])
def test_a_bad_grid_step_is_rejected(step: Any) -> None:
    with pytest.raises(ValueError, match="^grid_step: must be an integer >= 1"):
        SellerProtocolConfig(sampling="grid", grid_step=step)


def test_a_grid_step_that_does_not_divide_the_prices_is_rejected() -> None:
    with pytest.raises(ValueError, match="^grid_step: must divide the 100 price steps, got 3"):
        grid_pairs("grid", 3, 10)


@pytest.mark.parametrize(("batch", "step"), [(None, 1), (441, 5), (2601, 2), (10201, 1), (4, 100)])
def test_the_batch_size_gives_the_grid_step(batch: int | None, step: int) -> None:
    assert grid_step_for(N, batch) == step


@pytest.mark.parametrize("batch", [1, 400, 1000, 10404])
def test_a_batch_that_is_no_grid_names_the_key(batch: int) -> None:
    with pytest.raises(ValueError, match=r"approx.batch_size: .* 441, .*set protocol.grid_step"):
        grid_step_for(N, batch)


def test_uniform_uses_exactly_the_budget_and_records_each_experience() -> None:
    env = SellerEnv()
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=500, sampling="uniform", eval_steps=20)
    out = run_seller(QTable(domain()), env, cfg, np.random.default_rng(1), explorer(), rec)
    assert out.experiences == 500
    assert len(rec.experiences) == 500
    assert [i for i, *_ in rec.experiences] == list(range(500))
    for _, s, a, s_next in rec.experiences:
        assert s_next == env.myopic_price(a)  # the next state is the competitor's reply
        assert s in env.prices and a in env.prices
    assert len(rec.evaluations) == 1 and rec.evaluations[0][0] == 500
    assert out.eval["fraction_of_best"] <= 1.0


def test_online_follows_one_trajectory_within_the_grid() -> None:
    env = SellerEnv()
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=400, sampling="online", eval_steps=10)
    run_seller(QTable(domain()), env, cfg, np.random.default_rng(2), explorer(2, 0.3), rec,
               eval_every=100)
    assert rec.experiences[0][1] == 100.0  # starts at eval_start
    for (_, _, _, s_next), (_, s, _, _) in zip(rec.experiences, rec.experiences[1:],
                                               strict=False):
        assert s == s_next  # a single trajectory, even across evaluations
    for _, s, a, s_next in rec.experiences:
        for p in (s, a, s_next):
            assert 0.0 <= p <= 100.0 and p == round(p)


def test_eval_every_makes_history_at_the_right_indices() -> None:
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=250, sampling="uniform", eval_steps=10)
    out = run_seller(QTable(domain()), SellerEnv(), cfg, np.random.default_rng(3), explorer(),
                     rec, eval_every=100)
    assert [h["index"] for h in out.history] == [100, 200, 250]
    assert [i for i, _ in rec.evaluations] == [100, 200, 250]
    assert out.eval == {k: out.history[-1][k] for k in ("profit", "fraction_of_best",
                                                        "best_profit")}
    for h in out.history:
        assert h["fraction_of_best"] <= 1.0


def test_runs_with_moving_prototypes() -> None:
    approx = MovingPrototypes(domain(), MovingConfig(capacity=64), alpha=0.5, gamma=0.7)
    cfg = SellerProtocolConfig(experiences=300, sampling="uniform", eval_steps=20)
    out = run_seller(approx, SellerEnv(), cfg, np.random.default_rng(4), explorer())
    assert np.isfinite(out.eval["profit"]) and out.eval["fraction_of_best"] <= 1.0
    assert approx.tuples <= 64 + 1


def test_bad_sampling_is_rejected() -> None:
    with pytest.raises(ValueError, match="sampling"):
        SellerProtocolConfig(sampling="random")  # type: ignore[arg-type]


def test_evaluation_is_the_expected_profit_and_leaves_the_env_alone() -> None:
    from mpq_cli.protocols.seller import evaluate_seller

    q = QTable(domain(), alpha=1.0, gamma=0.7)
    q.q[:] = optimal_q(SellerEnv().market, 0.7)  # the DP policy, by hand
    env = SellerEnv(random_buyers="sampled")
    env.reset(seed=5)
    state = env.np_random.bit_generator.state
    cfg = SellerProtocolConfig()
    first = evaluate_seller(q, env, cfg)
    assert env.np_random.bit_generator.state == state  # no buyers were sampled
    assert evaluate_seller(q, env, cfg) == first
    assert first["profit"] == 2_421_120  # docs/decisions.md D18, expected buyers


class Frozen(QTable):
    """A table that never learns: its greedy policy stays the one it was given."""

    def learn(self, state: Any, action: Any, reward: float, next_state: Any,
              terminal: bool) -> Update:
        return Update(0.0, False)


def test_online_with_epsilon_zero_follows_the_greedy_policy() -> None:
    env = SellerEnv()
    q = Frozen(domain())
    q.q[:] = optimal_q(env.market, 0.7)
    greedy = q.q.argmax(axis=1)
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=200, sampling="online", eval_steps=5)
    run_seller(q, env, cfg, np.random.default_rng(5), explorer(5, 0.0), rec)
    assert [a for _, _, a, _ in rec.experiences] == [float(greedy[int(s)])
                                                      for _, s, _, _ in rec.experiences]


def test_online_uniform_exploration_spreads_prices() -> None:
    q = Frozen(domain())
    q.q[:] = optimal_q(SellerEnv().market, 0.7)
    rec = CountingRecorder()
    cfg = SellerProtocolConfig(experiences=400, sampling="online", eval_steps=5)
    run_seller(q, SellerEnv(), cfg, np.random.default_rng(6), explorer(6, kind="uniform"), rec)
    assert len({a for _, _, a, _ in rec.experiences}) > 80  # of 101; greedy would use few


def test_offline_sampling_leaves_the_explorer_alone() -> None:
    ex = explorer(7)
    state = ex.rng.bit_generator.state
    for sampling in ("uniform", "sweep", "price_sweep", "grid", "grid_shifted"):
        cfg = SellerProtocolConfig(experiences=50, sampling=sampling, eval_steps=5)
        run_seller(QTable(domain()), SellerEnv(), cfg, np.random.default_rng(7), ex)
    assert ex.rng.bit_generator.state == state


def test_epsilon_is_no_longer_a_protocol_field() -> None:
    with pytest.raises(TypeError):
        SellerProtocolConfig(epsilon=0.1)  # type: ignore[call-arg]


class FullRecorder(BaseRecorder):
    """Everything each experience carried; blocks end every 37 experiences at most."""

    def __init__(self) -> None:
        self.rows: list[tuple[Any, ...]] = []
        self.evaluations: list[tuple[int, dict[str, Any]]] = []

    def block_end(self, start: int, stop: int) -> int:
        return min(stop, start + 37)

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.rows.append((index, episode, s.tolist(), a.tolist(), r, s_next.tolist(),
                          terminal, tuple(update)))

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        self.evaluations.append((index, results))


def _learner(name: str):
    if name == "table":
        return QTable(domain())
    if name == "moving":
        return MovingPrototypes(domain(), MovingConfig(capacity=60))
    return BatchTreeLearner(domain(), BatchTreeConfig(batch_size=441, extra_iterations=2,
                                                      sweeps=2))


@pytest.mark.parametrize("sampling", ["uniform", "sweep", "price_sweep", "grid",
                                      "grid_shifted"])
@pytest.mark.parametrize("name", ["table", "moving", "batch"])
def test_blocks_give_what_one_experience_at_a_time_gives(name, sampling):
    cfg = SellerProtocolConfig(experiences=1400, sampling=sampling, eval_steps=50,
                               grid_step=5 if sampling.startswith("grid") else None)
    if sampling == "price_sweep":
        cfg.experiences = N * N + 300  # the sweep, then uniform draws
    runs = []
    for blocks in (False, True):
        approx, env, rng, rec = _learner(name), SellerEnv(), np.random.default_rng(9), \
            FullRecorder()
        out = run_seller(approx, env, cfg, rng, explorer(), rec, eval_every=441,
                         blocks=blocks)
        # the market's next reward depends on where the last experience left the competitor
        runs.append((out, rec, approx.snapshot(), rng.integers(2**62),
                     env.step(50)[4]["previous_competitor_price"]))
    (out1, rec1, snap1, next1, env1), (out2, rec2, snap2, next2, env2) = runs
    assert len(rec1.rows) == cfg.experiences
    assert rec2.rows == rec1.rows
    assert rec2.evaluations == rec1.evaluations
    assert (out2.eval, out2.history) == (out1.eval, out1.history)
    assert snap2 == snap1
    assert next2 == next1  # the random stream is where one at a time left it
    assert env2 == env1  # and so is the market
