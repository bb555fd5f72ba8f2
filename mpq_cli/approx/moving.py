"""Moving Prototypes Q-learning (Soto Santibáñez, "On-line Q-learner using Moving Prototypes",
thesis section 3.7): every experience updates a :class:`PrototypeTree` on-line with

    delta = alpha [r + gamma max_a' Q(s', a') - Q(s, a)]      (gamma max = 0 at terminal s')

and the tree ruptures, merges and respects its prototype budget as chapter 3 describes.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from mpq_cli.approx import _tree as K
from mpq_cli.approx.base import Approximator, Block, Update
from mpq_cli.approx.prototype_tree import TREE_CONSTRAINTS, InvariantError, PrototypeTree
from mpq_cli.constraints import STEP_SIZE, UNIT, Constraint, check, check_value
from mpq_cli.domain import Domain, Point

log = logging.getLogger(__name__)

__all__ = ["InvariantError", "MovingConfig", "MovingPrototypes", "PrototypeTree"]


@dataclass
class MovingConfig:
    """Settings of the Moving Prototypes approximator (``approx=moving``)."""

    capacity: int = 400
    """N: the most prototypes held at any time (thesis 3.2); at least 2**d."""
    breaking_threshold: float = 0.05
    """b_th: updates with |delta| <= b_th never rupture (thesis 3.7, step 2; what they do
    instead is ``small_updates``). By default a fraction of the range of values written
    (``threshold_scale``; docs/decisions.md D39)."""
    merging_threshold: float = 0.03
    """m_th: face-sharing leaves merge when no lost prototype is further than m_th from the
    merged leaf's interpolation (so Q moves by at most m_th anywhere). By default a
    fraction of the range of values written, like b_th."""
    schedule: str = "constant"
    """How b_th and m_th follow the fill ratio: "constant" or "rising"
    (th0 * (1 + schedule_gain * fill / (1 - fill + 1e-3)))."""
    schedule_gain: float = 1.0
    """Gain of the "rising" schedule."""
    merge_budget: int = 8
    """Most merge attempts per update (0 disables merging), so an update never stalls."""
    initial_value: float = 0.0
    """Q everywhere before learning (the thesis uses 0)."""
    threshold_scale: str = "range"
    """"range" (the default): b_th and m_th are fractions of the range of values the tree
    has been asked to hold (the initial value and every target), so one setting fits Q in
    tens of thousands of dollars and Q in [-1, 0]; "absolute": they are in Q's units."""
    make_room: str = "local"
    """How a rupture that does not fit makes room: "local" merges around the updated leaf and
    the round-robin cursor within m_th; "global" merges the cheapest pairs anywhere in the
    tree while each moves Q by less than the update's |delta|."""
    fallback: str = "spread"
    """How an update moves the corners of the leaf holding (s, a) when (s, a) is not one of
    them (small updates, the update after a rupture, and the one when no rupture fits):
    "spread" moves them so Q(s, a) gets exactly its target (w_c / sum w^2, not a
    non-expansion); "convex" moves each corner towards the target by its interpolation
    weight (Q stays within the values written); "counts" moves each corner by
    w_c / c_c of the error, where c_c, the corner's visit weight, sums the weights of the
    updates it has taken (1 at its own point), so a prototype averages what it was asked
    to be (docs/decisions.md D52)."""
    small_updates: str = "adjust"
    """An update with |delta| <= b_th: "adjust" (the default) moves Q(s, a) to its target
    through the owning leaf's corners by the ``fallback`` rule, without rupturing (unless
    the leaf spans several categories of a categorical dimension at (s, a): then it
    ruptures); "skip" changes nothing (thesis 3.7 step 2)."""
    criterion: str = "value"
    """What a merge costs and an update gains: "value", the change of Q itself; "policy",
    only the part of it that reaches max_a Q at that state (all Q-learning reads)."""
    rupture: str = "bisect"
    """Where a leaf ruptures: "point", a full cross at (s, a) (thesis 3.7); "halve"
    (docs/decisions.md D38), a full cross at the leaf's middle in the dimensions where
    (s, a) is inside; "bisect" (the default, D39), one cut at the middle of the dimension
    where the leaf is widest as a fraction of the domain. After "halve" or "bisect" Q(s, a)
    moves to its target in the smaller leaf (exactly at a corner, otherwise by the fallback
    rule). Categorical dimensions (the worm's gait codes) are cut at (s, a) itself."""
    rupture_evidence: int = 1
    """A leaf ruptures on the rupture_evidence-th update with |delta| > b_th it receives
    since it was made or merged; the ones before move the leaf's corners towards the target
    by the non-expansive convex rule, so one sample's error neither splits a leaf nor
    overshoots across it. 1 (the default) is the thesis's rule: rupture on the first. The
    seller's settings file sets 2 and the pendulum's and gym's 3, each with
    merging_threshold 0.01 (fewer prototypes, faster balancing); both cost the worm, which
    keeps 1 (docs/decisions.md D40, D52)."""

    constraints: ClassVar[dict[str, Constraint]] = TREE_CONSTRAINTS

    def __post_init__(self) -> None:
        check(self)  # the domain-dependent bound (capacity >= 2**d): PrototypeTree's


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
        self.tree = PrototypeTree(
            domain, capacity=cfg.capacity, breaking_threshold=cfg.breaking_threshold,
            merging_threshold=cfg.merging_threshold, schedule=cfg.schedule,
            merge_budget=cfg.merge_budget, schedule_gain=cfg.schedule_gain,
            initial_value=cfg.initial_value, threshold_scale=cfg.threshold_scale,
            make_room=cfg.make_room, fallback=cfg.fallback, small_updates=cfg.small_updates,
            criterion=cfg.criterion, rupture=cfg.rupture,
            rupture_evidence=cfg.rupture_evidence)
        if self.tree.slots < cfg.capacity:
            log.info("approx.capacity: %s is more than the grid's %s points, where prototypes "
                     "sit: the tree is sized for %s, and holds the same trees",
                     f"{cfg.capacity:,}", f"{self.tree.slots:,}", f"{self.tree.slots:,}")
        self._arrays = self.tree._arrays
        self._out = np.zeros(4)
        self._ns = domain.n_state
        self._na = domain.n_action_dims
        # the argument types learn() passes (_vec makes float64, 1-D, contiguous vectors)
        s, act = np.zeros(self._ns), np.zeros(self._na)
        self._q_update = K.bind(K.q_update, self._arrays, s, act, 0.0, s, False, self.alpha,
                                self.gamma, self._out)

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

    def greedy_search(self) -> K.GreedySearch:
        return self.tree.greedy_search()

    def learn(self, state: Point, action: Point, reward: float,
              next_state: Point, terminal: bool) -> Update:
        out = self._out
        self._q_update(self._arrays, self._vec(state, self._ns, "a state"),
                       self._vec(action, self._na, "an action"), float(reward),
                       self._vec(next_state, self._ns, "a next state"), bool(terminal),
                       self.alpha, self.gamma, out)
        return Update(float(out[0]), bool(out[1]))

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
        out = np.zeros((n, 5))
        K.q_update_batch(self._arrays, s, a, r, s2, t, self.alpha, self.gamma, out)
        return out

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
