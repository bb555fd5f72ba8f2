"""Batch regression-tree Q-learning (Sridharan and Tesauro; Soto Santibáñez thesis 4.1.2.2 and
appendix A.4), the batch baseline Moving Prototypes is compared with.

A batch of learning experiences ``(s, a, r, s')`` becomes one prototype ``(s, a, v = r)`` each.
A regression tree T2 is grown on the prototypes with axis-parallel splits minimising
``|N1| v1 + |N2| v2`` (the summed squared deviations of both sides); a node is a leaf holding
the mean of its values when it has fewer than ``min_samples`` cases or its variance is at most
``variance_fraction`` times the value range of the batch. Then ``sweeps`` times::

    v <- v + alpha [r + gamma max_a' T1(s', a') - v]      (gamma max = 0 at terminal s')

with T1 the tree of the previous sweep, T2 is rebuilt from the new ``v`` and T1 <- T2.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx import _tree as K
from mpq_cli.approx.base import (
    Approximator,
    Block,
    Update,
    check_memory,
)
from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
from mpq_cli.constraints import (
    STEP_SIZE,
    UNIT,
    Constraint,
    FieldError,
    Interval,
    Options,
    check,
    check_value,
)
from mpq_cli.domain import Domain, Point, finite_reward, finite_rewards
from mpq_cli.logfields import BOOL, COUNT, NUM, PROTOTYPE_TREE, TREE_PARTS, LogFields, obj
from mpq_cli.registry import ApproxSpec

if TYPE_CHECKING:
    from mpq_cli.protocols.base import ProtocolConfig

announce_compiles()  # one line on stderr if numba compiles this module's kernels

log = logging.getLogger(__name__)

__all__ = ["BatchTreeConfig", "BatchTreeLearner", "Bins", "RegressionTree", "best_split"]

LEAVES = ("constant", "interpolated")
_MIN_SAMPLES = Interval(int, 1)
_VARIANCE_FRACTION = Interval(float, 0)
_ROW_BYTES = 600
"""Bytes a stored experience costs beyond its numbers: its row object and list slot, and the
regression fit's node arrays and tree (2 nodes a case)."""
SNAPSHOT_LEAVES = 2000
"""The most leaf boxes a snapshot lists (the counts are always complete)."""


# ----------------------------------------------------------------------------- the split search
def best_split(X: np.ndarray, y: np.ndarray) -> tuple[int, float, float] | None:
    """The split of ``(X, y)`` minimising ``|N1| v1 + |N2| v2`` (numpy, vectorised).

    Per dimension the cases are sorted once; cumulative sums of the centred ``y`` give, for
    every position ``k`` between distinct sorted values, ``SSE = S - c_k**2 n / (k (n - k))``
    with ``S`` the node's total squared deviation and ``c_k`` the sum of the first ``k``
    centred values. Returns ``(feature, threshold, sse)`` with the threshold half-way between
    the adjacent distinct values (``x <= threshold`` goes left), the lowest feature and position
    on ties, or None when every column is constant.
    """
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = y.shape[0]
    if n < 2:
        return None
    yc = y - y.mean()
    total = float(np.dot(yc, yc))
    k = np.arange(1, n, dtype=np.float64)
    best: tuple[int, float, float] | None = None
    for j in range(X.shape[1]):
        order = np.argsort(X[:, j], kind="stable")
        xs = X[order, j]
        c = np.cumsum(yc[order])[:-1]
        gain = c * c * n / (k * (n - k))
        gain[xs[:-1] >= xs[1:]] = -np.inf
        p = int(np.argmax(gain))
        if not np.isfinite(gain[p]):
            continue
        sse = max(total - float(gain[p]), 0.0)
        if best is None or sse < best[2]:
            best = (j, _midpoint(float(xs[p]), float(xs[p + 1])), sse)
    return best


def _midpoint(a: float, b: float) -> float:
    t = a + 0.5 * (b - a)
    return t if a <= t < b else a


NEAR_TIE = 1e-9
"""Two split candidates whose gains (histogram sums) are within ``NEAR_TIE`` of the node's
squared deviation of each other are a near tie, which the sorted scan decides (its rounding
is the tie-break the trees have always had). Rounding moves a gain by about ``1e-16 * m``
of it, so every other choice is the sorted scan's as well."""
_MAX_SPAN = 4
"""A feature whose values in a node span more than ``_MAX_SPAN`` times its cases (plus 64)
of the column's distinct values has the node's split found by the sorted scan: scanning
that many empty bins would cost more than sorting (continuous columns, small nodes)."""


