"""The generic gymnasium protocol on CartPole-v1 and MountainCar-v0 with small tables."""

from __future__ import annotations

import json
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.envs.classic_control import CartPoleEnv

from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.table import QTable
from mpq_cli.domain import Domain
from mpq_cli.envs.gym_adapter import gym_domain
from mpq_cli.protocols.base import BaseRecorder, Outcome
from mpq_cli.protocols.gym import GymProtocolConfig, make_eval_env, run_gym

from . import fakes

CARTPOLE_BOUNDS = [[-2.4, 2.4], [-3.0, 3.0], [-0.21, 0.21], [-3.0, 3.0]]


def explorer(seed: int = 0, epsilon: float = 0.1, kind: str = "epsilon_greedy") -> Explorer:
    return Explorer(ExplorationConfig(kind=kind, epsilon=epsilon), np.random.default_rng(seed))


class Recorder(BaseRecorder):
    def __init__(self) -> None:
        self.experiences: list[tuple[int, int, float, bool]] = []
        self.evaluations: list[int] = []
        self.evaluating_calls: list[int] = []

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.experiences.append((index, episode, float(a[0]), terminal))

    def evaluating(self, index: int) -> None:
        self.evaluating_calls.append(index)

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        assert self.evaluating_calls[-1:] == [index]  # announced before it ran
        self.evaluations.append(index)


class Constant(fakes.Scripted):
    """Learns nothing; its greedy action is always ``action``."""

    def __init__(self, domain: Domain, action: int) -> None:
        super().__init__(domain, lambda s: action)


def cartpole() -> tuple[gymnasium.Env, Domain]:
    env = gymnasium.make("CartPole-v1")
    return env, gym_domain(env, bounds=CARTPOLE_BOUNDS, bins=6)


def run_cartpole(seed: int, cfg: GymProtocolConfig, rec: Recorder | None = None,
                 approx: Approximator | None = None, ex: Explorer | None = None) -> Outcome:
    env, dom = cartpole()
    q = approx if approx is not None else QTable(dom, alpha=0.5, gamma=0.9)
    return run_gym(q, env, cfg, np.random.default_rng(seed),
                   ex if ex is not None else explorer(seed), rec)


def test_cartpole_runs_end_to_end_with_exact_counts() -> None:
    rec = Recorder()
    cfg = GymProtocolConfig(experiences=600, eval_every=200, eval_episodes=2)
    out = run_cartpole(0, cfg, rec)
    assert out.experiences == 600
    assert [i for i, *_ in rec.experiences] == list(range(600))
    assert [h["index"] for h in out.history] == [200, 400, 600] == rec.evaluations
    # CartPole falls (terminated) long before its 500-step limit: each fall starts an episode
    ends = [i for i, _, _, terminal in rec.experiences if terminal]
    assert len(ends) > 5
    for i in ends[:-1] if ends[-1] == 599 else ends:
        assert rec.experiences[i + 1][1] == rec.experiences[i][1] + 1
    assert set(out.eval) == {"return", "returns", "steps"}
    assert len(out.eval["returns"]) == 2
    assert out.eval["return"] == pytest.approx(np.mean(out.eval["returns"]))
    assert out.eval["steps"] == out.eval["return"]  # CartPole pays 1 per step
    json.dumps([out.eval, out.history])


