"""The seller's market, its environment and the dynamic-programming references."""

from __future__ import annotations

import itertools

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpq_cli.envs  # noqa: F401 - registers the environments
from mpq_cli.envs.seller import SellerEnv, best_profit, optimal_q, policy_profit
from mpq_cli.envs.seller_market import SellerMarket


def test_check_env_passes():
    check_env(SellerEnv(), skip_render_check=True)
    check_env(SellerEnv(random_buyers="sampled", start_price=None), skip_render_check=True)


def test_registered_with_the_stable_name():
    env = gymnasium.make("mpq/Seller-v0")
    assert env.unwrapped.myopic_price(50.0) == 49.0
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [100.0]


def test_price_war_undercuts_by_one_then_jumps_to_the_monopoly_price():
    # By hand: against learner price p the competitor's options are p - 1 (95 buyers:
    # 95 (p - 1)), p (50 buyers: 50 p) and 100 (its 5 random buyers: 500). Undercutting wins
    # while 95 (p - 1) > 500, i.e. p >= 7; at p <= 6 the competitor goes back to 100.
    env = SellerEnv()
    for p in range(7, 101):
        assert env.myopic_price(p) == p - 1, p
    for p in range(0, 7):
        assert env.myopic_price(p) == 100.0, p


def test_step_reward_is_profit_over_both_half_periods():
    env = SellerEnv()
    env.reset(options={"price": 100})
    obs, reward, terminated, truncated, info = env.step(99)
    # 99 vs 100: 95 buyers; competitor replies 98; 99 vs 98: the 5 random buyers
    assert reward == 99 * 95 + 99 * 5
    assert obs.tolist() == [98.0] and info["price"] == 99.0
    assert not terminated and not truncated


def test_same_seed_same_trajectory_with_sampled_buyers():
    def run(seed):
        env = SellerEnv(random_buyers="sampled", start_price=None)
        obs, _ = env.reset(seed=seed)
        out = [obs[0]]
        rng = np.random.default_rng(0)
        for _ in range(50):
            obs, r, *_ = env.step(int(rng.integers(101)))
            out += [obs[0], r]
        return out

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_sampled_buyers_average_to_the_expected_profit():
    env = SellerEnv(random_buyers="sampled")
    env.reset(seed=1)
    rewards = []
    for _ in range(4000):
        env.reset(options={"price": 60})
        rewards.append(env.step(70)[1])  # 70 vs 60, then vs the reply 69: random buyers only
    expected = 70 * 5 + 70 * 5
    assert np.mean(rewards) == pytest.approx(expected, rel=0.01)


def test_dp_calibration_of_design_section_9():
    m = SellerMarket()
    for gamma, profit in ((0.5, 2_244_480), (0.7, 2_421_120), (0.9, 2_489_880)):
        policy = optimal_q(m, gamma).argmax(axis=1)
        assert policy_profit(m, policy) == profit
    assert best_profit(m) == 2_498_480


def test_finite_horizon_dp_equals_brute_force_on_a_tiny_grid():
    m = SellerMarket(max_price=4)
    p = m.prices()
    for start in p:
        for steps in (1, 2, 3):
            best = -np.inf
            for seq in itertools.product(p, repeat=steps):
                s, total = start, 0.0
                for a in seq:
                    reply = float(m.myopic_price(a))
                    total += float(m.profit(a, s) + m.profit(a, reply))
                    s = reply
                best = max(best, total)
            assert best_profit(m, start, steps) == pytest.approx(best)


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="random_buyers"):
        SellerEnv(random_buyers="some")
    # read, and so checked, where a reset without a price option starts from it
    with pytest.raises(ValueError, match="start_price: 500 is not a price of the grid"):
        SellerEnv(start_price=500).reset()
    with pytest.raises(ValueError, match="price_step: must divide max_price"):
        SellerEnv(price_step=0.3)
    with pytest.raises(ValueError, match="gamma"):
        optimal_q(SellerMarket(), 1.0)


@pytest.mark.parametrize("kwargs", [{}, dict(price_step=0.1), dict(cost=3.5, max_price=20.0),
                                    dict(random_buyers="sampled", shoppers=70,
                                         random_buyers_count=30)])
def test_step_is_the_markets_formula(kwargs):
    # step() reads the reply and the expected reward from the market's tables; they must be
    # the scalar formulas' numbers, to the bit, and sampled buyers must draw as before
    env = SellerEnv(start_price=None, **kwargs)
    env.reset(seed=4)
    twin = np.random.default_rng(4)
    m = env.market
    before = float(twin.choice(env.prices))  # reset's draw
    assert env._price == before
    rng = np.random.default_rng(9)
    for k in range(300):
        if k % 50 == 49:  # reset at an arbitrary price, snapped to the grid
            obs, _ = env.reset(options={"price": float(rng.uniform(0, m.max_price + m.cost))})
            before = float(obs[0])
        a = int(rng.integers(len(env.prices)))
        own = float(env.prices[a])
        obs, reward, *_ , info = env.step(a)
        reply = float(m.myopic_price(own))
        if env.random_buyers == "expected":
            expected = float(m.profit(own, before)) + float(m.profit(own, reply))
        else:
            expected = sum((own - m.cost) * (m.shoppers * (1.0 if own < o else 0.5 if own == o
                                                          else 0.0)
                                             + twin.binomial(m.random_buyers, 0.5))
                           for o in (before, reply))
        assert (float(obs[0]), reward, info["competitor_price"]) == (reply, expected, reply)
        before = reply