@njit(cache=True)
def _sorted_split(X, y, idx, start, m, mean, xs):  # pragma: no cover - compiled
    """The sorted scan (one sort per feature): the best ``(feature, threshold)`` of the
    node's cases ``idx[start:start + m]``, the first maximum of the gain in feature and
    sorted order."""
    best_gain = -1.0
    best_f = -1
    best_t = 0.0
    for j in range(X.shape[1]):
        for i in range(m):
            xs[i] = X[idx[start + i], j]
        order = np.argsort(xs[:m])
        c = 0.0
        for i in range(m - 1):
            c += y[idx[start + order[i]]] - mean
            a = xs[order[i]]
            b = xs[order[i + 1]]
            if a < b:
                k = i + 1
                g = c * c * m / (k * (m - k))
                if g > best_gain:
                    best_gain = g
                    best_f = j
                    t = a + 0.5 * (b - a)
                    if not (a <= t < b):
                        t = a
                    best_t = t
    return best_f, best_t


@njit(cache=True)
def _partition(idx, start, end, X, col, t, buf):  # pragma: no cover - compiled
    """Reorder ``idx[start:end]`` so the rows with ``X[row, col] <= t`` come first, each
    side in its order (``buf``: scratch for the others); how many went first."""
    nl = 0
    nr = 0
    for i in range(start, end):
        r = idx[i]
        if X[r, col] <= t:
            idx[start + nl] = r
            nl += 1
        else:
            buf[nr] = r
            nr += 1
    for i in range(nr):
        idx[start + nl + i] = buf[i]
    return nl


@njit(cache=True)
def _fit_kernel(X, codes, uniq, offsets, n_bins, y, min_samples, threshold,
                histograms):  # pragma: no cover - compiled
    n, d = X.shape
    size = max(2 * n - 1, 1)
    left = np.full(size, -1, dtype=np.int64)
    right = np.full(size, -1, dtype=np.int64)
    feature = np.full(size, -1, dtype=np.int64)
    thresh = np.zeros(size, dtype=np.float64)
    value = np.zeros(size, dtype=np.float64)
    count = np.zeros(size, dtype=np.int64)
    depth = np.zeros(size, dtype=np.int64)
    idx = np.arange(n)
    buf = np.empty(n, dtype=np.int64)
    xs = np.empty(n, dtype=np.float64)
    widest = 1
    for j in range(d):
        widest = max(widest, n_bins[j])
    hist_n = np.zeros(widest, dtype=np.int64)  # cases per distinct value (bin) of a feature
    hist_s = np.zeros(widest, dtype=np.float64)  # their sum of y - mean
    stack = np.empty((size, 3), dtype=np.int64)  # node, start, end
    stack[0, 0] = 0
    stack[0, 1] = 0
    stack[0, 2] = n
    top = 1
    n_nodes = 1
    while top > 0:
        top -= 1
        node = stack[top, 0]
        start = stack[top, 1]
        end = stack[top, 2]
        m = end - start
        count[node] = m
        s = 0.0
        lo = np.inf
        hi = -np.inf
        for i in range(start, end):
            v = y[idx[i]]
            s += v
            lo = min(lo, v)
            hi = max(hi, v)
        mean = s / m
        value[node] = mean
        sse = 0.0
        for i in range(start, end):
            v = y[idx[i]] - mean
            sse += v * v
        if m < min_samples or hi == lo or sse / m <= threshold:
            continue
        # the split by histograms: per feature, the cases and sums of each distinct value
        # in the node, then one pass over the values in order (no sort)
        best_gain = -1.0
        second = -1.0
        best_f = -1
        best_t = 0.0
        sorted_scan = not histograms  # False: the sorted scan alone (the tests' reference)
        for j in range(d if histograms else 0):
            cmin = n_bins[j]
            cmax = -1
            for i in range(start, end):
                b = codes[idx[i], j]
                cmin = min(cmin, b)
                cmax = max(cmax, b)
            if cmax - cmin + 1 > _MAX_SPAN * m + 64:
                sorted_scan = True
                break
            if cmin == cmax:
                continue
            for b in range(cmin, cmax + 1):
                hist_n[b] = 0
                hist_s[b] = 0.0
            for i in range(start, end):
                r = idx[i]
                b = codes[r, j]
                hist_n[b] += 1
                hist_s[b] += y[r] - mean
            c = 0.0
            k = 0
            prev = -1
            for b in range(cmin, cmax + 1):
                if hist_n[b] == 0:
                    continue
                if prev >= 0:  # a split between the values of bins prev and b
                    g = c * c * m / (k * (m - k))
                    if g > best_gain:
                        second = best_gain
                        best_gain = g
                        best_f = j
                        lo_x = uniq[offsets[j] + prev]
                        hi_x = uniq[offsets[j] + b]
                        t = lo_x + 0.5 * (hi_x - lo_x)
                        if not (lo_x <= t < hi_x):
                            t = lo_x
                        best_t = t
                    elif g > second:
                        second = g
                c += hist_s[b]
                k += hist_n[b]
                prev = b
        if sorted_scan or (best_f >= 0 and second >= best_gain - NEAR_TIE * sse):
            best_f, best_t = _sorted_split(X, y, idx, start, m, mean, xs)
        if best_f < 0:
            continue
        nl = _partition(idx, start, end, X, best_f, best_t, buf)
        feature[node] = best_f
        thresh[node] = best_t
        lc = n_nodes
        rc = n_nodes + 1
        n_nodes += 2
        left[node] = lc
        right[node] = rc
        depth[lc] = depth[node] + 1
        depth[rc] = depth[node] + 1
        stack[top, 0] = rc
        stack[top, 1] = start + nl
        stack[top, 2] = end
        top += 1
        stack[top, 0] = lc
        stack[top, 1] = start
        stack[top, 2] = start + nl
        top += 1
    return (left[:n_nodes].copy(), right[:n_nodes].copy(), feature[:n_nodes].copy(),
            thresh[:n_nodes].copy(), value[:n_nodes].copy(), count[:n_nodes].copy(),
            depth[:n_nodes].copy())