def test_truncation_is_not_terminal() -> None:
    # MountainCar never reaches the flag by chance in 200 steps: every episode is truncated
    env = gymnasium.make("MountainCar-v0")
    rec = Recorder()
    cfg = GymProtocolConfig(experiences=450, eval_every=0, eval_episodes=1)
    out = run_gym(QTable(gym_domain(env, bins=10)), env, cfg, np.random.default_rng(1),
                  explorer(1), rec)
    assert not any(terminal for *_, terminal in rec.experiences)
    assert [e[1] for e in rec.experiences] == [i // 200 for i in range(450)]
    assert out.eval["steps"] == 200.0 and out.eval["return"] == -200.0


def test_max_episode_steps_cuts_learning_and_evaluation() -> None:
    env = gymnasium.make("MountainCar-v0")
    rec = Recorder()
    cfg = GymProtocolConfig(experiences=120, eval_every=0, eval_episodes=2,
                            max_episode_steps=50)
    out = run_gym(QTable(gym_domain(env, bins=10)), env, cfg, np.random.default_rng(2),
                  explorer(2), rec)
    assert [e[1] for e in rec.experiences] == [i // 50 for i in range(120)]
    assert out.eval["steps"] == 50.0 and out.eval["returns"] == [-50.0, -50.0]


def test_evaluations_replay_the_same_episode_seeds() -> None:
    env, dom = cartpole()
    cfg = GymProtocolConfig(experiences=300, eval_every=100, eval_episodes=4)
    out = run_cartpole(3, cfg, approx=Constant(dom, 1))
    first = {k: v for k, v in out.history[0].items() if k != "index"}
    for h in out.history[1:]:
        assert {k: v for k, v in h.items() if k != "index"} == first  # same starts each time
    assert len(set(first["returns"])) > 1  # yet the episodes start differently


def test_epsilon_zero_takes_the_greedy_action() -> None:
    env, dom = cartpole()
    rec = Recorder()
    run_cartpole(4, GymProtocolConfig(experiences=200, eval_every=0, eval_episodes=1), rec,
                 approx=Constant(dom, 1), ex=explorer(4, 0.0))
    assert {a for _, _, a, _ in rec.experiences} == {1.0}


def test_uniform_exploration_spreads_actions() -> None:
    env, dom = cartpole()
    rec = Recorder()
    run_cartpole(5, GymProtocolConfig(experiences=400, eval_every=0, eval_episodes=1), rec,
                 approx=Constant(dom, 1), ex=explorer(5, kind="uniform"))
    zeros = sum(1 for _, _, a, _ in rec.experiences if a == 0.0)
    assert 140 < zeros < 260


def test_same_seed_same_outcome() -> None:
    cfg = GymProtocolConfig(experiences=400, eval_every=200, eval_episodes=2)
    a, b = run_cartpole(6, cfg), run_cartpole(6, cfg)
    assert a == b and len(a.history) == 2
    c = run_cartpole(7, cfg)
    assert c.history != a.history


def test_eval_env_is_a_separate_copy() -> None:
    env = gymnasium.make("CartPole-v1", sutton_barto_reward=True)
    copy = make_eval_env(env)
    assert copy is not env and copy.unwrapped is not env.unwrapped
    assert copy.spec is not None and copy.spec.kwargs["sutton_barto_reward"] is True
    assert copy.spec.max_episode_steps == 500


def test_evaluations_leave_the_learning_stream_alone() -> None:
    def experiences(eval_every: int) -> list[tuple[int, int, float, bool]]:
        rec = Recorder()
        cfg = GymProtocolConfig(experiences=300, eval_every=eval_every, eval_episodes=2)
        run_cartpole(8, cfg, rec)
        return rec.experiences

    assert experiences(50) == experiences(0)


def test_an_env_without_time_limit_needs_max_episode_steps() -> None:
    env = CartPoleEnv()
    dom = gym_domain(env, bounds=CARTPOLE_BOUNDS, bins=4)
    cfg = GymProtocolConfig(experiences=10, eval_episodes=1)
    with pytest.raises(ValueError, match="eval_env"):
        run_gym(QTable(dom), env, cfg, np.random.default_rng(0), explorer())
    with pytest.raises(ValueError, match="max_episode_steps"):
        run_gym(QTable(dom), env, cfg, np.random.default_rng(0), explorer(),
                eval_env=CartPoleEnv())
    cfg = GymProtocolConfig(experiences=10, eval_every=0, eval_episodes=1, max_episode_steps=20)
    out = run_gym(QTable(dom), env, cfg, np.random.default_rng(0), explorer(),
                  eval_env=CartPoleEnv())
    assert out.experiences == 10 and out.eval["steps"] <= 20


@pytest.mark.parametrize("kwargs, field", [
    ({"experiences": -1}, "experiences"),
    ({"eval_every": -1}, "eval_every"),
    ({"eval_episodes": 0}, "eval_episodes"),
    ({"max_episode_steps": 0}, "max_episode_steps"),
])
def test_bad_settings_are_rejected(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        GymProtocolConfig(**kwargs)
