"""The explicit table (thesis 4.1.2.1): one Q value per grid point of the domain, updated by
standard Q-learning (Watkins 1989; thesis section 2.2):

    Q(s, a) <- Q(s, a) + alpha [r + gamma max_a' Q(s', a') - Q(s, a)]

with gamma max = 0 at terminal s'.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx.base import Approximator, Block, Update, check_memory
from mpq_cli.constraints import STEP_SIZE, UNIT, Constraint, Interval, check, check_value
from mpq_cli.domain import Domain, Point, finite_reward, finite_rewards
from mpq_cli.logfields import COUNT, TREE_PARTS, LogFields
from mpq_cli.registry import ApproxSpec

announce_compiles()  # one line on stderr if numba compiles this module's kernels


@njit(cache=True)
def _q_learning(q, s, a, r, s2, terminal, alpha, gamma, delta):  # pragma: no cover - compiled
    """``QTable.learn`` over rows, on ``q`` as ``(states, actions)`` with flat indices; the
    same floating-point operations in the same order, so the values are identical."""
    for k in range(r.shape[0]):
        future = 0.0
        if not terminal[k]:
            future = gamma * np.max(q[s2[k]])
        step = alpha * (r[k] + future - q[s[k], a[k]])
        q[s[k], a[k]] += step
        delta[k] = step


@dataclass
class TableConfig:
    """Settings of the explicit table (``approx=table``)."""

    initial_value: float = 0.0
    """Q in every cell before learning (the thesis uses 0)."""

    constraints: ClassVar[dict[str, Constraint]] = {"initial_value": Interval(float)}

    def __post_init__(self) -> None:
        check(self)


def _coords(v: Point) -> list[float]:
    """A state's or an action's coordinates as a list of numbers (one look-up's path)."""
    if isinstance(v, list | tuple):
        return list(v)
    return np.asarray(v, dtype=np.float64).reshape(-1).tolist()  # type: ignore[no-any-return]


class QTable(Approximator):
    """Q-learning with a dense array over the domain's grid (state dims, then action dims)."""

    held = "cells"
    in_hand = 1

    def __init__(self, domain: Domain, config: TableConfig | None = None,
                 alpha: float = 0.5, gamma: float = 0.7) -> None:
        self.domain = domain
        self.config = config if config is not None else TableConfig()
        self.alpha = float(check_value("alpha", alpha, STEP_SIZE))
        self.gamma = float(check_value("gamma", gamma, UNIT))
        points = math.prod(domain.shape)
        check_memory(None, f"the table of the grid's {points:,} points", 8 * points,
                     "choose a coarser grid (env.*) or another approximator")
        self.q = np.full(domain.shape, float(self.config.initial_value))
        self.clipped = 0
        self._ns = domain.n_state
        self._na = domain.n_action_dims
        self._n_actions = domain.n_actions
        # load learn_block's compiled loop now (from numba's cache, or compile it), as Moving
        # Prototypes binds its kernels when it is built: not in the middle of the first block
        i, f = np.zeros(0, dtype=np.int64), np.zeros(0)
        _q_learning(np.zeros((1, 1)), i, i, f, i, np.zeros(0, dtype=np.bool_), 0.5, 0.5, f)

    def _cell(self, state: Point, action: Point) -> tuple[int, ...]:
        coords = _coords(state) + _coords(action)
        if len(coords) != self.domain.d:
            raise ValueError(f"domain: a point has {self.domain.d} coordinates, "
                             f"got shape ({len(coords)},)")
        idx, clipped = self.domain.cell(coords)
        self.clipped += clipped
        return idx

    def _state_cell(self, state: Point) -> tuple[int, ...]:
        coords = _coords(state)
        if len(coords) != self._ns:
            raise ValueError(f"domain: a state has {self._ns} coordinates, got {len(coords)}")
        idx, clipped = self.domain.cell(coords)
        self.clipped += clipped
        return idx

    def value(self, state: Point, action: Point) -> float:
        return float(self.q[self._cell(state, action)])

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        row = self.q[self._state_cell(state)].reshape(-1)  # flat action index, C order
        best = int(np.argmax(row))  # the first maximum: ties go to the lowest index
        return self.domain.action_point(best), float(row[best])

    def greedy_index(self, state: Point) -> int:
        return int(np.argmax(self.q[self._state_cell(state)].reshape(-1)))

    def learn(self, state: Point, action: Point, reward: float, next_state: Point,
              terminal: bool) -> Update:
        cell = self._cell(state, action)
        future = 0.0 if terminal else self.gamma * float(self.q[self._state_cell(next_state)].max())
        delta = self.alpha * (finite_reward(reward) + future - float(self.q[cell]))
        self.q[cell] += delta
        return Update(delta, True)

    def learn_block(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray) -> Block:
        dom = self.domain
        ns, na = self._ns, self._na
        s = np.asarray(states, dtype=np.float64).reshape(-1, ns)
        n = s.shape[0]
        a = np.asarray(actions, dtype=np.float64).reshape(n, na)
        s2 = np.asarray(next_states, dtype=np.float64).reshape(n, ns)
        term = np.asarray(terminals, dtype=np.bool_).reshape(n)
        r = np.asarray(rewards, dtype=np.float64).reshape(n)
        finite_rewards(r)  # before any row is learnt
        si, s_clipped = dom.grid_index(s)
        ai, a_clipped = dom.grid_index(a, ns)
        s2i, s2_clipped = dom.grid_index(s2)
        # learn() snaps (s, a) as one point and s' only when it bootstraps from it
        self.clipped += int(np.sum(s_clipped | a_clipped)) + int(np.sum(s2_clipped & ~term))
        shape = dom.shape
        flat_s = np.ravel_multi_index(tuple(si.T), shape[:ns]).astype(np.int64)
        flat_a = np.ravel_multi_index(tuple(ai.T), shape[ns:]).astype(np.int64)
        flat_s2 = np.ravel_multi_index(tuple(s2i.T), shape[:ns]).astype(np.int64)
        delta = np.zeros(n)
        q = self.q.view()
        q.shape = (-1, self._n_actions)  # a view of the table (raises if it needed a copy)
        _q_learning(q, flat_s, flat_a, r, flat_s2, term, self.alpha, self.gamma, delta)
        return Block(delta, np.ones(n, dtype=np.bool_), np.full(n, self.tuples, dtype=np.int64))

    @property
    def tuples(self) -> int:
        """Cells plus the one experience in hand (thesis 4.1.4)."""
        return int(self.q.size) + 1

    def snapshot(self) -> dict[str, Any]:
        return {
            "approx": "table",
            "config": asdict(self.config),
            "shape": list(self.q.shape),
            "dims": [d.name for d in self.domain.dims],
            "values": self.q.tolist(),
            "tuples": self.tuples,
            "clipped_points": self.clipped,
        }


COMPONENT = ApproxSpec(
    name="table", config=TableConfig, make=QTable, label="explicit table", colour="tab:orange",
    snapshot=LogFields(properties={
        "shape": {"type": "array", "items": COUNT,
                  "description": "the Q array's shape (the grid's sizes)"},
        "dims": {**TREE_PARTS["dims"], "description": "the dimensions' names"},
        "values": {"type": "array", "items": {"$ref": "#/definitions/grid"},
                   "description": "Q over the grid, nested by dimension"},
        "clipped_points": {**COUNT, "description": "points outside the grid, clipped to it"},
    }, required=("shape", "dims", "values", "clipped_points")))
"""``approx=table``: its registration (mpq_cli.registry)."""
