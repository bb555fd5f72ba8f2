"""The tree's greedy search for compiled callers outside ``approx/`` (the pendulum's compiled
evaluation episode): the part of the private kernels they may use. ``GreedySearch`` is what
``Approximator.greedy_search()`` returns; ``snap`` and ``max_over_actions`` take its arrays."""

from __future__ import annotations

from mpq_cli.approx._tree import GreedySearch, max_over_actions, snap

__all__ = ["GreedySearch", "max_over_actions", "snap"]
