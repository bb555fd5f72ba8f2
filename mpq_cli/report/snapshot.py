"""The points a Q map of a logged Moving Prototypes snapshot shows (the report's Q maps):
:func:`plane_axes`. The snapshot itself is read back by :func:`q_from_snapshot`
(:mod:`mpq_cli.log.snapshot_q`, shared with the log writer's ``/approx/partition``)."""

from __future__ import annotations

import math

import numpy as np

from mpq_cli.log.snapshot_q import SnapshotQ, q_from_snapshot

__all__ = ["GRID_MAX", "MAX_ACTIONS", "SnapshotQ", "plane_axes", "q_from_snapshot"]

GRID_MAX = 200
"""Most heat-map points per axis: every grid point, or this many evenly spaced ones."""

MAX_ACTIONS = 1024
"""Most action grid points the heat map maximises over."""


def plane_axes(q: SnapshotQ) -> list[np.ndarray] | None:
    """The grid indices a heat map evaluates: the plane's two dims subsampled to at most
    GRID_MAX points, every action point beyond them; None if the domain has no such plane."""
    if q.d != 2 and not (q.n_state == 2
                         and math.prod(q.shape[2:]) <= MAX_ACTIONS):
        return None

    def sample(n: int) -> np.ndarray:
        if n <= GRID_MAX:
            return np.arange(n)
        return np.unique(np.rint(np.linspace(0, n - 1, GRID_MAX)).astype(np.int64))

    return [sample(q.shape[0]), sample(q.shape[1])] + [np.arange(n) for n in q.shape[2:]]


