"""The worm protocol on tiny settings (a worm step costs about 1 ms)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpq_cli.approx.base import Update
from mpq_cli.approx.table import QTable
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs.worm import WormEnv
from mpq_cli.protocols.base import Outcome
from mpq_cli.protocols.worm import WormProtocolConfig, run_worm

TINY = WormProtocolConfig(steps=300, eval_every=150, eval_steps=20, eval_headings=2)


class CountingRecorder:
    def __init__(self) -> None:
        self.experiences: list[tuple[int, float, float, float]] = []
        self.evaluations: list[int] = []

    def experience(self, index: int, episode: int, s: np.ndarray, a: np.ndarray, r: float,
                   s_next: np.ndarray, terminal: bool, update: Update) -> None:
        self.experiences.append((index, float(s[0]), float(a[0]), float(s_next[0])))

    def evaluation(self, index: int, results: dict[str, Any]) -> None:
        self.evaluations.append(index)


def run(seed: int, recorder: CountingRecorder | None = None,
        cfg: WormProtocolConfig = TINY) -> Outcome:
    dom = Domain([Dim("heading", 0, 9, 1)], [Dim("gait", 0, 74, 1)])
    return run_worm(QTable(dom, alpha=0.5, gamma=0.7), WormEnv(), cfg,
                    np.random.default_rng(seed), recorder)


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
    cfg = WormProtocolConfig(steps=70, eval_every=30, eval_steps=5, eval_headings=1)
    out = run(1, cfg=cfg)
    assert [h["index"] for h in out.history] == [30, 60, 70]


def test_same_seed_same_outcome() -> None:
    a, b = run(7), run(7)
    assert a.eval == b.eval
    assert a.history == b.history
