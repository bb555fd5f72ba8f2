"""Moving Prototypes Q-learning (Soto Santibáñez, "On-line Q-learner using Moving Prototypes",
thesis section 3.7): every experience updates a :class:`PrototypeTree` on-line with

    delta = alpha [r + gamma max_a' Q(s', a') - Q(s, a)]      (gamma max = 0 at terminal s')

and the tree ruptures, merges and respects its prototype budget as chapter 3 describes.
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np

from mpq_cli.approx.base import Approximator, Block, Update
from mpq_cli.approx.prototype_tree import InvariantError, PrototypeTree
from mpq_cli.approx.tree_config import MovingConfig
from mpq_cli.constraints import STEP_SIZE, UNIT, check_value
from mpq_cli.domain import Domain, Point
from mpq_cli.logfields import COUNT, TREE_PARTS, TREE_STATS, LogFields
from mpq_cli.registry import ApproxSpec

if TYPE_CHECKING:
    from mpq_cli.approx._tree import GreedySearch

log = logging.getLogger(__name__)

__all__ = ["InvariantError", "MovingConfig", "MovingPrototypes", "PrototypeTree"]


class MovingPrototypes(Approximator):
    """Q-learning with a Moving Prototypes tree as the Q-function."""

    held = "prototypes"
    in_hand = 1

    def __init__(self, domain: Domain, config: MovingConfig | None = None,
                 alpha: float = 0.5, gamma: float = 0.7) -> None:
        cfg = config if config is not None else MovingConfig()
        self.domain = domain
        self.config = cfg
        self.alpha = float(check_value("alpha", alpha, STEP_SIZE))
        self.gamma = float(check_value("gamma", gamma, UNIT))
        self.tree = PrototypeTree(domain, cfg)
        if self.tree.slots < cfg.capacity:
            log.info("approx.capacity: %s is more than the grid's %s points, where prototypes "
                     "sit: the tree is sized for %s, and holds the same trees",
                     f"{cfg.capacity:,}", f"{self.tree.slots:,}", f"{self.tree.slots:,}")
        self._ns = domain.n_state
        self._na = domain.n_action_dims

    def _vec(self, v: Point, n: int, what: str) -> np.ndarray:
        a = np.ascontiguousarray(v, dtype=np.float64).reshape(-1)
        if a.shape[0] != n:
            raise ValueError(f"{what} has {n} coordinates, got {a.shape[0]}")
        return a

    def value(self, state: Point, action: Point) -> float:
        return self.tree.value(np.concatenate([self._vec(state, self._ns, "a state"),
                                               self._vec(action, self._na, "an action")]))

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        return self.tree.max_over_actions(self._vec(state, self._ns, "a state"))

    def greedy_index(self, state: Point) -> int:
        return self.tree.greedy_index(state)

    def greedy_search(self) -> GreedySearch:
        return self.tree.greedy_search()

    def learn(self, state: Point, action: Point, reward: float,
              next_state: Point, terminal: bool) -> Update:
        delta, applied = self.tree.learn(
            self._vec(state, self._ns, "a state"), self._vec(action, self._na, "an action"),
            reward, self._vec(next_state, self._ns, "a next state"), terminal, self.alpha,
            self.gamma)
        return Update(delta, applied)

    def learn_batch(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray) -> np.ndarray:
        """``learn`` over rows, in order, in one compiled call. Returns ``(n, 5)`` rows of
        ``(delta, applied, Q(s, a) before, max Q(s', .), prototypes after)``."""
        s = np.ascontiguousarray(states, dtype=np.float64).reshape(-1, self._ns)
        n = s.shape[0]
        a = np.ascontiguousarray(actions, dtype=np.float64).reshape(n, self._na)
        r = np.ascontiguousarray(rewards, dtype=np.float64).reshape(n)
        s2 = np.ascontiguousarray(next_states, dtype=np.float64).reshape(n, self._ns)
        t = np.ascontiguousarray(terminals, dtype=np.bool_).reshape(n)
        return self.tree.learn_batch(s, a, r, s2, t, self.alpha, self.gamma)

    def learn_block(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray) -> Block:
        out = self.learn_batch(states, actions, rewards, next_states, terminals)
        return Block(out[:, 0].copy(), out[:, 1] != 0.0, out[:, 4].astype(np.int64) + 1)

    @property
    def tuples(self) -> int:
        """Prototypes plus the one experience in hand (thesis 4.1.4)."""
        return self.tree.n_prototypes + 1

    def stats(self) -> dict[str, int | float]:
        tree = self.tree
        return {"tuples": int(self.tuples), "prototypes": int(tree.n_prototypes),
                "leaves": int(tree.n_leaves), **tree.stats}

    def snapshot(self) -> dict[str, Any]:
        snap = self.tree.snapshot()
        snap["approx"] = "moving"
        snap["config"] = asdict(self.config)
        snap["tuples"] = self.tuples
        return snap


COMPONENT = ApproxSpec(
    name="moving", config=MovingConfig, make=MovingPrototypes, label="Moving Prototypes",
    colour="tab:blue", tree_snapshot=True,
    snapshot=LogFields(properties={
        "dims": {**TREE_PARTS["dims"],
                 "description": "the grid's dimensions, states first, then actions"},
        "leaves": {**TREE_PARTS["leaves"], "description": "the leaves' boxes"},
        "prototypes": {**TREE_PARTS["prototypes"], "description": "the prototypes"},
        "counts": {**TREE_PARTS["counts"],
                   "description": "prototypes, leaves, nodes, capacity"},
        "thresholds": {**TREE_PARTS["thresholds"],
                       "description": "b_th and m_th as they are now"},
        "stats": {**TREE_PARTS["stats"], "description": "the tree's counters"},
    }, required=tuple(TREE_PARTS)),
    stats=LogFields(properties={name: COUNT for name in ("prototypes", "leaves", *TREE_STATS)},
                    required=("prototypes", "leaves", *TREE_STATS)))
"""``approx=moving``: its registration (mpq_cli.registry)."""
