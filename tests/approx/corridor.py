"""The corridor every approximator's tests learn on: cells 0..4, actions -1 / 0 / +1;
reaching cell 4 pays 1 and ends the episode."""

from __future__ import annotations

from mpq_cli.domain import Dim, Domain

DOMAIN = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("move", -1, 1, 1)])


def step(x: float, a: float) -> tuple[float, float, bool]:
    """``(next cell, reward, terminal)`` for move ``a`` from cell ``x``."""
    nxt = float(min(max(x + a, 0), 4))
    return nxt, (1.0 if nxt == 4 else 0.0), nxt == 4
