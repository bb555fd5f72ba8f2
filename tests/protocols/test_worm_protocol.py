"""The worm protocol on tiny settings (a worm step costs about 1 ms)."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.table import QTable
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs.worm import WormConfig, WormEnv
from mpq_cli.protocols.base import BaseRecorder, Outcome
from mpq_cli.protocols.worm import WormProtocolConfig, run_worm, task_config

from . import fakes

TINY = WormProtocolConfig(experiences=300, eval_every=150, eval_steps=20, eval_headings=2,
                          reference=False)
STRAIGHT, LEFT = 32, 24
"""Gaits of our worm: 32 swims straight on fastest (about 0.37 m per step), 24 turns
counter-clockwise fastest (about 18 degrees per step)."""


def explorer(seed: int = 0, epsilon: float = 0.1, kind: str = "epsilon_greedy") -> Explorer:
    return Explorer(ExplorationConfig(kind=kind, epsilon=epsilon), np.random.default_rng(seed))


def worm_domain() -> Domain:
    return Domain([Dim("heading", 0, 9, 1)], [Dim("gait", 0, 74, 1)])


class Scripted(fakes.Scripted):
    """Learns nothing; its greedy gait is ``policy[heading bin]``."""

    def __init__(self, policy: list[int]) -> None:
        super().__init__(worm_domain(), lambda s: policy[int(s[0])])


# straight on while the target lies within 36 degrees either side, else turn left
STEER = [STRAIGHT if b in (4, 5) else LEFT for b in range(10)]


class CountingRecorder(BaseRecorder):
    def __init__(self) -> None:
        self.experiences: list[tuple[int, float, float, float]] = []
        self.evaluations: list[int] = []
        self.evaluating_calls: list[int] = []

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.experiences.append((index, float(s[0]), float(a[0]), float(s_next[0])))

    def evaluating(self, index: int) -> None:
        self.evaluating_calls.append(index)

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        assert self.evaluating_calls[-1:] == [index]  # announced before it ran
        self.evaluations.append(index)


def run(seed: int, recorder: CountingRecorder | None = None,
        cfg: WormProtocolConfig = TINY, approx: Approximator | None = None,
        ex: Explorer | None = None) -> Outcome:
    q = approx if approx is not None else QTable(worm_domain(), alpha=0.5, gamma=0.7)
    return run_worm(q, WormEnv(), cfg, np.random.default_rng(seed),
                    ex if ex is not None else explorer(seed), recorder)


def test_runs_records_and_evaluates_on_schedule() -> None:
    rec = CountingRecorder()
    out = run(0, rec)
    assert out.experiences == 300
    assert len(rec.experiences) == 300
    assert [i for i, *_ in rec.experiences] == list(range(300))
    assert [h["index"] for h in out.history] == [150, 300]
    assert rec.evaluations == [150, 300]
    for _, s, a, s_next in rec.experiences:
        assert s in range(10) and s_next in range(10) and a in range(75)
    for (_, _, _, s_next), (_, s, _, _) in zip(rec.experiences, rec.experiences[1:],
                                               strict=False):
        assert s == s_next  # one continuing trajectory
    assert len(out.eval["speeds"]) == 2
    assert math.isfinite(out.eval["speed"])
    assert all(math.isfinite(v) for v in out.eval["speeds"])
    assert out.eval["speed"] == np.mean(out.eval["speeds"])


def test_end_evaluation_when_steps_not_a_multiple() -> None:
    cfg = WormProtocolConfig(experiences=70, eval_every=30, eval_steps=5, eval_headings=1,
                             reference=False)
    out = run(1, cfg=cfg)
    assert [h["index"] for h in out.history] == [30, 60, 70]


def test_same_seed_same_outcome() -> None:
    a, b = run(7), run(7)
    assert a == b
    assert a.trajectories and a.eval == b.eval


def test_epsilon_zero_follows_the_greedy_gait() -> None:
    policy = [(7 * b + 3) % 75 for b in range(10)]
    rec = CountingRecorder()
    cfg = WormProtocolConfig(experiences=200, eval_every=0, eval_steps=2, eval_headings=1,
                             variants=[], reference=False)
    run(2, rec, cfg, Scripted(policy), explorer(2, 0.0))
    assert [a for _, _, a, _ in rec.experiences] == [float(policy[int(s)])
                                                      for _, s, _, _ in rec.experiences]


def test_uniform_exploration_spreads_gaits() -> None:
    rec = CountingRecorder()
    cfg = WormProtocolConfig(experiences=300, eval_every=0, eval_steps=2, eval_headings=1,
                             variants=[], reference=False)
    run(3, rec, cfg, Scripted([0] * 10), explorer(3, kind="uniform"))
    assert len({a for _, _, a, _ in rec.experiences}) > 60  # of 75; greedy would use one


def test_final_evaluation_has_the_variants_and_trajectories() -> None:
    rec = CountingRecorder()
    out = run(4, rec)
    for key in ("speed", "speed_minus_x", "speed_circle"):
        assert math.isfinite(out.eval[key])
        assert out.history[-1][key] == out.eval[key]
    for key in ("speeds_minus_x", "speeds_circle"):
        assert out.eval[key] == [out.eval[key.replace("speeds", "speed")]]  # one episode
    assert "speed_minus_x" not in out.history[0]  # the variants judge the trained agent only
    assert set(out.trajectories) == {"x", "minus_x", "circle"}
    for path in out.trajectories.values():
        assert len(path) == TINY.eval_steps + 1  # the start, then one point per step
        assert all(len(p) == 2 and all(math.isfinite(v) for v in p) for p in path)
        assert path[0] == pytest.approx([0.0, 0.0], abs=1e-9)
    json.dumps([out.eval, out.history, out.trajectories])


def test_no_variants_means_plus_x_only() -> None:
    cfg = WormProtocolConfig(experiences=10, eval_every=0, eval_steps=3, eval_headings=1,
                             variants=[], reference=False)
    out = run(5, cfg=cfg)
    assert set(out.eval) == {"speed", "speeds"}
    assert set(out.trajectories) == {"x"}


def test_variant_tasks_steer_the_same_policy_elsewhere() -> None:
    # the thesis (4.3.2): started heading +x, the -x task makes the worm turn round and swim
    # back; the circle task makes it curve counter-clockwise
    cfg = WormProtocolConfig(experiences=0, eval_steps=40, eval_headings=1, reference=False)
    out = run(6, cfg=cfg, approx=Scripted(STEER))
    x, minus_x, circle = (np.array(out.trajectories[k]) for k in ("x", "minus_x", "circle"))
    assert x[-1, 0] > 10 and abs(x[-1, 1]) < 3
    assert minus_x[-1, 0] < -5
    assert circle[-1, 1] > 5 and circle[-1, 0] < 0.8 * x[-1, 0]


def test_minus_x_starts_with_the_head_at_plus_x() -> None:
    # thesis 4.3.2: placed heading +x, a worm that ignores its heading swims away from a -x
    # target; the x trajectory is the same swim, so its progress is the -x task's loss
    cfg = WormProtocolConfig(experiences=0, eval_steps=10, eval_headings=3, reference=False)
    out = run(7, cfg=cfg, approx=Scripted([STRAIGHT] * 10))
    assert out.trajectories["minus_x"] == out.trajectories["x"]  # same start, same gaits
    x = np.array(out.trajectories["x"])
    assert x[-1, 0] - x[0, 0] > 1.0
    assert out.eval["speed_minus_x"] < -0.1  # about minus the +x progress per step
    assert out.eval["speed_circle"] != pytest.approx(out.eval["speed_minus_x"], rel=1e-3)


def test_task_configs() -> None:
    cfg = WormProtocolConfig(circle_rate=5.0)
    base = WormConfig(lateral_penalty=0.5)
    assert task_config(base, "x", cfg) == base
    assert task_config(base, "minus_x", cfg).offset == 180.0
    assert task_config(base, "minus_x", cfg).lateral_penalty == 0.5
    assert task_config(base, "circle", cfg).offset_rate == 5.0
    assert task_config(base, "circle", cfg).offset == 0.0


@pytest.mark.parametrize("kwargs, field", [
    ({"variants": ["minus_y"]}, "variants"),
    ({"variants": ["circle", "circle"]}, "variants"),
    ({"circle_rate": 0.0}, "circle_rate"),
    ({"eval_steps": 0}, "eval_steps"),
    ({"experiences": -1}, "experiences"),
    ({"trajectory_heading": math.nan}, "trajectory_heading"),
])
def test_bad_settings_are_rejected(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        WormProtocolConfig(**kwargs)


def test_the_reference_is_the_best_fixed_gait_per_bin_judged_alike() -> None:
    from mpq_cli.envs.worm import best_fixed_gaits

    best = best_fixed_gaits(cycles=2)
    table = [best[b][0] for b in range(10)]
    cfg = WormProtocolConfig(experiences=0, eval_steps=8, eval_headings=2, variants=[],
                             reference_cycles=2)
    out = run(3, cfg=cfg, approx=Scripted(table))
    # a policy that is the reference table scores exactly the reference
    assert out.eval["reference_gaits"] == table
    assert out.eval["reference_speed"] == out.eval["speed"]
    worse = run(3, cfg=cfg, approx=Scripted([0] * 10))
    assert worse.eval["reference_speed"] == out.eval["reference_speed"]
    assert worse.eval["speed"] < worse.eval["reference_speed"]
