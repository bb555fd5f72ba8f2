"""Any gymnasium Box/Discrete environment as a domain for our approximators."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from mpq_cli.approx.table import QTable
from mpq_cli.constraints import FieldError
from mpq_cli.envs.gym_adapter import GymConfig, gym_domain, make_gym


def test_mountain_car_runs_through_the_adapter_with_the_table():
    env, domain = make_gym(GymConfig(id="MountainCar-v0", bins=10))
    assert [d.name for d in domain.dims] == ["obs0", "obs1", "action"]
    assert domain.state[0].low == pytest.approx(-1.2) and domain.state[0].n == 11
    assert domain.action[0].n == 3
    table = QTable(domain, alpha=0.5, gamma=0.99)
    rng = np.random.default_rng(0)
    steps = 0
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        done = False
        while not done:
            if rng.random() < 0.5:
                action = int(rng.integers(3))
            else:
                action = int(table.greedy(obs)[0][0])
            nxt, r, terminated, truncated, _ = env.step(action)
            table.learn(obs, [action], r, nxt, terminated)
            obs, done = nxt, terminated or truncated
            steps += 1
    assert steps == 3 * 200  # MountainCar's time limit: random play does not reach the flag
    assert np.all(table.q <= 0) and np.count_nonzero(table.q) > 10  # -1 per step was learned


def test_unbounded_box_needs_bounds():
    env = gymnasium.make("CartPole-v1")
    with pytest.raises(ValueError, match="dimension 1 is unbounded"):
        gym_domain(env)
    dom = gym_domain(env, bounds=[None, [-3, 3], None, [-3, 3]], bins=6)
    assert dom.state[1].low == -3 and dom.state[1].resolution == 1.0
    assert dom.state[0].low == pytest.approx(-4.8)


def test_unknown_id_is_a_clear_error():
    with pytest.raises(FieldError, match="^id: cannot make gymnasium environment") as info:
        make_gym(GymConfig(id="NoSuchEnv-v0"))
    assert info.value.key == "id"  # the runner names env.id from this, not from the text


def test_spaces_must_be_box_and_discrete():
    with pytest.raises(ValueError, match="Discrete"):
        gym_domain(gymnasium.make("Pendulum-v1"))
