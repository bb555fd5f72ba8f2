"""Every protocol announces each evaluation (``Recorder.evaluating``) before it fits the
learner and evaluates, so the runner can flush its log first."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
import pytest

from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.table import QTable
from mpq_cli.domain import Dim, Domain, Point
from mpq_cli.envs.gridworld import GridWorldEnv
from mpq_cli.envs.gym_adapter import gym_domain
from mpq_cli.envs.pendulum import PendulumEnv
from mpq_cli.envs.seller import SellerEnv
from mpq_cli.envs.worm import WormEnv
from mpq_cli.protocols.base import BaseRecorder, NullRecorder, Outcome, Recorder
from mpq_cli.protocols.gridworld import GridWorldProtocolConfig, gridworld_domain, run_gridworld
from mpq_cli.protocols.gym import GymProtocolConfig, run_gym
from mpq_cli.protocols.pendulum import PendulumProtocolConfig, pendulum_domain, run_pendulum
from mpq_cli.protocols.seller import SellerProtocolConfig, run_seller
from mpq_cli.protocols.worm import WormProtocolConfig, run_worm

Event = tuple[str, int]


class Logged(Approximator):
    """A table that writes its ``finish`` calls into the shared event log."""

    def __init__(self, domain: Domain, log: list[Event]) -> None:
        self.domain = domain
        self.table = QTable(domain)
        self.log = log

    def value(self, state: Point, action: Point) -> float:
        return self.table.value(state, action)

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        return self.table.greedy(state)

    def learn(self, state: Point, action: Point, reward: float, next_state: Point,
              terminal: bool) -> Update:
        return self.table.learn(state, action, reward, next_state, terminal)

    def finish(self) -> None:
        self.log.append(("finish", -1))

    @property
    def tuples(self) -> int:
        return self.table.tuples

    def snapshot(self) -> dict[str, Any]:
        return {}


class OrderRecorder(BaseRecorder):
    def __init__(self, log: list[Event]) -> None:
        self.log = log

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.log.append(("experience", index))

    def evaluating(self, index: int) -> None:
        self.log.append(("evaluating", index))

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        self.log.append(("evaluation", index))


def explorer() -> Explorer:
    return Explorer(ExplorationConfig(epsilon=0.1), np.random.default_rng(0))


def seller(log: list[Event]) -> Outcome:
    dom = Domain([Dim("competitor_price", 0, 100, 1)], [Dim("price", 0, 100, 1)])
    return run_seller(Logged(dom, log), SellerEnv(),
                      SellerProtocolConfig(experiences=50, sampling="online", eval_steps=5),
                      np.random.default_rng(0), explorer(), OrderRecorder(log), eval_every=20)


def pendulum(log: list[Event]) -> Outcome:
    env = PendulumEnv(experiment="small")
    cfg = PendulumProtocolConfig(round_size=20, experiences=50, eval_episodes=1)
    return run_pendulum(Logged(pendulum_domain(env.config, 10, 10), log), env, cfg,
                        np.random.default_rng(0), explorer(), OrderRecorder(log))


def worm(log: list[Event]) -> Outcome:
    dom = Domain([Dim("heading", 0, 9, 1)], [Dim("gait", 0, 74, 1)])
    cfg = WormProtocolConfig(experiences=50, eval_every=20, eval_steps=2, eval_headings=1)
    return run_worm(Logged(dom, log), WormEnv(), cfg, np.random.default_rng(0), explorer(),
                    OrderRecorder(log))


def gridworld(log: list[Event]) -> Outcome:
    return run_gridworld(Logged(gridworld_domain(), log), GridWorldEnv(),
                         GridWorldProtocolConfig(experiences=50, eval_every=20),
                         np.random.default_rng(0), explorer(), OrderRecorder(log))


def gym(log: list[Event]) -> Outcome:
    env = gymnasium.make("MountainCar-v0")
    cfg = GymProtocolConfig(experiences=50, eval_every=20, eval_episodes=1,
                            max_episode_steps=10)
    return run_gym(Logged(gym_domain(env, bins=4), log), env, cfg, np.random.default_rng(0),
                   explorer(), OrderRecorder(log))


@pytest.mark.parametrize("protocol", [seller, pendulum, worm, gridworld, gym],
                         ids=lambda f: f.__name__)
def test_evaluating_comes_right_before_finish_and_evaluation(
        protocol: Callable[[list[Event]], Outcome]) -> None:
    log: list[Event] = []
    out = protocol(log)
    evaluations = [i for kind, i in log if kind == "evaluation"]
    assert evaluations == [h["index"] for h in out.history]
    assert evaluations == [20, 40, 50]
    assert [i for kind, i in log if kind == "evaluating"] == evaluations
    for k in evaluations:
        at = log.index(("evaluating", k))
        assert log[at - 1] == ("experience", k - 1)  # after the k-th experience ...
        assert log[at + 1:at + 3] == [("finish", -1), ("evaluation", k)]  # ... fit, judge
        if k < out.experiences:
            assert log[at + 3] == ("experience", k)  # and only then learning goes on
    assert sum(1 for kind, _ in log if kind == "experience") == out.experiences == 50


def test_null_recorder_is_a_recorder() -> None:
    rec: Recorder = NullRecorder()
    rec.evaluating(3)  # a no-op, as every other event