Bins = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""A column-binned ``X``: ``(codes, uniq, offsets, n_bins)`` (:func:`_bins`)."""


def _bins(X: np.ndarray) -> Bins:
    """Each column's distinct values as bins: ``codes`` ``(n, d)`` (each case's bin, in
    value order), ``uniq`` (every column's sorted distinct values, one after another),
    their ``offsets`` and ``n_bins`` per column. One sort per column for the whole fit."""
    n, d = X.shape
    codes = np.empty((n, d), dtype=np.int64)
    values, n_bins = [], np.empty(d, dtype=np.int64)
    for j in range(d):
        u, inverse = np.unique(X[:, j], return_inverse=True)
        codes[:, j] = inverse.reshape(-1)
        values.append(u)
        n_bins[j] = len(u)
    offsets = np.concatenate([[0], np.cumsum(n_bins)[:-1]]).astype(np.int64)
    return codes, np.concatenate(values), offsets, n_bins


@njit(cache=True)
def _apply_kernel(X, left, right, feature, thresh):  # pragma: no cover - compiled
    n = X.shape[0]
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        node = 0
        while left[node] >= 0:
            if X[i, feature[node]] <= thresh[node]:
                node = left[node]
            else:
                node = right[node]
        out[i] = node
    return out


@njit(cache=True)
def _max_kernel(S, A, left, right, feature, thresh, value):  # pragma: no cover - compiled
    """For each state ``S[i]``, the largest leaf value over the points ``(S[i], A[k])`` of
    every action ``A[k]``: one descent a state, which follows a state split one way and
    an action split both ways with the actions that go each way (the leaves those points
    reach, each once)."""
    m, ns = S.shape
    na = A.shape[0]
    out = np.empty(m, dtype=np.float64)
    acts = np.empty(na, dtype=np.int64)
    buf = np.empty(na, dtype=np.int64)
    stack = np.empty((left.shape[0] + 1, 3), dtype=np.int64)  # node, start, end in acts
    for i in range(m):
        for k in range(na):
            acts[k] = k
        best = -np.inf
        stack[0, 0] = 0
        stack[0, 1] = 0
        stack[0, 2] = na
        top = 1
        while top > 0:
            top -= 1
            node = stack[top, 0]
            start = stack[top, 1]
            end = stack[top, 2]
            while left[node] >= 0:
                f = feature[node]
                t = thresh[node]
                if f < ns:  # a state split: the state goes one way, all its actions with it
                    node = left[node] if S[i, f] <= t else right[node]
                    continue
                nl = _partition(acts, start, end, A, f - ns, t, buf)  # an action split
                if nl == 0:
                    node = right[node]
                elif nl == end - start:
                    node = left[node]
                else:
                    stack[top, 0] = right[node]
                    stack[top, 1] = start + nl
                    stack[top, 2] = end
                    top += 1
                    node = left[node]
                    end = start + nl
            if value[node] > best:
                best = value[node]
        out[i] = best
    return out


# ----------------------------------------------------------------------------- the tree
class RegressionTree:
    """A piecewise-constant regression tree in parallel arrays (thesis A.4).

    Node ``i`` has ``left[i]``/``right[i]`` children (-1 for a leaf), splits on
    ``feature[i]`` at ``threshold[i]`` (``x <= threshold`` goes left) and holds
    ``value[i]``, the mean of its cases (the prediction at a leaf). Node 0 is the root.
    """

    def __init__(self, left: np.ndarray, right: np.ndarray, feature: np.ndarray,
                 threshold: np.ndarray, value: np.ndarray, count: np.ndarray,
                 node_depth: np.ndarray, n_features: int) -> None:
        self.left = left
        self.right = right
        self.feature = feature
        self.threshold = threshold
        self.value = value
        self.count = count
        self.node_depth = node_depth
        self.n_features = int(n_features)

    @staticmethod
    def bins(X: np.ndarray) -> Bins:
        """``X``'s columns as the split search's bins (one sort per column), for
        :meth:`fit` ``bins=`` when many trees are grown on the same ``X``."""
        return _bins(np.ascontiguousarray(X, dtype=np.float64))

    @classmethod
    def fit(cls, X: np.ndarray, y: np.ndarray, min_samples: int = 2,
            variance_fraction: float = 0.1, *, bins: Bins | None = None) -> RegressionTree:
        """Grow a tree on ``X`` ``(n, d)`` and ``y`` ``(n,)``.

        A node is a leaf when it has fewer than ``min_samples`` cases, its variance is at most
        ``variance_fraction * (max(y) - min(y))`` of the whole batch (the thesis's "0.1, the
        value range"), or no split exists (all its ``X`` equal, or all its ``y`` equal).
        ``bins``: :meth:`bins` of this ``X``, made once for trees grown on the same cases
        (the batch learner's sweeps change only ``y``); the tree is the same either way.
        """
        X = np.ascontiguousarray(X, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
        if X.ndim != 2 or X.shape[0] != y.shape[0]:
            raise ValueError(f"X must be (n, d) with n = len(y) = {y.shape[0]}, got {X.shape}")
        if y.shape[0] == 0:
            raise ValueError("cannot fit a regression tree on no cases")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
            raise ValueError("X and y must be finite")
        check_value("min_samples", min_samples, _MIN_SAMPLES)
        check_value("variance_fraction", variance_fraction, _VARIANCE_FRACTION)
        threshold = float(variance_fraction) * float(y.max() - y.min())
        if bins is None:
            bins = _bins(X)
        elif bins[0].shape != X.shape:
            raise ValueError(f"bins are of {bins[0].shape} cases, X is {X.shape}")
        left, right, feature, thresholds, value, count, depth = _fit_kernel(
            X, *bins, y, int(min_samples), threshold, True)
        return cls(left, right, feature, thresholds, value, count, depth, X.shape[1])

    @classmethod
    def constant(cls, value: float, n_features: int) -> RegressionTree:
        """The one-leaf tree predicting ``value`` everywhere."""
        m1 = np.full(1, -1, dtype=np.int64)
        return cls(m1, m1.copy(), m1.copy(), np.zeros(1), np.full(1, float(value)),
                   np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), n_features)

    def apply(self, X: np.ndarray) -> np.ndarray:
        """The leaf node index of each row of ``X``."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"X must be (n, {self.n_features}), got {X.shape}")
        return _apply_kernel(X, self.left, self.right, self.feature, self.threshold)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The leaf mean for each row of ``X`` ``(n, d)``: an ``(n,)`` array."""
        return self.value[self.apply(X)]

    def max_over(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``max_k predict([states[i], actions[k]])`` for each row of ``states`` (the first
        columns of the tree's points; ``actions`` the rest), without making the
        ``len(states) * len(actions)`` points: an ``(n,)`` array."""
        S = np.ascontiguousarray(states, dtype=np.float64)
        A = np.ascontiguousarray(actions, dtype=np.float64)
        if S.ndim != 2 or A.ndim != 2 or S.shape[1] + A.shape[1] != self.n_features \
                or A.shape[0] == 0:
            raise ValueError(f"states (n, ns) and actions (k >= 1, na) with ns + na = "
                             f"{self.n_features}, got {S.shape} and {A.shape}")
        return _max_kernel(S, A, self.left, self.right, self.feature, self.threshold,
                           self.value)

    @property
    def n_nodes(self) -> int:
        return int(self.left.shape[0])

    @property
    def n_leaves(self) -> int:
        return int(np.count_nonzero(self.left < 0))

    @property
    def depth(self) -> int:
        """Longest root-to-leaf path in splits (0 for a single leaf)."""
        return int(self.node_depth.max())

    def leaves(self, low: np.ndarray | None = None,
               high: np.ndarray | None = None) -> list[tuple[list[float], list[float], float]]:
        """``(low corner, high corner, value)`` per leaf, inside the box ``[low, high]``
        (default unbounded). A leaf's box is ``low < x <= high`` along split dimensions."""
        d = self.n_features
        lo0 = [-math.inf] * d if low is None else np.asarray(low, dtype=np.float64).tolist()
        hi0 = [math.inf] * d if high is None else np.asarray(high, dtype=np.float64).tolist()
        # plain lists: a walk over numpy rows costs a copy and a conversion a node
        left, right = self.left.tolist(), self.right.tolist()
        feature, threshold = self.feature.tolist(), self.threshold.tolist()
        value = self.value.tolist()
        out = []
        stack = [(0, lo0, hi0)]
        while stack:
            node, lo, hi = stack.pop()
            if left[node] < 0:
                out.append((lo, hi, value[node]))
                continue
            f, t = feature[node], threshold[node]
            lhi = hi.copy()
            lhi[f] = min(hi[f], t)
            rlo = lo.copy()
            rlo[f] = max(lo[f], t)
            stack.append((right[node], rlo, hi))
            stack.append((left[node], lo, lhi))
        return out


# ----------------------------------------------------------------------------- the learner
@dataclass
class BatchTreeConfig:
    """Settings of the batch regression-tree learner (``approx=batch``)."""

    batch_size: int = 10201
    """Experiences per batch; the procedure runs each time this many are stored (the thesis
    uses 10201, one per seller grid point, and also 2601 and 441)."""
    sweeps: int = 10
    """Sweeps per batch: each updates every prototype's ``v`` with max-Q from T1 and rebuilds
    T2 (the first sweep of the first batch uses the all-zero T1, so it gives ``v = r``)."""
    extra_iterations: int = 0
    """Further batches after the first, each on fresh experiences: the protocol feeds
    ``batch_size * (1 + extra_iterations)`` experiences (``total_experiences``)."""
    min_samples: int = 2
    """A node with fewer cases is a leaf: 2 stops at single cases (the thesis's main runs),
    6 stops "as soon as 5 or fewer" (the Sridharan-Tesauro convention, thesis table 4.2)."""
    variance_fraction: float = 0.1
    """A node whose variance is at most this fraction of the batch's value range
    ``max(v) - min(v)`` is a leaf (thesis: 0.1)."""
    leaf: str = "constant"
    """"constant": leaves predict their mean (Sridharan-Tesauro). "interpolated": the thesis's
    hybrid (4.1.6), each tree is a Moving Prototypes tree written with the batch's prototypes,
    so Q interpolates the prototypes multilinearly (min_samples/variance_fraction unused)."""
    hybrid_capacity: int = 2000
    """Most prototypes of each Moving Prototypes tree of the "interpolated" hybrid."""
    hybrid_merging_threshold: float = 0.01
    """``m_th`` of the hybrid's Moving Prototypes trees."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "batch_size": Interval(int, 1), "sweeps": Interval(int, 1),
        "extra_iterations": Interval(int, 0), "min_samples": _MIN_SAMPLES,
        "variance_fraction": _VARIANCE_FRACTION, "leaf": Options(LEAVES),
        "hybrid_capacity": Interval(int, 1), "hybrid_merging_threshold": Interval(float, 0)}

    def __post_init__(self) -> None:
        check(self)

    def unread(self) -> dict[str, str]:
        """The settings these leave unread, each with what reads it."""
        if self.leaf == "interpolated":
            return {f"approx.{k}": "the interpolated hybrid's trees are grown to every "
                                   "prototype (approx.leaf=interpolated)"
                    for k in ("min_samples", "variance_fraction")}
        return {f"approx.{k}": f"read only with approx.leaf=interpolated (this run: {self.leaf})"
                for k in ("hybrid_capacity", "hybrid_merging_threshold")}



class BatchTreeLearner(Approximator):
    """Sridharan-Tesauro batch Q-learning with regression trees T1 and T2 (thesis A.4).

    ``learn`` only stores the experience; every ``batch_size`` experiences (and in ``finish``
    for a partial batch) the batch is processed. Points snap to the domain grid and clip into
    its box, as for every approximator. Q is T1, the tree of the last sweep (0 before any).
    """

    held = "stored experiences and the trees' leaves or prototypes"

    def __init__(self, domain: Domain, config: BatchTreeConfig | None = None,
                 alpha: float = 0.5, gamma: float = 0.7) -> None:
        cfg = config if config is not None else BatchTreeConfig()
        self.domain = domain
        self.config = cfg
        self.alpha = float(check_value("alpha", alpha, STEP_SIZE))
        self.gamma = float(check_value("gamma", gamma, UNIT))
        if cfg.leaf == "interpolated" and cfg.hybrid_capacity < 2**domain.d:
            raise FieldError("hybrid_capacity", f"must be >= 2**d = {2**domain.d}, "
                                                f"got {cfg.hybrid_capacity}")
        if cfg.leaf == "interpolated":
            # T1 and T2 are held at once, each sized as PrototypeTree sizes it
            slots = K.prototype_slots(cfg.hybrid_capacity, domain.shape)
            check_memory("hybrid_capacity", f"hybrid_capacity {cfg.hybrid_capacity:,} makes a "
                         f"pair of trees (T1, T2) of {slots:,} prototypes each that",
                         2 * K.tree_bytes(cfg.hybrid_capacity, domain.shape),
                         "choose a smaller hybrid_capacity")
            if slots < cfg.hybrid_capacity:
                log.info("approx.hybrid_capacity: %s is more than the grid's %s points, "
                         "where prototypes sit: each tree is sized for %s, and holds the "
                         "same trees", f"{cfg.hybrid_capacity:,}", f"{slots:,}",
                         f"{slots:,}")
        self._ns = domain.n_state
        self._na = domain.n_action_dims
        self._low = domain.lows()
        self._res = domain.resolutions()
        self._top = np.array(domain.shape, dtype=np.float64) - 1
        self._actions = domain.action_grid()
        self._rows: list[np.ndarray] = []  # s, a, r, s', terminal per row
        self.t1: RegressionTree | PrototypeTree = self._zero_model()
        self.t2: RegressionTree | PrototypeTree | None = None
        self._greedy: dict[bytes, int] = {}  # greedy_index under T1, by snapped state
        self.batches = 0
        self.clips = 0
        self._peak = self.tuples

    # ------------------------------------------------------------------------- helpers
    def held_bytes(self, rows: int) -> int:
        """About the bytes ``rows`` stored experiences take, with what fitting them makes
        (their matrix, the fit's node arrays and the tree it leaves): an estimate, for
        refusing a batch that cannot fit in memory before the run."""
        k = 2 * self._ns + self._na + 2  # s, a, r, s', terminal
        return rows * (_ROW_BYTES + 2 * 8 * k)

    @property
    def batch_size(self) -> int:
        return int(self.config.batch_size)

    @property
    def tuples_peak(self) -> int:
        return self._peak

    @property
    def total_experiences(self) -> int:
        """Experiences the protocol feeds: ``batch_size * (1 + extra_iterations)``."""
        return self.config.batch_size * (1 + self.config.extra_iterations)

    def _zero_model(self) -> RegressionTree | PrototypeTree:
        if self.config.leaf == "constant":
            return RegressionTree.constant(0.0, self.domain.d)
        return self._prototype_tree()

    def _prototype_tree(self) -> PrototypeTree:
        return PrototypeTree(self.domain, THESIS_RULES, capacity=int(self.config.hybrid_capacity),
                             breaking_threshold=0.0,
                             merging_threshold=float(self.config.hybrid_merging_threshold),
                             schedule="rising", merge_budget=8)

    def _snap(self, x: np.ndarray, offset: int) -> np.ndarray:
        """Snap rows of coordinates (dims ``offset ..``) to the grid, clipping into the box."""
        n = x.shape[1]
        k, clipped = self.domain.grid_index(x, offset)
        self.clips += int(clipped.sum())
        return self._low[offset:offset + n] + k * self._res[offset:offset + n]

    def _snap_point(self, v: np.ndarray, offset: int) -> np.ndarray:
        """``_snap`` of one point, its indices from ``Domain.cell`` (the same indices and
        clip, without numpy's cost on one row: ``_snap`` was 45% of an on-line batch run)."""
        k, clipped = self.domain.cell(v.tolist(), offset)
        self.clips += int(clipped)
        n = v.shape[0]
        idx = np.array(k, dtype=np.int64)
        return self._low[offset:offset + n] + idx * self._res[offset:offset + n]

    def _vec(self, v: Point, n: int, what: str) -> np.ndarray:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
        if a.shape[0] != n:
            raise ValueError(f"{what} has {n} coordinates, got {a.shape[0]}")
        return a

    @staticmethod
    def _model_size(model: RegressionTree | PrototypeTree | None) -> int:
        if model is None:
            return 0
        if isinstance(model, RegressionTree):
            return model.n_leaves
        return model.n_prototypes

    def _predict(self, model: RegressionTree | PrototypeTree, points: np.ndarray) -> np.ndarray:
        if isinstance(model, RegressionTree):
            return model.predict(points)
        return model.values(points)

    def _fit(self, points: np.ndarray, v: np.ndarray,
             bins: Bins | None = None) -> RegressionTree | PrototypeTree:
        cfg = self.config
        if cfg.leaf == "constant":
            return RegressionTree.fit(points, v, cfg.min_samples, cfg.variance_fraction,
                                      bins=bins)
        tree = self._prototype_tree()
        for p, val in zip(points, v, strict=True):
            tree.write(p, float(val))
        return tree

    def q_matrix(self, states: np.ndarray,
                 model: RegressionTree | PrototypeTree | None = None) -> np.ndarray:
        """Q(s, a) for each row of ``states`` (snapped) and each action of the grid:
        ``(n, n_actions)``, evaluated in one vectorised call."""
        m = self.t1 if model is None else model
        s = np.asarray(states, dtype=np.float64).reshape(-1, self._ns)
        na = self._actions.shape[0]
        pts = np.concatenate([np.repeat(s, na, axis=0), np.tile(self._actions, (len(s), 1))],
                             axis=1)
        return self._predict(m, pts).reshape(len(s), na)

    @staticmethod
    def _distinct(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distinct rows of ``states`` and where each row is among them, for
        :meth:`_max_q`."""
        uniq, inverse = np.unique(states, axis=0, return_inverse=True)
        return uniq, inverse.reshape(-1)

    def _max_q(self, model: RegressionTree | PrototypeTree,
               distinct: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """max_a Q(s, a) under ``model`` for each row of the states ``distinct`` describes."""
        uniq, inverse = distinct
        if isinstance(model, RegressionTree):  # one descent a state, not one a point
            return model.max_over(uniq, self._actions)[inverse]
        return self.q_matrix(uniq, model).max(axis=1)[inverse]

    def _note_tuples(self, extra: int) -> None:
        self._peak = max(self._peak, extra)

    # ------------------------------------------------------------------------- the procedure
    def _process(self) -> None:
        """Thesis A.4 on the stored batch; the stored experiences are then dropped."""
        rows = np.array(self._rows, dtype=np.float64)
        ns, na = self._ns, self._na
        s, a = rows[:, :ns], rows[:, ns:ns + na]
        r = rows[:, ns + na]
        s2 = rows[:, ns + na + 1:ns + na + 1 + ns]
        live = rows[:, -1] == 0.0
        points = np.concatenate([s, a], axis=1)
        n = len(rows)
        v = r.copy()
        t1 = self.t1
        # the cases are the batch's in every sweep, only v changes: bin them once (a tenth of
        # a 10,201-experience batch's fits when binned every sweep)
        bins = RegressionTree.bins(points) if self.config.leaf == "constant" else None
        t2 = self._fit(points, v, bins)
        self._note_tuples(n + self._model_size(t1) + self._model_size(t2))
        # the next states are the batch's in every sweep: sort them out once (np.unique on
        # rows was a fifth of a 10,201-experience batch's time when done every sweep)
        bootstrap = bool(np.any(live)) and self.gamma > 0
        distinct = self._distinct(s2[live]) if bootstrap else None
        for _ in range(self.config.sweeps):
            target = r.copy()
            if distinct is not None:
                target[live] += self.gamma * self._max_q(t1, distinct)
            v += self.alpha * (target - v)
            t2 = self._fit(points, v, bins)
            self._note_tuples(n + self._model_size(t1) + self._model_size(t2))
            t1 = t2
        self.t1, self.t2 = t1, t2
        self._greedy = {}
        self._rows = []
        self.batches += 1

    # ------------------------------------------------------------------------- interface
    def value(self, state: Point, action: Point) -> float:
        p = np.concatenate([self._vec(state, self._ns, "a state"),
                            self._vec(action, self._na, "an action")]).reshape(1, -1)
        return float(self._predict(self.t1, self._snap(p, 0))[0])

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        s = self._snap(self._vec(state, self._ns, "a state").reshape(1, -1), 0)
        q = self.q_matrix(s)[0]
        k = int(np.argmax(q))
        return tuple(float(c) for c in self._actions[k]), float(q[k])

    def greedy_index(self, state: Point) -> int:
        s = self._snap_point(self._vec(state, self._ns, "a state"), 0)
        # T1 changes only at a batch's end: an on-line run asks again and again of the same
        # few grid states in between (the look-up was 40% of such a run)
        key = s.tobytes()
        best = self._greedy.get(key)
        if best is None:
            best = self._greedy[key] = int(np.argmax(self.q_matrix(s.reshape(1, -1))[0]))
        return best

    def learn(self, state: Point, action: Point, reward: float,
              next_state: Point, terminal: bool) -> Update:
        s = self._snap_point(self._vec(state, self._ns, "a state"), 0)
        a = self._snap_point(self._vec(action, self._na, "an action"), self._ns)
        s2 = self._snap_point(self._vec(next_state, self._ns, "a next state"), 0)
        r = finite_reward(reward)
        self._rows.append(np.concatenate([s, a, [r], s2, [1.0 if terminal else 0.0]]))
        self._note_tuples(self.tuples)
        if len(self._rows) >= self.config.batch_size:
            self._process()
        return Update(0.0, False)

    def learn_block(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray) -> Block:
        ns, na = self._ns, self._na
        s = self._snap(np.asarray(states, dtype=np.float64).reshape(-1, ns), 0)
        n = s.shape[0]
        a = self._snap(np.asarray(actions, dtype=np.float64).reshape(n, na), ns)
        s2 = self._snap(np.asarray(next_states, dtype=np.float64).reshape(n, ns), 0)
        r = np.asarray(rewards, dtype=np.float64).reshape(n)
        finite_rewards(r)
        term = np.asarray(terminals, dtype=np.bool_).reshape(n).astype(np.float64)
        rows = np.concatenate([s, a, r[:, None], s2, term[:, None]], axis=1)
        tuples = np.empty(n, dtype=np.int64)
        k = 0
        while k < n:  # up to each batch boundary, then the fit, as learn() does row by row
            stored = len(self._rows)
            take = min(self.config.batch_size - stored, n - k)
            tuples[k:k + take] = self.tuples + 1 + np.arange(take)
            self._rows.extend(rows[k:k + take])
            self._note_tuples(self.tuples)
            if len(self._rows) >= self.config.batch_size:
                self._process()
                tuples[k + take - 1] = self.tuples
            k += take
        return Block(np.zeros(n), np.zeros(n, dtype=np.bool_), tuples)

    def finish(self) -> None:
        """Process a partial batch, if any experiences are stored."""
        if self._rows:
            self._process()

    @property
    def tuples(self) -> int:
        """Stored experiences plus the prototypes of the trees held (thesis 4.1.5); between
        batches T2 is T1, so its prototypes count once."""
        held = self._model_size(self.t1)
        if self.t2 is not None and self.t2 is not self.t1:
            held += self._model_size(self.t2)
        return len(self._rows) + held

    def snapshot(self) -> dict[str, Any]:
        snap: dict[str, Any] = {
            "approx": "batch",
            "config": asdict(self.config),
            "alpha": self.alpha,
            "gamma": self.gamma,
            "batches": self.batches,
            "stored": len(self._rows),
            "tuples": self.tuples,
            "tuples_max": self._peak,
            "clips": self.clips,
            "dims": [{"name": d.name, "low": d.low, "high": d.high, "resolution": d.resolution,
                      "kind": "state" if i < self._ns else "action"}
                     for i, d in enumerate(self.domain.dims)],
        }
        t1 = self.t1
        if isinstance(t1, RegressionTree):
            leaves = t1.leaves(self._low, self._low + self._top * self._res)
            snap["counts"] = {"leaves": t1.n_leaves, "nodes": t1.n_nodes, "depth": t1.depth}
            snap["leaves"] = [{"low": lo, "high": hi, "value": val}
                              for lo, hi, val in leaves[:SNAPSHOT_LEAVES]]
            snap["leaves_truncated"] = len(leaves) > SNAPSHOT_LEAVES
            values = t1.value[t1.left < 0]
            snap["values"] = {"min": float(values.min()), "max": float(values.max())}
        else:
            snap["tree"] = t1.snapshot()
        return snap


# ------------------------------------------------------------------ the budget, registration
def whole_batches(proto: ProtocolConfig, approx: Approximator,
                  given: str | None) -> ProtocolConfig:
    """A batch learner's budget is whole batches (thesis A.4): a partial last batch would
    replace the model with a tree fitted on the remainder alone. So where the config gives
    no budget, the protocol feeds ``batch_size * (1 + extra_iterations)`` experiences; a
    budget given (by the key ``given``) is fed as it is, and ``extra_iterations`` set
    beside it must agree with it. Evaluations fall on batch boundaries: one mid-batch would
    fit the partial batch (D28) and so change what the learner does. A protocol that fits
    after every round of its own (``own_rounds``) is left alone. A budget in whole batches
    that differs from the protocol's, and a partial last batch, are each one line of the
    run's log."""
    if not isinstance(approx, BatchTreeLearner):
        raise TypeError(f"approx=batch's budget rule got a {type(approx).__name__}")
    if proto.own_rounds:
        return proto
    size, extra = int(approx.config.batch_size), int(approx.config.extra_iterations)
    whole = int(approx.total_experiences)
    if given is None:
        if proto.experiences != whole:
            log.info("approx=batch: budget %s experiences, %s (approx.batch_size x (1 + "
                     "approx.extra_iterations)), instead of the protocol's own %s; "
                     "agent.experiences sets it exactly", f"{whole:,}",
                     _batches(1 + extra, size), f"{proto.experiences:,}")
        proto = proto.with_experiences(whole)
    elif extra > 0 and proto.experiences != whole:
        raise FieldError("extra_iterations", f"{extra} makes the budget {whole:,} experiences "
                         f"({_batches(1 + extra, size)}), which conflicts with "
                         f"{given}={proto.experiences}; give one of them")
    elif proto.experiences % size:
        full, part = divmod(int(proto.experiences), size)
        split = (f"{_batches(full, size)} and a partial one of {part:,}, whose tree, "
                 f"fitted on those alone at the end, replaces the model" if full else
                 f"less than one batch of {size:,} (approx.batch_size): its one tree is "
                 f"fitted at the end")
        log.warning("approx=batch: the budget of %s experiences (%s) is %s",
                    f"{proto.experiences:,}", given, split)
    rows = min(size, int(proto.experiences))  # the most experiences stored at once
    check_memory("batch_size", f"{size:,} stores {rows:,} experiences at once, which",
                 approx.held_bytes(rows), "choose a smaller approx.batch_size", group="approx")
    return proto.at_batch_ends(size)


def _batches(n: int, size: int) -> str:
    return f"{n:,} whole batch{'' if n == 1 else 'es'} of {size:,}"


COMPONENT = ApproxSpec(
    name="batch", config=BatchTreeConfig, make=BatchTreeLearner,
    label="batch (regression tree)", colour="tab:green",
    smoke=("approx.batch_size=50", "approx.sweeps=2"), prepare=whole_batches,
    snapshot=LogFields(properties={
        "alpha": {**NUM, "description": "the step size"},
        "gamma": {**NUM, "description": "the discount"},
        "batches": {**COUNT, "description": "batches fitted"},
        "stored": {**COUNT, "description": "experiences stored for the next batch"},
        "tuples_max": {**COUNT, "description": "most tuples held"},
        "clips": {**COUNT, "description": "points clipped to the grid"},
        "dims": {**TREE_PARTS["dims"],
                 "description": "the grid's dimensions, states first, then actions"},
        "counts": {**TREE_PARTS["counts"], "description": "leaves, nodes, depth"},
        "leaves": {**TREE_PARTS["leaves"], "description": "the leaves' boxes and values"},
        "leaves_truncated": {**BOOL, "description": "whether leaves lists only the first "
                                                    "leaves"},
        "values": obj({"min": NUM, "max": NUM}, ["min", "max"],
                      "the leaves' least and greatest value"),
        "tree": {**PROTOTYPE_TREE, "description": "with approx.leaf=interpolated: its "
                                                  "prototype tree"},
    }, required=("alpha", "gamma", "batches", "stored", "tuples_max", "clips", "dims"),
       alternatives=(("counts", "leaves", "leaves_truncated", "values"), ("tree",))))
"""``approx=batch``: its registration (mpq_cli.registry); its budget rule is
:func:`whole_batches`."""
