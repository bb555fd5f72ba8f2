"""Stand-in approximators for the protocol tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mpq_cli.approx.base import Approximator, Update
from mpq_cli.domain import Domain, Point


class Scripted(Approximator):
    """Learns nothing; its greedy action is ``choose(state)``. Counts ``learn`` and ``finish``
    calls."""

    def __init__(self, domain: Domain, choose: Callable[[Point], float]) -> None:
        self.domain = domain
        self._choose = choose
        self.learned = 0
        self.finished = 0

    def value(self, state: Point, action: Point) -> float:
        return 0.0

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        return (float(self._choose(state)),), 0.0

    def learn(self, state: Point, action: Point, reward: float, next_state: Point,
              terminal: bool) -> Update:
        self.learned += 1
        return Update(0.0, False)

    def finish(self) -> None:
        self.finished += 1

    @property
    def tuples(self) -> int:
        return 0

    def snapshot(self) -> dict[str, Any]:
        return {}
