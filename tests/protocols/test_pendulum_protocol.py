"""The pendulum protocol: rounds, stopping, the LSPI mode, determinism and the recorder."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Update
from mpq_cli.approx.lspi import LSPIApproximator, LSPIConfig
from mpq_cli.approx.moving import MovingPrototypes
from mpq_cli.domain import Dim, Domain, Point
from mpq_cli.envs.pendulum import PendulumEnv
from mpq_cli.protocols.base import BaseRecorder
from mpq_cli.protocols.pendulum import (
    PendulumProtocolConfig,
    pendulum_domain,
    run_pendulum,
)

from . import fakes

SMALL = PendulumProtocolConfig(eval_cap=200, eval_episodes=3, experiences=540)


def explorer(seed: int = 0, epsilon: float = 0.1, kind: str = "epsilon_greedy") -> Explorer:
    return Explorer(ExplorationConfig(kind=kind, epsilon=epsilon), np.random.default_rng(seed))


class Scripted(fakes.Scripted):
    """Learns nothing; its greedy action comes from a fixed rule on (angle, velocity)."""

    def __init__(self, domain: Domain, rule: str) -> None:
        super().__init__(domain, lambda s: _rule_action(rule, s))


def _rule_action(rule: str, state: Point) -> float:
    if rule == "push":
        return 2.0
    u = float(state[0]) + 0.3 * float(state[1])  # +50 N drives the angle negative
    return 2.0 if u > 0.02 else (0.0 if u < -0.02 else 1.0)


class Counting(BaseRecorder):
    def __init__(self) -> None:
        self.experiences = 0
        self.evaluations: list[int] = []
        self.evaluating_calls: list[int] = []
        self.episodes: set[int] = set()
        self.actions: list[float] = []

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        assert index == self.experiences
        self.experiences += 1
        self.episodes.add(episode)
        self.actions.append(float(a[0]))

    def evaluating(self, index: int) -> None:
        self.evaluating_calls.append(index)

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        assert self.evaluating_calls[-1:] == [index]  # announced before it ran
        self.evaluations.append(index)


def test_domain_ranges_are_whole_steps() -> None:
    env = PendulumEnv(experiment="big")
    d = pendulum_domain(env.config)
    assert [x.n for x in d.dims] == [101, 101, 3]
    assert math.isclose(d.state[0].low, -math.pi / 2)
    assert d.n_actions == 3


def test_perfect_policy_is_solved_after_one_round() -> None:
    env = PendulumEnv(experiment="small", noise=0.0)
    approx = Scripted(pendulum_domain(env.config), "pd")
    out = run_pendulum(approx, env, SMALL, np.random.default_rng(0), explorer())
    assert out.eval["solved_after"] == SMALL.round_size
    assert out.experiences == SMALL.round_size
    assert out.eval["balance_steps"] == SMALL.eval_cap
    assert out.eval["episodes_balanced"] == SMALL.eval_episodes
    assert len(out.history) == 1 and out.history[0]["index"] == SMALL.round_size
    assert approx.learned == SMALL.round_size and approx.finished == 1


def test_one_way_pusher_fails_and_spends_budget() -> None:
    env = PendulumEnv(experiment="small")
    approx = Scripted(pendulum_domain(env.config), "push")
    rec = Counting()
    out = run_pendulum(approx, env, SMALL, np.random.default_rng(1), explorer(), rec)
    assert out.eval["solved_after"] is None
    assert out.experiences == SMALL.experiences == approx.learned
    assert out.eval["balance_steps"] < 20
    assert out.eval["episodes_balanced"] == 0
    assert len(out.history) == SMALL.experiences // SMALL.round_size
    assert rec.experiences == out.experiences
    assert rec.evaluations == [h["index"] for h in out.history]
    assert len(rec.episodes) > 1  # random-action episodes do fall and restart


def test_lspi_mode_learns_all_samples_then_evaluates_once() -> None:
    env = PendulumEnv(experiment="small")
    approx = Scripted(pendulum_domain(env.config), "push")
    cfg = PendulumProtocolConfig(mode="once", experiences=500, eval_cap=200, eval_episodes=3)
    rec = Counting()
    out = run_pendulum(approx, env, cfg, np.random.default_rng(2), explorer(), rec)
    assert approx.learned == 500 and approx.finished == 1
    assert out.experiences == 500 and rec.experiences == 500
    assert len(out.history) == 1 and rec.evaluations == [500]


def test_lspi_approximator_runs_in_lspi_mode() -> None:
    env = PendulumEnv(experiment="small")
    approx = LSPIApproximator(pendulum_domain(env.config), LSPIConfig(basis="pendulum"))
    cfg = PendulumProtocolConfig(mode="once", experiences=500, eval_cap=200, eval_episodes=3)
    out = run_pendulum(approx, env, cfg, np.random.default_rng(3), explorer())
    assert out.experiences == 500
    assert 1 <= out.eval["balance_steps"] <= 200


def test_same_seed_same_outcome() -> None:
    def run(seed: int) -> Any:
        env = PendulumEnv(experiment="small")
        approx = MovingPrototypes(pendulum_domain(env.config))
        return run_pendulum(approx, env, PendulumProtocolConfig(
            eval_cap=100, eval_episodes=3, experiences=216), np.random.default_rng(seed),
            explorer())

    a, b = run(7), run(7)
    assert a == b


def test_moving_prototypes_runs_rounds() -> None:
    env = PendulumEnv(experiment="small")
    approx = MovingPrototypes(pendulum_domain(env.config))
    rec = Counting()
    cfg = PendulumProtocolConfig(eval_cap=200, eval_episodes=3, experiences=216)
    out = run_pendulum(approx, env, cfg, np.random.default_rng(4), explorer(), rec)
    assert rec.experiences == out.experiences <= 216
    assert 1 <= len(out.history) <= 2
    assert math.isfinite(out.eval["balance_steps"]) and out.eval["balance_steps"] >= 1
    assert approx.tuples > 0


def test_agent_actions_follow_the_explorer() -> None:
    env = PendulumEnv(experiment="small")
    approx = Scripted(pendulum_domain(env.config), "push")
    cfg = PendulumProtocolConfig(mode="once", experiences=300, eval_cap=50, eval_episodes=1,
                                 actions="agent")
    rec = Counting()
    run_pendulum(approx, env, cfg, np.random.default_rng(5), explorer(5, 0.0), rec)
    assert rec.actions == [2.0] * 300  # epsilon 0: always the greedy push
    rec = Counting()
    run_pendulum(approx, env, cfg, np.random.default_rng(5), explorer(5, kind="uniform"), rec)
    assert min(rec.actions.count(a) for a in (0.0, 1.0, 2.0)) > 50  # every action, often


def test_random_actions_ignore_the_explorer() -> None:
    def run(explorer_seed: int) -> tuple[list[float], Any]:
        env = PendulumEnv(experiment="small")
        approx = Scripted(pendulum_domain(env.config), "push")
        cfg = PendulumProtocolConfig(mode="once", experiences=300, eval_cap=50, eval_episodes=1)
        rec = Counting()
        ex = explorer(explorer_seed, 0.0)
        state = ex.rng.bit_generator.state
        out = run_pendulum(approx, env, cfg, np.random.default_rng(6), ex, rec)
        assert ex.rng.bit_generator.state == state
        return rec.actions, out

    a, b = run(1), run(2)
    assert a == b
    assert set(a[0]) == {0.0, 1.0, 2.0}  # uniformly random, not the scripted push


def test_bad_actions_mode_is_rejected() -> None:
    with pytest.raises(ValueError, match="actions"):
        PendulumProtocolConfig(actions="greedy")


class Everything(BaseRecorder):
    """Records every experience with the tuples held after it, and every evaluation; blocks
    end every ``cut`` experiences, as a logging recorder's would."""

    def __init__(self, approx: Any, cut: int) -> None:
        self.approx, self.cut = approx, cut
        self.rows: list[tuple[Any, ...]] = []
        self.evals: list[tuple[int, dict[str, Any]]] = []

    def block_end(self, start: int, stop: int) -> int:
        return min(stop, (start // self.cut + 1) * self.cut)

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self._row(index, episode, s, a, r, s_next, terminal, update, self.approx.tuples)

    def _row(self, *row: Any) -> None:
        index, episode, s, a, r, s2, t, update, tuples = row
        self.rows.append((index, int(episode), np.asarray(s).tolist(), np.asarray(a).tolist(),
                          float(r), np.asarray(s2).tolist(), bool(t), float(update[0]),
                          bool(update[1]), int(tuples)))

    def experience_block(self, start, episode, s, a, r, s_next, terminal, block) -> None:
        assert self.block_end(start, start + len(r)) == start + len(r)
        for k in range(len(r)):
            self._row(start + k, episode[k], s[k], a[k], r[k], s_next[k], terminal[k],
                      (block.delta[k], block.applied[k]), block.tuples[k])

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        self.evals.append((index, results))


@pytest.mark.parametrize("mode", ["rounds", "once"])
@pytest.mark.parametrize("name", ["moving", "table", "lspi", "tiles"])
def test_blocks_of_random_actions_are_one_step_at_a_time(name, mode):
    from mpq_cli import registry as R

    cfg = PendulumProtocolConfig(eval_cap=150, eval_episodes=2, experiences=432, mode=mode)
    runs = []
    for blocks in (True, False):
        env = PendulumEnv(experiment="small")
        spec = R.approx_spec(name)
        approx = spec.make(pendulum_domain(env.config), spec.config(), 0.5, 0.95)
        rec = Everything(approx, cut=50)
        rng = np.random.default_rng(3)
        out = run_pendulum(approx, env, cfg, rng, explorer(), rec, blocks=blocks)
        runs.append((out, rec.rows, rec.evals, rng.bit_generator.state, env.state,
                     approx.tuples, approx.snapshot()))
    (out, rows, evals, *rest), (out1, rows1, evals1, *rest1) = runs
    assert out == out1
    assert len(rows) == out.experiences and rows == rows1
    assert len({row[1] for row in rows}) > 3  # episodes end inside blocks
    assert evals == evals1 and rest == rest1


def _trained_tree(env: PendulumEnv, experiences: int, capacity: int = 400) -> MovingPrototypes:
    """Moving Prototypes after ``experiences`` random-action pendulum steps."""
    from mpq_cli.approx.moving import MovingConfig

    approx = MovingPrototypes(pendulum_domain(env.config), MovingConfig(capacity=capacity))
    rng = np.random.default_rng(1)
    s, _ = env.reset(seed=3, options={"state": [0.1, 0.0]})
    for _ in range(experiences):
        a = int(rng.integers(3))
        s2, r, terminated, _, _ = env.step(a)
        approx.learn(s, [float(a)], r, s2, terminated)
        s = s2 if not terminated else env.reset(options={"state": rng.uniform(-.2, .2, 2)})[0]
    return approx


@pytest.mark.parametrize("overrides", [
    {"experiment": "small"},
    {"experiment": "big"},
    {"experiment": "small", "noise": 0.0},
    # a grid narrower than the states visited: the observation is clipped on many steps
    {"experiment": "small", "velocity_range": (-0.5, 0.5), "angle_range": (-0.1, 0.1)},
])
def test_compiled_evaluation_is_the_step_by_step_one(overrides):
    from mpq_cli.protocols.pendulum import evaluate

    env = PendulumEnv(**overrides)
    approx = _trained_tree(env, 2500)
    starts = np.random.default_rng(5).uniform(-0.2, 0.2, (6, 2))
    seeds = [11, 12, 13, 14, 15, 16]
    outs = []
    for compiled in (False, True):
        before = approx.tree.stats["clipped_points"]
        judge = PendulumEnv(config=env.config)
        results = evaluate(approx, judge, starts, seeds, 1500, compiled=compiled)
        outs.append((results, judge.state, approx.tree.stats["clipped_points"] - before))
    assert outs[0] == outs[1]
    assert sum(outs[0][0]["steps"]) > 100  # episodes long enough to compare
    if "velocity_range" in overrides:
        assert outs[0][2] > 50  # clipped states are counted alike


def test_compiled_episode_leaves_odd_cases_to_the_step_by_step_loop():
    from mpq_cli.approx.moving import MovingConfig
    from mpq_cli.protocols.pendulum import _tree_episode

    env = PendulumEnv(experiment="small")
    approx = _trained_tree(env, 300)
    env.reset(seed=1, options={"state": [0.0, 0.0]})
    assert _tree_episode(approx.greedy_search(), env, 100) is not None
    env.reset(seed=1, options={"state": [float("nan"), 0.0]})
    assert _tree_episode(approx.greedy_search(), env, 100) is None
    assert math.isnan(env.state[0])  # nothing changed
    other = MovingPrototypes(Domain([Dim("x", 0, 1, 0.5)], [Dim("a", 0, 2, 1)]),
                             MovingConfig(capacity=8))
    assert _tree_episode(other.greedy_search(), env, 100) is None
    # a state gone NaN is reported as the step-by-step loop reports it
    from mpq_cli.protocols.pendulum import evaluate

    wild = PendulumEnv(experiment="small", gravity=1e300)
    for compiled in (False, True):
        with pytest.raises(ValueError, match="state coordinate 0 must be finite, got nan"):
            evaluate(approx, wild, np.array([[0.01, 0.0]]), [3], 50, compiled=compiled)
