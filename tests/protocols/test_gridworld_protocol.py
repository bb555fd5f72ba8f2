"""The bridge grid-world protocol: episodes, the explorer, evaluation and the thesis's example."""

from __future__ import annotations

import json
from typing import Any

import gymnasium
import numpy as np
import pytest

import mpq_cli.envs  # noqa: F401 - registers mpq/GridWorld-v0
from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.table import QTable
from mpq_cli.envs.gridworld import START, E, GridWorldEnv, N, S
from mpq_cli.protocols.base import BaseRecorder, Outcome
from mpq_cli.protocols.gridworld import (
    GridWorldProtocolConfig,
    evaluate_gridworld,
    gridworld_domain,
    run_gridworld,
)

from . import fakes


def explorer(seed: int = 0, epsilon: float = 0.1, kind: str = "epsilon_greedy") -> Explorer:
    return Explorer(ExplorationConfig(kind=kind, epsilon=epsilon), np.random.default_rng(seed))


class Recorder(BaseRecorder):
    def __init__(self) -> None:
        self.experiences: list[tuple[int, int, float, float, float, float, bool]] = []
        self.evaluations: list[int] = []
        self.evaluating_calls: list[int] = []

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.experiences.append((index, episode, float(s[0]), float(a[0]), r,
                                 float(s_next[0]), terminal))

    def evaluating(self, index: int) -> None:
        self.evaluating_calls.append(index)

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        assert self.evaluating_calls[-1:] == [index]  # announced before it ran
        self.evaluations.append(index)


class Scripted(fakes.Scripted):
    """Learns nothing; its greedy move is ``policy[cell]`` (N where not given)."""

    def __init__(self, policy: dict[int, int]) -> None:
        super().__init__(gridworld_domain(), lambda s: policy.get(int(s[0]), N))


def table() -> QTable:
    return QTable(gridworld_domain(), alpha=1.0, gamma=0.5)


def run(seed: int, cfg: GridWorldProtocolConfig, approx: Approximator | None = None,
        ex: Explorer | None = None, rec: Recorder | None = None) -> Outcome:
    return run_gridworld(approx if approx is not None else table(), GridWorldEnv(), cfg,
                         np.random.default_rng(seed), ex if ex is not None else explorer(seed),
                         rec)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_table_learns_the_way_to_the_bridge(seed: int) -> None:
    # thesis 2.2: the shortest way from A (12) to B (10) is four moves, worth the bridge's 8.
    # Q-learning is off-policy, so heavy exploration (epsilon 0.5: every one of 50 seeds
    # tried gets there within 1,000 experiences) still learns the greedy shortest path.
    rec = Recorder()
    out = run(seed, GridWorldProtocolConfig(experiences=1000, eval_every=250),
              ex=explorer(seed, 0.5), rec=rec)
    assert out.eval == {"return": 8.0, "steps": 4, "reached_bridge": True}
    assert out.experiences == 1000 and len(rec.experiences) == 1000
    assert [i for i, *_ in rec.experiences] == list(range(1000))
    assert [h["index"] for h in out.history] == [250, 500, 750, 1000] == rec.evaluations
    assert rec.experiences[-1][1] > 100  # many episodes, each from A
    assert all(e[2] == START for e, prev in zip(rec.experiences[1:], rec.experiences,
                                                strict=False) if e[1] != prev[1])
    json.dumps([out.eval, out.history])


def test_an_untrained_table_drives_into_the_water() -> None:
    res = evaluate_gridworld(table(), cap=100)
    assert res == {"return": -8.0, "steps": 2, "reached_bridge": False}  # N, N: 12, 7, 2


def test_epsilon_zero_follows_the_greedy_policy_and_restarts_at_a() -> None:
    rec = Recorder()
    run(3, GridWorldProtocolConfig(experiences=4), ex=explorer(3, 0.0), rec=rec)
    # ties go to N: 12 -> 7 -> water (2); Q(7, N) is now -8, so from A again: N, then S
    assert rec.experiences == [
        (0, 0, 12.0, float(N), 0.0, 7.0, False),
        (1, 0, 7.0, float(N), -8.0, 2.0, True),
        (2, 1, 12.0, float(N), 0.0, 7.0, False),
        (3, 1, 7.0, float(S), 0.0, 12.0, False),
    ]


def test_uniform_exploration_spreads_moves() -> None:
    rec = Recorder()
    run(4, GridWorldProtocolConfig(experiences=400), approx=Scripted({}),
        ex=explorer(4, kind="uniform"), rec=rec)
    counts = [sum(1 for e in rec.experiences if e[3] == m) for m in range(4)]
    assert min(counts) > 60  # the scripted greedy move alone would be N every time


def test_long_episodes_are_cut_without_a_terminal() -> None:
    loop = {START: N, 7: S}  # 12 <-> 7 forever
    rec = Recorder()
    cfg = GridWorldProtocolConfig(experiences=25, max_episode_steps=10)
    out = run(5, cfg, approx=Scripted(loop), ex=explorer(5, 0.0), rec=rec)
    assert [e[1] for e in rec.experiences] == [i // 10 for i in range(25)]
    assert not any(e[6] for e in rec.experiences)
    assert [e[2] for e in rec.experiences if e[0] % 10 == 0] == [START] * 3  # back at A
    assert out.eval == {"return": 0.0, "steps": 10, "reached_bridge": False}


def test_scripted_shortest_path_is_judged_exactly() -> None:
    path = {START: N, 7: E, 8: E, 9: E}
    assert evaluate_gridworld(Scripted(path), cap=100) == {
        "return": 8.0, "steps": 4, "reached_bridge": True}
    assert evaluate_gridworld(Scripted(path), cap=3)["reached_bridge"] is False


def test_runs_on_the_registered_wrapped_env() -> None:
    env = gymnasium.make("mpq/GridWorld-v0")
    out = run_gridworld(table(), env, GridWorldProtocolConfig(experiences=1000),
                        np.random.default_rng(0), explorer(0, 0.5))
    assert out.eval == {"return": 8.0, "steps": 4, "reached_bridge": True}


def test_same_seed_same_outcome() -> None:
    cfg = GridWorldProtocolConfig(experiences=300, eval_every=100)
    a, b = run(9, cfg), run(9, cfg)
    assert a == b and len(a.history) == 3


@pytest.mark.parametrize("kwargs, field", [
    ({"experiences": -1}, "experiences"),
    ({"eval_every": -5}, "eval_every"),
    ({"max_episode_steps": 0}, "max_episode_steps"),
])
def test_bad_settings_are_rejected(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        GridWorldProtocolConfig(**kwargs)
