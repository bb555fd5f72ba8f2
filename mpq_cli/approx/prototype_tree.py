"""The Moving Prototypes regression tree (Soto Santibáñez, "On-line Q-learner using Moving
Prototypes", ch. 3): a k-d tree whose leaves interpolate value prototypes at their corners,
ruptured where Q needs detail and merged where it is flat, within a fixed prototype budget.

The arrays and the compiled operations live in the private package ``_tree``; this class
owns them, converts between real coordinates and grid indices, and checks the invariants.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import fields, replace
from typing import Any

import numpy as np

from mpq_cli.approx import _tree as K
from mpq_cli.approx.base import check_memory
from mpq_cli.approx.tree_config import MovingConfig
from mpq_cli.constraints import FieldError
from mpq_cli.domain import Domain, Point, check_experiences, coordinate_error

__all__ = ["THESIS_RULES", "InvariantError", "PrototypeTree"]

THESIS_RULES = MovingConfig(breaking_threshold=0.0, merging_threshold=0.01,
                            threshold_scale="absolute", small_updates="skip", rupture="point")
"""The tree as thesis 3.7 describes it: a leaf ruptures with a full cross at the update's
point on every update above b_th (0), thresholds are in Q's units and updates below b_th
change nothing; merges within m_th = 0.01."""

# Linear grid keys are int64; keep well clear of overflow.
_MAX_GRID_POINTS = 2**62
# 2**d corners per leaf: beyond this the per-leaf work is unreasonable.
_MAX_DIMS = 12


class InvariantError(AssertionError):
    """A soundness rule of thesis 3.6, or a bookkeeping invariant of the tree, is broken."""


class PrototypeTree:
    """Q over a :class:`~mpq_cli.domain.Domain` as a Moving Prototypes tree.

    Parameters
    ----------
    domain:
        The box (state dims then action dims) and its grid.
    config:
        The tree's settings (:class:`~mpq_cli.approx.tree_config.MovingConfig`, each
        documented there): the same class, with the same defaults, as ``approx=moving``'s.
    **overrides:
        Any of its fields, replacing ``config``'s (``PrototypeTree(domain, capacity=64)``).

    The thesis's own rules (thesis 3.7: rupture at the point, thresholds in Q's units, updates
    below b_th skipped) are ``PrototypeTree(domain, THESIS_RULES)``.
    """

    def __init__(self, domain: Domain, config: MovingConfig | None = None,
                 **overrides: Any) -> None:
        d = domain.d
        if d > _MAX_DIMS:
            raise ValueError(f"domain: at most {_MAX_DIMS} dimensions are supported, got {d}")
        if math.prod(domain.shape) >= _MAX_GRID_POINTS:
            raise ValueError("domain: the grid has too many points for 64-bit point keys")
        base = config if config is not None else MovingConfig()
        unknown = sorted(set(overrides) - {f.name for f in fields(MovingConfig)})
        if unknown:
            raise TypeError(f"PrototypeTree: unknown setting {unknown[0]!r}")
        cfg = replace(base, **overrides) if overrides else base  # replace() checks it again
        capacity = cfg.capacity
        if capacity < 2**d:  # the one bound that depends on the domain
            raise FieldError("capacity", f"{capacity} is too small to hold one leaf's {2**d} "
                                         f"corner prototypes")

        # prototypes sit at distinct grid points, so the arrays hold min(capacity, points)
        # (K.prototype_slots): a larger capacity holds the same trees, in less memory
        check_memory("capacity", f"capacity {int(capacity):,} makes a tree of "
                     f"{K.prototype_slots(capacity, domain.shape):,} prototypes that",
                     K.tree_bytes(capacity, domain.shape, K.stat_slots(cfg), cfg.stat_bins),
                     "choose a smaller capacity")

        self.domain = domain
        self.config = cfg
        """The settings the tree was made with."""
        self.capacity = int(capacity)
        self.slots = K.prototype_slots(self.capacity, domain.shape)
        """Prototypes the arrays hold: the capacity, or the grid's points where fewer."""
        self.schedule = cfg.schedule
        self.merge_budget = int(cfg.merge_budget)
        self._d = d
        # The arrays and their sizes: _tree.allocate. The kernels write them; this
        # class reads them (and counts the points it snaps itself in C_CLIPS).
        self._arrays = K.allocate(
            cfg, domain.shape, domain.lows(), domain.resolutions(), domain.n_state,
            sum(1 << i for i, dim in enumerate(domain.dims) if dim.categorical))
        t = self._arrays
        # plain-float copies for max_over_actions' snapping, and its index buffer
        self._lo = [float(v) for v in t.dlow]
        self._res = [float(v) for v in t.dres]
        self._top = [int(v) for v in t.dtop]
        self._xbuf = np.zeros(d, dtype=np.int64)
        # adjust, bound to its argument types (an index vector is always int64, 1-D and
        # contiguous: Domain.index) on the first adjust(): learners update through q_update,
        # and compiling adjust on its own costs 2.6 s of a first run that never calls it
        self._adjust: Callable[..., Any] | None = None
        # the Q-learning update, bound likewise on the first learn()
        self._q_update: Callable[..., Any] | None = None
        self._out = np.zeros(4)
        # the greedy search, bound to the tree's own arrays: it runs on every step of an
        # evaluation or an on-line protocol
        self._max_args = (t.ni, t.nb, t.pv, t.state, t.settings, t.dtop, self._xbuf)
        self._max = K.bind(K.max_over_actions, *self._max_args)
        ns = domain.n_state
        self._ns = ns
        # C-order strides of the action grid, for the flat action index
        sizes = [dim.n for dim in domain.action]
        self._astrides = [math.prod(sizes[k + 1:]) for k in range(len(sizes))]

    # ------------------------------------------------------------------------------- look-ups
    def _index(self, point: Point) -> np.ndarray:
        x, clipped = self.domain.index(point)
        if clipped:
            self._arrays.counters[K.C_CLIPS] += 1
        return x

    def value(self, point: Point) -> float:
        """Q at ``point`` (state coords then action coords), snapped to the grid."""
        t = self._arrays
        return float(K.value_at(t.ni, t.pv, t.state, self._index(point)))

    def values(self, points: np.ndarray) -> np.ndarray:
        """Q at each row of ``points`` (``(n, d)`` real coordinates), snapped and clipped."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, self._d)
        xs, clipped = self.domain.grid_index(pts)
        self._arrays.counters[K.C_CLIPS] += int(clipped.sum())
        out = np.empty(len(xs))
        t = self._arrays
        K.values_of(t.ni, t.pv, t.state, xs, out)
        return out

    def grid_values(self) -> np.ndarray:
        """Q at every grid point, shaped like ``domain.shape`` (only sensible on small grids)."""
        axes = np.meshgrid(*(np.arange(n) for n in self.domain.shape), indexing="ij")
        xs = np.stack([a.ravel() for a in axes], axis=1).astype(np.int64)
        out = np.empty(len(xs))
        t = self._arrays
        K.values_of(t.ni, t.pv, t.state, xs, out)
        return out.reshape(self.domain.shape)

    def _search(self, state: Point) -> float:
        """``max_a Q(state, a)``, with the state's grid indices and the winning action's left
        in ``self._xbuf``: the greedy search behind ``max_over_actions`` and
        ``greedy_index``."""
        ns = self._ns
        if isinstance(state, np.ndarray):
            if state.ndim != 1:
                raise ValueError(f"a state has {ns} coordinates, got shape {state.shape}")
            state = state.tolist()  # plain floats: cheaper to read one by one
        if len(state) != ns:
            raise ValueError(f"a state has {ns} coordinates, got shape {np.shape(state)}")
        # snap in plain floats (a greedy step is on every evaluation step's path); round()
        # rounds half to even, as np.rint in Domain.grid_index does. Domain.cell does the
        # same, but calling it here costs 0.6 us a greedy step (1.9 -> 2.5 us)
        x = self._xbuf
        clipped = False
        for i in range(ns):
            c = float(state[i])
            if not math.isfinite(c):
                raise coordinate_error(i, ns, c)
            k = round((c - self._lo[i]) / self._res[i])
            if k < 0:
                k, clipped = 0, True
            elif k > self._top[i]:
                k, clipped = self._top[i], True
            x[i] = k
        x[ns:] = 0
        if clipped:
            self._arrays.counters[K.C_CLIPS] += 1
        return float(self._max(*self._max_args))

    def max_over_actions(self, state: Point) -> tuple[tuple[float, ...], float]:
        """``(action, value)``: the exact maximum of Q(state, .) over the action grid."""
        best = self._search(state)
        x = self._xbuf
        action = tuple(dim.coord(int(k)) for dim, k in zip(self.domain.action, x[self._ns:],
                                                            strict=True))
        return action, best

    def greedy_index(self, state: Point) -> int:
        """The flat index (``Domain.action_index``) of ``max_over_actions(state)``'s action."""
        self._search(state)
        x, ns = self._xbuf, self._ns
        if len(self._astrides) == 1:
            return int(x[ns])
        return sum(int(x[ns + k]) * stride for k, stride in enumerate(self._astrides))

    def greedy_search(self) -> K.GreedySearch:
        """What compiled code needs to run this tree's greedy search itself (the pendulum's
        evaluation episode): the tree's arrays and its index buffer, whose first ``n_state``
        entries the search reads and whose rest it writes. The caller snaps states as
        :meth:`greedy_index` does and reports the ones it had to clip with
        :meth:`~mpq_cli.approx._tree.GreedySearch.count_clips`."""
        return K.GreedySearch(self._arrays, self._xbuf)

    # ------------------------------------------------------------------------------- updates
    def adjust(self, point: Point, delta: float) -> bool:
        """One update of Q at ``point`` by ``delta`` (thesis 3.7 rules 2-6); True if it changed."""
        if not math.isfinite(delta):
            raise ValueError(f"delta must be finite, got {delta!r}")
        return self._adjust_at(self._index(point), float(delta))

    def _adjust_at(self, x: np.ndarray, delta: float) -> bool:
        """The compiled update of Q at grid index ``x`` by ``delta`` (bound on first use)."""
        if self._adjust is None:
            self._adjust = K.bind(K.adjust, self._arrays, self._xbuf, 0.0)
        return bool(self._adjust(self._arrays, x, delta))

    def learn(self, state: np.ndarray, action: np.ndarray, reward: float,
              next_state: np.ndarray, terminal: bool, alpha: float,
              gamma: float) -> tuple[float, bool]:
        """One Q-learning experience (thesis 3.7 step 1, then :meth:`adjust`) on real
        coordinates: ``delta = alpha (r + gamma max_a' Q(s', a') - Q(s, a))`` (no future
        term when ``terminal``). ``state``, ``action`` and ``next_state`` are float64
        vectors (the compiled update is bound to those types). Returns ``(delta, applied)``."""
        out = self._out
        if self._q_update is None:
            self._q_update = K.bind(K.q_update, self._arrays, state, action, 0.0, next_state,
                                    False, 0.5, 0.5, out)
        self._q_update(self._arrays, state, action, float(reward), next_state, bool(terminal),
                       float(alpha), float(gamma), out)
        if out[1] < 0.0:  # the kernel found a number that is not finite and changed nothing
            check_experiences(state[None, :], action[None, :], np.array([reward]),
                               next_state[None, :], np.array([terminal]))
        return float(out[0]), bool(out[1])

    def learn_batch(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray, alpha: float,
                    gamma: float) -> np.ndarray:
        """:meth:`learn` over rows, in order, in one compiled call (``(n, n_state)`` float64
        states and next states, ``(n, n_action)`` actions, ``(n,)`` rewards and bool
        terminals, all C-contiguous). Returns ``(n, 5)`` rows of ``(delta, applied, Q(s, a)
        before, max Q(s', .), prototypes after)``."""
        check_experiences(states, actions, rewards, next_states, terminals)
        out = np.zeros((states.shape[0], 5))
        K.q_update_batch(self._arrays, states, actions, rewards, next_states, terminals,
                         float(alpha), float(gamma), out)
        return out

    def write(self, point: Point, value: float) -> bool:
        """``adjust(point, value - value(point))``."""
        if not math.isfinite(value):  # the line a non-finite reward or coordinate gets
            raise ValueError(f"value must be finite, got {float(value)!r}")
        return self.adjust(point, value - self.value(point))

    def write_grid(self, values: np.ndarray) -> int:
        """:meth:`write` of every grid point's value (``values`` shaped like
        ``domain.shape``), point by point in C order, as that many calls of :meth:`write`
        would, without snapping each point's coordinates again (most of such a call's
        cost). Returns the number of writes that changed the tree."""
        v = np.asarray(values, dtype=np.float64)
        if v.shape != tuple(self.domain.shape):
            raise ValueError(f"values: shaped like the grid {tuple(self.domain.shape)}, got "
                             f"{v.shape}")
        if not np.isfinite(v).all():
            raise ValueError(f"values must be finite, got {float(v[~np.isfinite(v)][0])!r}")
        t = self._arrays
        changed = 0
        for idx in np.ndindex(*v.shape):
            x = np.array(idx, dtype=np.int64)
            delta = float(v[idx]) - float(K.value_at(t.ni, t.pv, t.state, x))
            changed += self._adjust_at(x, delta)
        return changed

    def merge_pass(self, budget: int | None = None) -> int:
        """Spend ``budget`` merge attempts (default ``merge_budget``) on the round-robin cursor,
        outside any update. Returns the number of merges."""
        budget = self.merge_budget if budget is None else int(budget)
        if budget < 0:
            raise ValueError(f"budget must be >= 0, got {budget}")
        return int(K.merge_pass(self._arrays, budget))

    # ------------------------------------------------------------------------------- reading
    @property
    def n_prototypes(self) -> int:
        return int(self._arrays.state[K.ST_NPROTO])

    @property
    def n_leaves(self) -> int:
        return int(self._arrays.state[K.ST_NLEAVES])

    @property
    def n_nodes(self) -> int:
        return 2 * self.n_leaves - 1

    @property
    def thresholds(self) -> tuple[float, float]:
        """``(b_th, m_th)`` as the schedule sets them for the current fill."""
        t = self._arrays
        K.update_thresholds(t.fp, t.state, t.settings)
        return float(t.fp[K.FP_BTH]), float(t.fp[K.FP_MTH])

    @property
    def stats(self) -> dict[str, int]:
        """Counters since construction: ruptures, merges (sibling / non-sibling), failed
        rebuilds, capacity fallbacks, clipped points, updates applied and skipped, ..."""
        return {name: int(self._arrays.counters[slot]) for name, slot in K.STAT_NAMES}

    def _leaf_ids(self) -> list[int]:
        out = []
        stack = [int(self._arrays.state[K.ST_ROOT])]
        ni = self._arrays.ni
        while stack:
            n = stack.pop()
            if ni[n, K.DIM] >= 0:
                stack.append(int(ni[n, K.RIGHT]))
                stack.append(int(ni[n, K.LEFT]))
            else:
                out.append(n)
        return out

    def _coords(self, idx: np.ndarray) -> list[list[float]]:
        """The real coordinates of the grid indices in ``idx``'s rows, as lists (all rows in
        one numpy expression: a snapshot of a full tree converts thousands)."""
        return (self._arrays.dlow + idx * self._arrays.dres).tolist()  # type: ignore[no-any-return]

    def _leaf_boxes(self) -> tuple[list[list[float]], list[list[float]]]:
        """The low and the high corners of every leaf, in real coordinates, leaves in
        depth-first order (left first)."""
        d = self._d
        ids = np.array(self._leaf_ids(), dtype=np.int64)
        ni = self._arrays.ni
        return self._coords(ni[ids, K.LO:K.LO + d]), self._coords(ni[ids, K.LO + d:K.LO + 2 * d])

    def _live_prototypes(self) -> tuple[list[list[float]], list[float]]:
        """The points (real coordinates) and values of the live prototypes, by id."""
        t = self._arrays
        live = np.flatnonzero(t.prc > 0)
        return self._coords(t.pp[live]), t.pv[live].tolist()

    def leaves(self) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """Every leaf box as ``(low corner, high corner)`` in real coordinates."""
        lows, highs = self._leaf_boxes()
        return [(tuple(lo), tuple(hi)) for lo, hi in zip(lows, highs, strict=True)]

    def prototypes(self) -> list[tuple[tuple[float, ...], float]]:
        """Every prototype as ``(point, value)`` in real coordinates."""
        points, values = self._live_prototypes()
        return [(tuple(p), v) for p, v in zip(points, values, strict=True)]

    def snapshot(self) -> dict[str, Any]:
        """A JSON-serialisable picture of the tree: boxes, prototypes, counts, thresholds."""
        b_th, m_th = self.thresholds
        return {
            "dims": [{"name": d.name, "low": d.low, "high": d.high, "resolution": d.resolution,
                      "kind": "state" if i < self.domain.n_state else "action"}
                     for i, d in enumerate(self.domain.dims)],
            "leaves": [{"low": lo, "high": hi} for lo, hi in zip(*self._leaf_boxes(),
                                                                   strict=True)],
            "prototypes": [{"point": p, "value": v} for p, v in zip(*self._live_prototypes(),
                                                                      strict=True)],
            "counts": {"prototypes": self.n_prototypes, "leaves": self.n_leaves,
                       "nodes": self.n_nodes, "capacity": self.capacity},
            "thresholds": {"breaking": b_th, "merging": m_th, "schedule": self.schedule},
            "stats": self.stats,
        }

    # ------------------------------------------------------------------------------- checking
    def check(self) -> None:
        """Raise :class:`InvariantError` if any invariant of the tree is broken:
        the three soundness rules of thesis 3.6, parent links, every leaf's corners being live
        prototypes at those points, reference counts, the hash map, the capacity, and the
        per-node bounds the max over actions prunes with."""
        d = self._d
        t = self._arrays
        ni, nb, pp, prc, state = t.ni, t.nb, t.pp, t.prc, t.state
        hi0, co = K.LO + d, K.LO + 2 * d

        def fail(msg: str) -> None:
            raise InvariantError(msg)

        root = int(state[K.ST_ROOT])
        if ni[root, K.PARENT] != -1:
            fail(f"root {root} has a parent")
        if np.any(ni[root, K.LO:hi0] != 0) or np.any(ni[root, hi0:co] != t.dtop):
            fail("the root's box is not the domain")
        refs = np.zeros(self.slots, dtype=np.int64)
        seen_nodes = 0
        leaves = 0
        stack = [root]
        while stack:
            n = stack.pop()
            seen_nodes += 1
            if ni[n, K.ALIVE] != 1:
                fail(f"node {n} is in the tree but marked free")
            lo, hi = ni[n, K.LO:hi0], ni[n, hi0:co]
            if np.any(lo >= hi):
                fail(f"node {n} has an empty box {lo.tolist()}..{hi.tolist()}")
            j = int(ni[n, K.DIM])
            if j >= 0:
                left, right, c = int(ni[n, K.LEFT]), int(ni[n, K.RIGHT]), int(ni[n, K.SPLIT])
                if nb[n] != max(nb[left], nb[right]):
                    fail(f"node {n}'s bound {nb[n]} is not its children's "
                         f"{max(nb[left], nb[right])}")
                if not lo[j] < c < hi[j]:
                    fail(f"node {n} splits dim {j} at {c}, outside ({lo[j]}, {hi[j]})")
                for child, side in ((left, 0), (right, 1)):
                    if ni[child, K.PARENT] != n:
                        fail(f"node {child}'s parent is not {n}")
                    want_lo, want_hi = lo.copy(), hi.copy()
                    if side == 0:
                        want_hi[j] = c
                    else:
                        want_lo[j] = c
                    # rules (a)-(c): children are exactly the two halves of their parent
                    if np.any(ni[child, K.LO:hi0] != want_lo) or np.any(
                            ni[child, hi0:co] != want_hi):
                        fail(f"node {child} is not the {'lower' if side == 0 else 'upper'} "
                             f"half of node {n}")
                    stack.append(child)
                continue
            leaves += 1
            if ni[n, K.LEFT] != -1 or ni[n, K.RIGHT] != -1:
                fail(f"leaf {n} has children")
            if nb[n] != K.leaf_bound(ni, t.pv, d, n):
                fail(f"leaf {n}'s bound {nb[n]} is not its corners' "
                     f"{K.leaf_bound(ni, t.pv, d, n)}")
            for c in range(2**d):
                pid = int(ni[n, co + c])
                want = np.where([(c >> i) & 1 for i in range(d)], hi, lo)
                if not 0 <= pid < self.slots:
                    fail(f"leaf {n} corner {c} has no prototype")
                if np.any(pp[pid] != want):
                    fail(f"leaf {n} corner {c} points at prototype {pid} at {pp[pid].tolist()}, "
                         f"not at {want.tolist()}")
                refs[pid] += 1
        if leaves != self.n_leaves:
            fail(f"{leaves} leaves in the tree, {self.n_leaves} counted")
        if seen_nodes != 2 * leaves - 1:
            fail(f"{seen_nodes} nodes for {leaves} leaves")
        if int(np.sum(ni[:, K.ALIVE])) != seen_nodes:
            fail(f"{int(np.sum(ni[:, K.ALIVE]))} node slots in use, {seen_nodes} in the tree")
        if np.any(refs != prc):
            bad = int(np.flatnonzero(refs != prc)[0])
            fail(f"prototype {bad} has reference count {prc[bad]}, {refs[bad]} leaves use it")
        live = np.flatnonzero(prc > 0)
        if len(live) != self.n_prototypes:
            fail(f"{len(live)} live prototypes, {self.n_prototypes} counted")
        if not np.all(np.isfinite(t.pc[live])) or np.any(t.pc[live] < 0):
            fail("a live prototype's visit weight is negative or not finite")
        if self.n_prototypes > self.capacity:
            fail(f"{self.n_prototypes} prototypes exceed the capacity {self.capacity}")
        free = t.pfree[: int(state[K.ST_PFREE_TOP])]
        if len(free) + len(live) != self.slots or np.any(prc[free] != 0):
            fail("the prototype free list does not hold exactly the unused prototypes")
        keys = pp[live] @ t.dstride
        if len(np.unique(keys)) != len(keys):
            fail("two live prototypes share a point")
        for live_id, key in zip(live, keys, strict=True):
            if K.h_find(t.hk, t.hv, key) != live_id:
                fail(f"the point map does not find prototype {live_id}")
        if state[K.ST_HLIVE] != len(live):
            fail(f"the point map holds {state[K.ST_HLIVE]} points, {len(live)} are live")
        self._check_statistics(fail)

    def _check_statistics(self, fail: Callable[[str], None]) -> None:
        """The statistics pool (docs/decisions.md D69): a node names a slot only while it is
        a leaf, the slot names it back, its bins cover the leaf's box from its low corner,
        and every dimension's bins hold the slot's samples."""
        d = self._d
        t = self._arrays
        ni, sl, sm, sf = t.ni, t.sl, t.sm, t.sf
        owners: dict[int, int] = {}
        for n in np.flatnonzero(ni[:, K.ALIVE] == 1):
            s = int(ni[n, K.STATS])
            if s < 0:
                continue
            if ni[n, K.DIM] >= 0:
                fail(f"inner node {n} holds statistics slot {s}")
            if not 0 <= s < sl.shape[0] or sl[s, K.SL_LEAF] != n or s in owners:
                fail(f"leaf {n} names statistics slot {s}, which is not its own")
            owners[s] = int(n)
            lo, hi = ni[n, K.LO:K.LO + d], ni[n, K.LO + d:K.LO + 2 * d]
            first = sl[s, K.SL_LO:K.SL_LO + d]
            width = sl[s, K.SL_LO + d:K.SL_LO + 2 * d]
            count = sl[s, K.SL_LO + 2 * d:K.SL_LO + 3 * d]
            if np.any(first != lo) or np.any(width < 1) or np.any(count < 1) or np.any(
                    count > sm.shape[2]):
                fail(f"statistics slot {s}'s bins do not start at leaf {n}'s box")
            categorical = int(t.settings[K.SET_CATEGORICAL])
            ordered = [i for i in range(d) if not (categorical >> i) & 1]
            if any(width[i] * count[i] < hi[i] - lo[i] for i in ordered):
                fail(f"statistics slot {s}'s bins do not cover leaf {n}'s box")
            for i in range(d):
                if not math.isclose(float(sm[s, i, :, 0].sum()), float(sf[s, K.SF_N])):
                    fail(f"statistics slot {s}'s bins in dimension {i} do not hold its "
                         f"{sf[s, K.SF_N]} samples")
