"""Compiled hot path of the Moving Prototypes tree (thesis ch. 3; README "The approximator",
docs/decisions.md D1-D13).

Everything works on integer grid coordinates and on preallocated arrays, in the
style of scikit-learn's ``_tree``. Each array has one owner, the only code that writes it:

``ni`` (int64, one row per node slot)
    ``LEFT RIGHT PARENT DIM SPLIT ALIVE EVIDENCE`` then ``d`` columns of the box's
    low corner, ``d`` of its high corner and ``2**d`` prototype ids of its corners
    (leaves only). ``LEFT = RIGHT = DIM = -1`` for a leaf. A leaf's ``EVIDENCE``
    counts the updates above b_th it has received since it was made or merged
    (``SET_EVIDENCE``). Boxes are half-open ``[lo, hi)`` in every dimension, closed at
    the domain's upper bound. Corner ``c`` takes ``hi`` in dimension ``i`` when bit
    ``i`` of ``c`` is set.
    *Written by* the structural steps: ``_n_alloc`` / ``_n_free`` (a slot's life),
    ``_init_root``, ``_rupture``, ``_merge_siblings`` and ``_commit_rebuild`` (links,
    splits, boxes), ``_set_corners`` (a new leaf's corner ids); the ``EVIDENCE`` column by
    ``adjust`` (counts) and ``_merge`` (resets).
``nb`` (float64, one per node slot)
    an upper bound of Q over the node's box: the largest corner value of its leaves
    (slightly inflated to cover rounding). The max over actions skips subtrees whose
    bound is below the best value found so far.
    *Written by* ``_refresh_up`` and the bound phase of each structural step
    (``_init_root``, ``_rupture``, ``_rebuild_bounds``).
``pp, prc, pfree``
    prototype table: grid point, reference count (leaves that have the point as a corner;
    0 = free), and the free stack of ids. *Written by* the prototype allocator,
    ``_p_alloc`` / ``_p_decref``, and ``_set_corners`` (a new leaf takes its corners'
    references).
``pv``
    a prototype's value. *Written by* ``_p_alloc`` (a new prototype interpolates the leaf
    it appears in) and then only by the update rules: ``adjust`` (at a corner),
    ``_rupture`` (at the rupture point), ``_set_value``, ``_spread``, ``_convex``,
    ``_count_steps``. A merge never moves a value it keeps.
``pc``
    a prototype's visit weight: how much of the updates' evidence it has taken, 1 for an
    update at its own point and the interpolation weight for one inside a leaf it is a
    corner of (docs/decisions.md D52). The ``FALLBACK_COUNTS`` rule divides by it.
    *Written by* ``_p_alloc`` (0), ``_observe`` (an update at the prototype's point:
    ``adjust`` and ``_set_value`` at a corner, ``_rupture`` at the rupture point) and
    ``_count_steps``.
``hk, hv``
    open-addressing hash map from a point's linear grid key to its prototype id
    (``-1`` empty, ``-2`` deleted), so "is there a prototype at p?" is O(1).
    *Written by* ``_h_insert``, ``_h_delete``, ``_h_rebuild``, which only the prototype
    allocator calls.
``nfree``
    the free stack of node slots. *Written by* ``_n_alloc`` / ``_n_free``.
``state``, ``settings``, ``counters`` (int64)
    where the tree is (root, free-stack tops, counts, the merge cursor, ...: ``ST_*``,
    each slot's comment names its writers), the options it was made with (``SET_*``,
    written by ``allocate`` only) and its statistics (``C_*``, each counted by the kernel
    where its event happens; ``PrototypeTree.stats`` reads them, and PrototypeTree counts
    in ``C_CLIPS`` the points it snaps itself).
``fp`` (float64)
    the thresholds' base values and gain (``FP_B0 FP_M0 FP_GAIN``, written by
    ``allocate`` only), the thresholds in force (``FP_BTH FP_MTH``, by
    ``update_thresholds``) and the range of values asked for (``FP_QLO FP_QHI``, by
    ``allocate`` and widened by ``adjust``).
``dtop, dstride, dlow, dres``
    the grid: top index, linear-key stride, low coordinate and resolution per dimension.
    *Written by* ``allocate`` only.

``allocate`` sizes them once and bundles them into a ``TreeArrays``: the entry points that
change the tree (``q_update``, ``q_update_batch``, ``adjust``, ``merge_pass``) take that one
bundle. Below them every kernel takes the arrays it reads and writes as arguments (never as
globals, so numba can cache it on disk), and its signature says what it touches.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, cast

import numba
import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles

announce_compiles()  # one line on stderr if numba compiles this module's kernels

# The surface prototype_tree.py and moving.py use; everything named with a leading underscore
# is a helper of these.
__all__ = [
    # node row columns, read by PrototypeTree's snapshot and check()
    "LEFT", "RIGHT", "PARENT", "DIM", "SPLIT", "ALIVE", "EVIDENCE", "LO",
    # the state, counter and float slots PrototypeTree reads (and C_CLIPS, which it counts)
    "ST_ROOT", "ST_NPROTO", "ST_NLEAVES", "ST_PFREE_TOP", "ST_HLIVE", "C_CLIPS", "STAT_NAMES",
    "FP_BTH", "FP_MTH",
    # the settings' codes
    "SCHEDULE_CONSTANT", "SCHEDULE_RISING", "SCALE_ABSOLUTE", "SCALE_RANGE", "ROOM_LOCAL",
    "ROOM_GLOBAL", "FALLBACK_SPREAD", "FALLBACK_CONVEX", "FALLBACK_COUNTS", "SMALL_SKIP",
    "SMALL_ADJUST",
    "CRITERION_VALUE", "CRITERION_POLICY", "RUPTURE_POINT", "RUPTURE_HALVE", "RUPTURE_BISECT",
    # the arrays
    "TreeArrays", "allocate", "bind",
    # look-ups (snap: also the pendulum's compiled evaluation episode's)
    "snap", "h_find", "leaf_bound", "value_at", "values_of", "max_over_actions",
    # updates
    "update_thresholds", "adjust", "merge_pass", "q_update", "q_update_batch",
]

# --- node row columns -------------------------------------------------------------------------
LEFT = 0
RIGHT = 1
PARENT = 2
DIM = 3
SPLIT = 4
ALIVE = 5
EVIDENCE = 6  # a leaf's updates above b_th since it was made or merged
LO = 7  # low corner: LO .. LO+d-1; high corner: LO+d .. LO+2d-1; corner ids: LO+2d ..

# --- state slots: where the tree is; each slot written only by the kernels named ----------------
ST_ROOT = 0  # _init_root; the root keeps its slot for good
ST_NPROTO = 1  # live prototypes: _p_alloc, _p_decref
ST_PFREE_TOP = 2  # top of pfree: _p_alloc, _p_decref
ST_NFREE_TOP = 3  # top of nfree: _n_alloc, _n_free
ST_NODE_HW = 4  # one past the highest node slot ever used: _n_alloc
ST_NLEAVES = 5  # _init_root, _rupture, _merge, _rebuild
ST_CURSOR_NODE = 6  # the round-robin merge cursor: _merge_pass
ST_CURSOR_DIR = 7
ST_HLIVE = 8  # live and deleted hash slots: _h_insert, _h_delete, _h_rebuild
ST_HTOMB = 9
ST_LEFT = 10  # merge attempts left in the current update: adjust and merge_pass set it,
# _merge_pass and _make_room spend it
STATE_SIZE = 11

# --- settings slots: fixed by allocate, read-only for the kernels ----------------------------
SET_NSTATE = 0  # state dimensions (the first ones); the rest are action dimensions
SET_BUDGET = 1  # merge attempts per update
SET_SCHEDULE = 2  # SCHEDULE_*: how the thresholds follow the fill
SET_SCALE = 3  # SCALE_*: thresholds absolute or relative to the range of targets
SET_ROOM = 4  # ROOM_*: how a rupture in a full tree makes room
SET_FALLBACK = 5  # FALLBACK_*: the update when no rupture fits
SET_SMALL = 6  # SMALL_*: what an update with |delta| <= b_th does
SET_CRITERION = 7  # CRITERION_*: what a merge costs and what an update gains
SET_RUPTURE = 8  # RUPTURE_*: where a leaf is ruptured
SET_CATEGORICAL = 9  # bit i set: dimension i is categorical, never halved
SET_EVIDENCE = 10  # the update above b_th on which a leaf ruptures (1: the first)
SET_CAPACITY = 11  # N, the prototype budget the fill is measured by (the arrays may be smaller)
SETTINGS_SIZE = 12

# --- counters: statistics only, read by no kernel but to update them; each is counted where
# its event happens, and C_CLIPS also by PrototypeTree for the points it snaps itself
C_RUPTURES = 0
C_MERGES = 1
C_SIBLING_MERGES = 2
C_NONSIBLING_MERGES = 3
C_REBUILD_FAILS = 4
C_FALLBACKS = 5
C_CLIPS = 6
C_APPLIED = 7
C_SKIPPED = 8
C_ATTEMPTS = 9
C_MAX_PROTO = 10
C_CORNER_UPDATES = 11
C_ROOM_MERGES = 12
C_SMALL_ADJUSTS = 13
C_EVIDENCE_WAITS = 14  # updates above b_th that moved a leaf convexly instead of rupturing
COUNTERS_SIZE = 15

STAT_NAMES = (
    ("ruptures", C_RUPTURES),
    ("merges", C_MERGES),
    ("sibling_merges", C_SIBLING_MERGES),
    ("nonsibling_merges", C_NONSIBLING_MERGES),
    ("rebuild_failures", C_REBUILD_FAILS),
    ("fallback_spreads", C_FALLBACKS),
    ("clipped_points", C_CLIPS),
    ("updates_applied", C_APPLIED),
    ("updates_below_threshold", C_SKIPPED),
    ("merge_attempts", C_ATTEMPTS),
    ("max_prototypes", C_MAX_PROTO),
    ("corner_updates", C_CORNER_UPDATES),
    ("room_merges", C_ROOM_MERGES),
    ("small_adjusts", C_SMALL_ADJUSTS),
    ("evidence_waits", C_EVIDENCE_WAITS),
)

# --- float parameters -------------------------------------------------------------------------
FP_B0 = 0
FP_M0 = 1
FP_GAIN = 2
FP_BTH = 3
FP_MTH = 4
FP_QLO = 5  # the lowest and highest value the tree was initialised with or asked to reach
FP_QHI = 6
FP_SIZE = 8

SCHEDULE_CONSTANT = 0
SCHEDULE_RISING = 1
SCALE_ABSOLUTE = 0
SCALE_RANGE = 1
ROOM_LOCAL = 0
ROOM_GLOBAL = 1
FALLBACK_SPREAD = 0
FALLBACK_CONVEX = 1
FALLBACK_COUNTS = 2
SMALL_SKIP = 0
SMALL_ADJUST = 1
CRITERION_VALUE = 0
CRITERION_POLICY = 1
RUPTURE_POINT = 0
RUPTURE_HALVE = 1
RUPTURE_BISECT = 2
# Keeps the rising schedule finite when the tree is completely full.
_FILL_EPS = 1e-3

_EMPTY = -1
_DELETED = -2
_HASH_MUL = -7046029254386353131  # 0x9E3779B97F4A7C15 as a signed 64-bit integer


# =============================================================================================
# the arrays
# =============================================================================================
class TreeArrays(NamedTuple):
    """Every array of one tree, passed to the entry points as one argument.

    The bundle stops at the entry points: numba passes a named tuple as a struct but updates
    the reference count of every array in it at each call, and passing it on to the rupture
    and merge steps made ``learn_batch`` about 15% slower in ``benchmarks/bench_moving.py``'s
    seller run. For the same reason ``_try_leaf`` and ``_try_merge``, called once per merge
    attempt and probed face, are inlined into ``_merge_pass``, and ``adjust`` and ``q_update``
    into their callers in compiled code."""

    # written by (see the module docstring):
    ni: np.ndarray  # node table: _n_alloc/_n_free, _init_root and the structural steps
    nb: np.ndarray  # node bounds: _refresh_up and the structural steps' bound phases
    pp: np.ndarray  # prototype points: _p_alloc
    pv: np.ndarray  # prototype values: _p_alloc, then the update rules
    pc: np.ndarray  # prototype visit weights: the same writers as pv
    prc: np.ndarray  # reference counts: _p_alloc, _p_decref, _set_corners
    pfree: np.ndarray  # free prototype ids: _p_alloc, _p_decref
    nfree: np.ndarray  # free node slots: _n_alloc, _n_free
    hk: np.ndarray  # point map keys: _h_insert, _h_delete, _h_rebuild
    hv: np.ndarray  # point map ids: the same
    state: np.ndarray  # ST_*: the kernels named at each slot
    settings: np.ndarray  # SET_*: allocate only
    counters: np.ndarray  # C_*: where each event happens (and PrototypeTree, for C_CLIPS)
    fp: np.ndarray  # FP_*: allocate, update_thresholds (FP_BTH FP_MTH), adjust (FP_QLO FP_QHI)
    dtop: np.ndarray  # the grid's top index per dimension: allocate only
    dstride: np.ndarray  # linear grid key strides: allocate only
    dlow: np.ndarray  # lowest coordinate per dimension: allocate only
    dres: np.ndarray  # grid resolution per dimension: allocate only


def prototype_slots(capacity: int, n_points: Sequence[int]) -> int:
    """The prototypes a tree's arrays hold: ``capacity``, or the grid's point count where
    that is smaller (prototypes sit at distinct grid points, so no tree holds more)."""
    return min(int(capacity), math.prod(int(k) for k in n_points))


def _sizes(slots: int, d: int) -> tuple[int, int]:
    """Node slots and hash slots of a tree of ``slots`` prototypes in ``d`` dimensions."""
    # Leaves never outnumber prototypes (each point is a corner of at most 2**d leaves),
    # so 2N node slots hold any tree; the slack covers one rupture's temporary pieces (D8).
    n_nodes = 2 * slots + 2 ** (d + 1) + 8
    # a power of two (a probe masks the hash) of at least 4N slots
    h = 16
    while h < 4 * slots:
        h *= 2
    return n_nodes, h


def tree_bytes(capacity: int, n_points: Sequence[int]) -> int:
    """The bytes :func:`allocate` takes for a tree of ``capacity`` prototypes on the grid."""
    d = len(n_points)
    slots = prototype_slots(capacity, n_points)
    n_nodes, h = _sizes(slots, d)
    return 8 * (n_nodes * (LO + 2 * d + 2**d + 2) + slots * (d + 4) + 2 * h)


def allocate(capacity: int, n_points: Sequence[int], lows: np.ndarray, resolutions: np.ndarray,
             n_state: int, categorical: int, initial_value: float, *, budget: int,
             schedule: int, scale: int, room: int, fallback: int, small: int, criterion: int,
             rupture: int, evidence: int, breaking: float, merging: float,
             gain: float) -> TreeArrays:
    """The arrays of a tree holding at most ``capacity`` prototypes on a grid of
    ``n_points[i]`` points in dimension i (from ``lows[i]``, ``resolutions[i]`` apart), sized
    here once and for all (for :func:`prototype_slots`: a capacity beyond the grid's points
    holds the same trees), and its one leaf: the whole domain, Q = ``initial_value``.
    ``categorical`` has bit i set when dimension i is categorical; the keywords are the
    settings' codes (``SCHEDULE_*`` ...) and thresholds."""
    d = len(n_points)
    n = np.array(n_points, dtype=np.int64)
    dstride = np.ones(d, dtype=np.int64)  # linear grid key = x . dstride
    for i in range(d - 2, -1, -1):
        dstride[i] = dstride[i + 1] * n[i + 1]
    slots = prototype_slots(capacity, n_points)
    n_nodes, h = _sizes(slots, d)
    ni = np.full((n_nodes, LO + 2 * d + 2**d), -1, dtype=np.int64)
    ni[:, ALIVE] = 0
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[ST_PFREE_TOP] = slots
    state[ST_NFREE_TOP] = n_nodes
    settings = np.zeros(SETTINGS_SIZE, dtype=np.int64)
    settings[SET_NSTATE] = n_state
    settings[SET_BUDGET] = budget
    settings[SET_SCHEDULE] = schedule
    settings[SET_SCALE] = scale
    settings[SET_ROOM] = room
    settings[SET_FALLBACK] = fallback
    settings[SET_SMALL] = small
    settings[SET_CRITERION] = criterion
    settings[SET_RUPTURE] = rupture
    settings[SET_EVIDENCE] = evidence
    settings[SET_CATEGORICAL] = categorical
    settings[SET_CAPACITY] = capacity
    fp = np.zeros(FP_SIZE, dtype=np.float64)
    fp[FP_QLO] = fp[FP_QHI] = initial_value
    fp[FP_B0] = breaking
    fp[FP_M0] = merging
    fp[FP_GAIN] = gain
    tree = TreeArrays(
        ni=ni,
        nb=np.full(n_nodes, np.nan, dtype=np.float64),
        pp=np.zeros((slots, d), dtype=np.int64),
        pv=np.zeros(slots, dtype=np.float64),
        pc=np.zeros(slots, dtype=np.float64),
        prc=np.zeros(slots, dtype=np.int64),
        pfree=np.arange(slots - 1, -1, -1, dtype=np.int64),
        nfree=np.arange(n_nodes - 1, -1, -1, dtype=np.int64),
        hk=np.full(h, -1, dtype=np.int64),
        hv=np.full(h, -1, dtype=np.int64),
        state=state,
        settings=settings,
        counters=np.zeros(COUNTERS_SIZE, dtype=np.int64),
        fp=fp,
        dtop=n - 1,
        dstride=dstride,
        dlow=np.array(lows, dtype=np.float64),
        dres=np.array(resolutions, dtype=np.float64),
    )
    _init_root(tree, float(initial_value))
    return tree


def bind(kernel: Any, *args: Any) -> Callable[..., Any]:
    """``kernel``'s machine code for the types of ``args``, compiled (or loaded from numba's
    cache) now, for the calls made once per experience or greedy step. Calling it skips
    numba's per-call dispatch, which types every argument: for a ``TreeArrays`` bundle that
    costs about 3 us a call, as much as a greedy step's whole search. Every call must pass
    arguments of exactly these types, since the machine code does not check them. Under
    ``NUMBA_DISABLE_JIT=1`` it is the Python function."""
    compile_sig = getattr(kernel, "compile", None)
    if compile_sig is None:
        return cast(Callable[..., Any], kernel)
    # numba.typeof takes ~0.1 ms for a bundle, ten times a tree's construction: look the
    # types up by the arrays' layouts instead
    key = (kernel, _layout(args))
    entry = _BOUND.get(key)
    if entry is None:
        entry = _BOUND[key] = compile_sig(tuple(numba.typeof(a) for a in args))
    return cast(Callable[..., Any], entry)


def _layout(value: Any) -> Any:
    """What numba's type of ``value`` depends on, for arrays, tuples of them and scalars."""
    if isinstance(value, np.ndarray):
        f = value.flags
        return (value.dtype.str, value.ndim, f.c_contiguous, f.f_contiguous, f.writeable,
                f.aligned)
    if isinstance(value, tuple):
        return (type(value), tuple(_layout(v) for v in value))
    return type(value)


_BOUND: dict[Any, Any] = {}


@njit(cache=True)
def _init_root(tree, value):
    """The first leaf: the whole domain, its corners prototypes of Q = ``value``."""
    ni, dtop = tree.ni, tree.dtop
    d = dtop.shape[0]
    root = _n_alloc(ni, tree.nfree, tree.state)
    ni[root, PARENT] = -1
    for i in range(d):
        ni[root, LO + i] = 0
        ni[root, LO + d + i] = dtop[i]
    corner = np.empty(d, dtype=np.int64)
    for c in range(1 << d):
        for i in range(d):
            corner[i] = dtop[i] if (c >> i) & 1 else 0
        _p_alloc(tree.pp, tree.pv, tree.pc, tree.prc, tree.pfree, tree.state, tree.counters,
                 tree.hk, tree.hv, tree.dstride, corner, value)
    _set_corners(ni, tree.prc, tree.hk, tree.hv, tree.dstride, root, d)
    tree.nb[root] = leaf_bound(ni, tree.pv, d, root)
    tree.state[ST_ROOT] = root
    tree.state[ST_NLEAVES] = 1
    update_thresholds(tree.fp, tree.state, tree.settings)


# =============================================================================================
# hash map: linear grid key -> prototype id
# =============================================================================================
@njit(cache=True)
def _point_key(x, dstride):
    k = 0
    for i in range(x.shape[0]):
        k += x[i] * dstride[i]
    return k


@njit(cache=True)
def _slot(key, mask):
    h = key * _HASH_MUL
    h ^= h >> 29
    return h & mask


@njit(cache=True)
def h_find(hk, hv, key):
    mask = hk.shape[0] - 1
    s = _slot(key, mask)
    while True:
        k = hk[s]
        if k == key:
            return hv[s]
        if k == _EMPTY:
            return -1
        s = (s + 1) & mask


@njit(cache=True)
def _h_rebuild(hk, hv, state, pp, prc, dstride):
    hk[:] = _EMPTY
    state[ST_HLIVE] = 0
    state[ST_HTOMB] = 0
    mask = hk.shape[0] - 1
    for pid in range(prc.shape[0]):
        if prc[pid] > 0:
            s = _slot(_point_key(pp[pid], dstride), mask)
            while hk[s] != _EMPTY:
                s = (s + 1) & mask
            hk[s] = _point_key(pp[pid], dstride)
            hv[s] = pid
            state[ST_HLIVE] += 1


@njit(cache=True)
def _h_insert(hk, hv, state, key, pid):
    mask = hk.shape[0] - 1
    s = _slot(key, mask)
    while hk[s] >= 0:
        s = (s + 1) & mask
    if hk[s] == _DELETED:
        state[ST_HTOMB] -= 1
    hk[s] = key
    hv[s] = pid
    state[ST_HLIVE] += 1


@njit(cache=True)
def _h_delete(hk, hv, state, key, pp, prc, dstride):
    mask = hk.shape[0] - 1
    s = _slot(key, mask)
    while hk[s] != key:
        s = (s + 1) & mask
    hk[s] = _DELETED
    state[ST_HLIVE] -= 1
    state[ST_HTOMB] += 1
    # Deleted slots lengthen probes; rehash once they crowd the table.
    if 2 * (state[ST_HLIVE] + state[ST_HTOMB]) > hk.shape[0]:
        _h_rebuild(hk, hv, state, pp, prc, dstride)


# =============================================================================================
# prototype and node allocation
# =============================================================================================
@njit(cache=True)
def _p_alloc(pp, pv, pc, prc, pfree, state, counters, hk, hv, dstride, x, value):
    top = state[ST_PFREE_TOP] - 1
    pid = pfree[top]
    state[ST_PFREE_TOP] = top
    # element by element: a slice assignment compiles numba's shape-mismatch error message
    # (str and repr of ints and tuples), 1.5 s of the first compile for nothing
    for i in range(x.shape[0]):
        pp[pid, i] = x[i]
    pv[pid] = value
    pc[pid] = 0.0  # a new prototype has taken no update yet
    prc[pid] = 0
    state[ST_NPROTO] += 1
    if state[ST_NPROTO] > counters[C_MAX_PROTO]:
        counters[C_MAX_PROTO] = state[ST_NPROTO]
    _h_insert(hk, hv, state, _point_key(x, dstride), pid)
    return pid


@njit(cache=True)
def _p_decref(pp, prc, pfree, state, hk, hv, dstride, pid):
    prc[pid] -= 1
    if prc[pid] == 0:
        _h_delete(hk, hv, state, _point_key(pp[pid], dstride), pp, prc, dstride)
        pfree[state[ST_PFREE_TOP]] = pid
        state[ST_PFREE_TOP] += 1
        state[ST_NPROTO] -= 1


@njit(cache=True)
def _n_alloc(ni, nfree, state):
    top = state[ST_NFREE_TOP] - 1
    nid = nfree[top]
    state[ST_NFREE_TOP] = top
    ni[nid, LEFT] = -1
    ni[nid, RIGHT] = -1
    ni[nid, DIM] = -1
    ni[nid, SPLIT] = 0
    ni[nid, EVIDENCE] = 0
    ni[nid, ALIVE] = 1
    if nid + 1 > state[ST_NODE_HW]:
        state[ST_NODE_HW] = nid + 1
    return nid


@njit(cache=True)
def _n_free(ni, nfree, state, nid):
    ni[nid, ALIVE] = 0
    ni[nid, DIM] = -1
    ni[nid, LEFT] = -1
    ni[nid, RIGHT] = -1
    nfree[state[ST_NFREE_TOP]] = nid
    state[ST_NFREE_TOP] += 1


# =============================================================================================
# look-ups
# =============================================================================================
@njit(cache=True)
def snap(xf, dlow, dres, dtop, out):
    """Grid indices of the float point ``xf`` into ``out``; True if it had to be clipped."""
    clipped = False
    for i in range(xf.shape[0]):
        k = np.rint((xf[i] - dlow[i]) / dres[i])
        if k < 0:
            k = 0.0
            clipped = True
        elif k > dtop[i]:
            k = float(dtop[i])
            clipped = True
        out[i] = np.int64(k)
    return clipped


@njit(cache=True)
def _find_leaf(ni, root, x):
    node = root
    while ni[node, DIM] >= 0:
        if x[ni[node, DIM]] < ni[node, SPLIT]:
            node = ni[node, LEFT]
        else:
            node = ni[node, RIGHT]
    return node


@njit(cache=True)
def _lerp(a, b, t):
    # a + t (b - a) is monotone in t under rounding and exactly a when a == b: the max over
    # actions relies on both
    return a + t * (b - a)


@njit(cache=True)
def _reduce(ni, pv, d, leaf, x, buf, n_reduce):
    """Load ``leaf``'s corner values into ``buf`` and interpolate away dims ``0 .. n_reduce-1``
    at ``x``, one dimension at a time; ``buf[:2**(d - n_reduce)]`` then holds the values at the
    remaining dims' corners (same order as the corner bits)."""
    hi0 = LO + d
    co = LO + 2 * d
    n = 1 << d
    for c in range(n):
        buf[c] = pv[ni[leaf, co + c]]
    for i in range(n_reduce):
        lo = ni[leaf, LO + i]
        t = (x[i] - lo) / (ni[leaf, hi0 + i] - lo)
        n >>= 1
        for k in range(n):
            buf[k] = _lerp(buf[2 * k], buf[2 * k + 1], t)


@njit(cache=True)
def _interp(ni, pv, d, leaf, x):
    """Multilinear interpolation of ``leaf``'s corner prototypes at grid point ``x``."""
    buf = np.empty(1 << d)
    _reduce(ni, pv, d, leaf, x, buf, d)
    return buf[0]


# Rounding of the nested lerps may put Q a few ulps above its largest corner; the bound
# covers that, relative to the corner values' magnitude.
_BOUND_MARGIN = 1e-12


@njit(cache=True)
def leaf_bound(ni, pv, d, leaf):
    co = LO + 2 * d
    top = -np.inf
    mag = 0.0
    for c in range(1 << d):
        v = pv[ni[leaf, co + c]]
        if v > top:
            top = v
        if abs(v) > mag:
            mag = abs(v)
    return top + _BOUND_MARGIN * mag


@njit(cache=True)
def _refresh_up(ni, nb, pv, d, node):
    """Recompute the bounds from ``node`` up to the root, stopping where one is unchanged
    (everything above was consistent with it)."""
    while node >= 0:
        if ni[node, DIM] < 0:
            new = leaf_bound(ni, pv, d, node)
        else:
            new = max(nb[ni[node, LEFT]], nb[ni[node, RIGHT]])
        if new == nb[node]:
            return
        nb[node] = new
        node = ni[node, PARENT]


@njit(cache=True)
def value_at(ni, pv, state, x):
    return _interp(ni, pv, x.shape[0], _find_leaf(ni, state[ST_ROOT], x), x)


@njit(cache=True)
def values_of(ni, pv, state, xs, out):
    for k in range(xs.shape[0]):
        out[k] = value_at(ni, pv, state, xs[k])


@njit(cache=True)
def max_over_actions(ni, nb, pv, state, settings, dtop, x):
    """Exact ``max_a Q(s, a)`` over the action grid; ``s`` is ``x[:n_state]``.

    Visits only the leaves whose state extent holds ``s`` and whose bound can reach the
    best value found so far (branch and bound); inside a leaf Q is
    multilinear in the action coordinates, so its maximum over the grid points
    that leaf owns is at the extreme owned points. The winning action is
    written into ``x[n_state:]``; ties go to the lowest flat action index. With
    one action dimension the result is bitwise that of evaluating every action
    with ``_interp``, ties included (see ``_best_in_leaf_1d``).
    """
    d = x.shape[0]
    ns = settings[SET_NSTATE]
    na = d - ns
    hi0 = LO + d
    stack = np.empty(64 + np.sum(dtop), dtype=np.int64)
    buf = np.empty(1 << d)
    best_a = np.empty(na, dtype=np.int64)
    best = -np.inf
    best_idx = -1
    stack[0] = state[ST_ROOT]
    top = 1
    while top > 0:
        top -= 1
        node = stack[top]
        if nb[node] < best:
            continue  # nothing in this box can reach the best so far, nor tie with it
        j = ni[node, DIM]
        if j >= 0:
            if j < ns:
                if x[j] < ni[node, SPLIT]:
                    stack[top] = ni[node, LEFT]
                else:
                    stack[top] = ni[node, RIGHT]
                top += 1
            else:
                # the more promising child is popped first; on equal bounds the lower actions
                left = ni[node, LEFT]
                right = ni[node, RIGHT]
                if nb[right] > nb[left]:
                    stack[top] = left
                    stack[top + 1] = right
                else:
                    stack[top] = right
                    stack[top + 1] = left
                top += 2
            continue
        _reduce(ni, pv, d, node, x, buf, ns)  # the state part, shared by every action
        if na == 1:
            a, v = _best_in_leaf_1d(ni, node, d, dtop, buf[0], buf[1])
            if v > best or (v == best and a < best_idx):
                best = v
                best_idx = a
                best_a[0] = a
            continue
        for c in range(1 << na):
            dup = False
            idx = 0
            for k in range(na):
                i = ns + k
                lo = ni[node, LO + i]
                hi = ni[node, hi0 + i]
                if hi != dtop[i]:
                    hi -= 1  # the leaf owns [lo, hi) only
                if (c >> k) & 1:
                    if hi == lo:
                        dup = True
                    x[i] = hi
                else:
                    x[i] = lo
                idx = idx * (dtop[i] + 1) + x[i]
            if dup:
                continue
            v = _interp(ni, pv, d, node, x)
            if v > best or (v == best and idx < best_idx):
                best = v
                best_idx = idx
                for k in range(na):
                    best_a[k] = x[ns + k]
    for k in range(na):
        x[ns + k] = best_a[k]
    return best


@njit(cache=True)
def _best_in_leaf_1d(ni, leaf, d, dtop, v_lo, v_hi):
    """Lowest-index maximiser of Q(s, .) over the action grid points a leaf owns, for one action
    dimension, given Q at the leaf's action-low and action-high faces. Q is ``_lerp(v_lo, v_hi,
    t)``, monotone in ``a`` under rounding, so the maximum is at an end; when it is at the high
    end, rounding may make a plateau reaching down, whose lowest point a binary search finds."""
    i = d - 1
    lo = ni[leaf, LO + i]
    hi = ni[leaf, LO + d + i]
    span = hi - lo
    last = hi if hi == dtop[i] else hi - 1
    if not v_hi > v_lo or last == lo:
        return lo, v_lo
    v_last = _lerp(v_lo, v_hi, (last - lo) / span)
    if not v_last > v_lo:
        return lo, v_lo
    left = lo  # value < v_last
    right = last  # value == v_last
    while right - left > 1:
        mid = (left + right) // 2
        if _lerp(v_lo, v_hi, (mid - lo) / span) >= v_last:
            right = mid
        else:
            left = mid
    return right, v_last


# =============================================================================================
# thresholds
# =============================================================================================
@njit(cache=True)
def update_thresholds(fp, state, settings):
    if settings[SET_SCHEDULE] == SCHEDULE_RISING:
        fill = state[ST_NPROTO] / settings[SET_CAPACITY]
        factor = 1.0 + fp[FP_GAIN] * fill / (1.0 - fill + _FILL_EPS)
    else:
        factor = 1.0
    if settings[SET_SCALE] == SCALE_RANGE:
        factor *= fp[FP_QHI] - fp[FP_QLO]
    fp[FP_BTH] = fp[FP_B0] * factor
    fp[FP_MTH] = fp[FP_M0] * factor


# =============================================================================================
# rupture
# =============================================================================================
@njit(cache=True)
def _cross_points(ni, leaf, x, d):
    """Grid points of the full cross through ``x`` that are not corners of ``leaf``."""
    hi0 = LO + d
    n_choice = np.empty(d, dtype=np.int64)
    total = 1
    for i in range(d):
        n_choice[i] = 3 if ni[leaf, LO + i] < x[i] < ni[leaf, hi0 + i] else 2
        total *= n_choice[i]
    pts = np.empty((total - (1 << d), d), dtype=np.int64)
    digit = np.zeros(d, dtype=np.int64)
    y = np.empty(d, dtype=np.int64)
    n = 0
    for _ in range(total):
        inner = False
        for i in range(d):
            if n_choice[i] == 3 and digit[i] == 1:
                inner = True
                y[i] = x[i]
            elif digit[i] == 0:
                y[i] = ni[leaf, LO + i]
            else:
                y[i] = ni[leaf, hi0 + i]
        if inner:
            for i in range(d):  # not pts[n, :] = y: see _p_alloc
                pts[n, i] = y[i]
            n += 1
        for i in range(d):  # mixed-radix increment
            digit[i] += 1
            if digit[i] < n_choice[i]:
                break
            digit[i] = 0
    return pts


@njit(cache=True)
def _count_missing(hk, hv, dstride, pts):
    missing = 0
    for k in range(pts.shape[0]):
        if h_find(hk, hv, _point_key(pts[k], dstride)) < 0:
            missing += 1
    return missing


@njit(cache=True)
def _set_corners(ni, prc, hk, hv, dstride, leaf, d):
    hi0 = LO + d
    co = LO + 2 * d
    y = np.empty(d, dtype=np.int64)
    for c in range(1 << d):
        for i in range(d):
            y[i] = ni[leaf, hi0 + i] if (c >> i) & 1 else ni[leaf, LO + i]
        pid = h_find(hk, hv, _point_key(y, dstride))
        ni[leaf, co + c] = pid
        prc[pid] += 1


@njit(cache=True)
def _rupture(ni, nb, pp, pv, pc, prc, pfree, nfree, hk, hv, state, counters, dstride, leaf, x,
             delta, pts):
    """Full cross of ``leaf`` at ``x`` (dimension-index order); prototype at ``x`` := Q + delta
    (with delta 0, a structure-only rupture, an existing prototype at ``x`` is kept)."""
    d = x.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    q_old = _interp(ni, pv, d, leaf, x)
    for k in range(pts.shape[0]):
        if h_find(hk, hv, _point_key(pts[k], dstride)) < 0:
            _p_alloc(pp, pv, pc, prc, pfree, state, counters, hk, hv, dstride, pts[k],
                     _interp(ni, pv, d, leaf, pts[k]))
    old_corners = ni[leaf, co:co + (1 << d)].copy()
    pieces = np.empty(1 << d, dtype=np.int64)
    nxt = np.empty(1 << d, dtype=np.int64)
    split = np.empty(1 << d, dtype=np.int64)  # pieces that were split, in order
    n_split = 0
    pieces[0] = leaf
    n_pieces = 1
    for j in range(d):
        if not (ni[leaf, LO + j] < x[j] < ni[leaf, hi0 + j]):
            continue
        n_next = 0
        for k in range(n_pieces):
            p = pieces[k]
            left = _n_alloc(ni, nfree, state)
            right = _n_alloc(ni, nfree, state)
            for i in range(d):
                ni[left, LO + i] = ni[p, LO + i]
                ni[left, hi0 + i] = ni[p, hi0 + i]
                ni[right, LO + i] = ni[p, LO + i]
                ni[right, hi0 + i] = ni[p, hi0 + i]
            ni[left, hi0 + j] = x[j]
            ni[right, LO + j] = x[j]
            ni[left, PARENT] = p
            ni[right, PARENT] = p
            split[n_split] = p
            n_split += 1
            ni[p, DIM] = j
            ni[p, SPLIT] = x[j]
            ni[p, LEFT] = left
            ni[p, RIGHT] = right
            nxt[n_next] = left
            nxt[n_next + 1] = right
            n_next += 2
        for k in range(n_next):
            pieces[k] = nxt[k]
        n_pieces = n_next
    for k in range(n_pieces):
        _set_corners(ni, prc, hk, hv, dstride, pieces[k], d)
    for c in range(1 << d):
        # each old corner is a corner of exactly one new piece, so none is freed here
        _p_decref(pp, prc, pfree, state, hk, hv, dstride, old_corners[c])
        ni[leaf, co + c] = -1
    state[ST_NLEAVES] += n_pieces - 1
    counters[C_RUPTURES] += 1
    if delta != 0.0:
        # a structure-only rupture (delta 0) keeps a prototype that was already at x: it
        # is a corner of the neighbours too, and their Q must not move
        _observe(pv, pc, h_find(hk, hv, _point_key(x, dstride)), q_old + delta)
    # bounds: the new leaves, then the split pieces children-first, then up from the leaf
    for k in range(n_pieces):
        nb[pieces[k]] = leaf_bound(ni, pv, d, pieces[k])
    for k in range(n_split - 1, -1, -1):
        p = split[k]
        nb[p] = max(nb[ni[p, LEFT]], nb[ni[p, RIGHT]])
    _refresh_up(ni, nb, pv, d, ni[leaf, PARENT])


@njit(cache=True)
def _corner_weights(ni, leaf, x, w):
    """The multilinear interpolation weights of ``leaf``'s corners at x into ``w``; returns
    the sum of their squares."""
    d = x.shape[0]
    hi0 = LO + d
    sumsq = 0.0
    for c in range(1 << d):
        wc = 1.0
        for i in range(d):
            lo = ni[leaf, LO + i]
            t = (x[i] - lo) / (ni[leaf, hi0 + i] - lo)
            wc *= t if (c >> i) & 1 else 1.0 - t
        w[c] = wc
        sumsq += wc * wc
    return sumsq


@njit(cache=True)
def _spread(ni, nb, pv, state, dtop, leaf, x, delta):
    """The spread rule (``FALLBACK_SPREAD``, for small updates, the update after a coarse
    rupture and the capacity fallback): move Q(x) by delta through the leaf's corners, by
    their weights, exactly at x."""
    d = x.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    w = np.empty(1 << d)
    sumsq = _corner_weights(ni, leaf, x, w)
    for c in range(1 << d):
        pv[ni[leaf, co + c]] += delta * w[c] / sumsq
    # every leaf sharing one of these corners needs its bound refreshed
    _corner_sharers(ni, nb, pv, state, dtop, ni[leaf, LO:hi0], ni[leaf, hi0:co],
                    np.empty(0, dtype=np.int64), True)


@njit(cache=True)
def _convex(ni, nb, pv, state, dtop, leaf, x, target):
    """Non-expansive fallback: move each corner of the leaf towards ``target`` by its
    interpolation weight at x. Every new corner value is a convex combination of its old
    value and the target, so Q stays within the hull of the values written."""
    d = x.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    w = np.empty(1 << d)
    _corner_weights(ni, leaf, x, w)
    for c in range(1 << d):
        pid = ni[leaf, co + c]
        pv[pid] += w[c] * (target - pv[pid])
    _corner_sharers(ni, nb, pv, state, dtop, ni[leaf, LO:hi0], ni[leaf, hi0:co],
                    np.empty(0, dtype=np.int64), True)


@njit(cache=True, inline="always")
def _observe(pv, pc, pid, value):
    """An update at a prototype's own point: it takes ``value`` and one whole visit."""
    pv[pid] = value
    pc[pid] += 1.0


@njit(cache=True)
def _count_steps(ni, nb, pv, pc, state, dtop, leaf, x, target):
    """The visit-count rule (``FALLBACK_COUNTS``): each corner c of the leaf adds its
    interpolation weight w_c at x to its visit weight and moves by ``w_c / pc_c`` of the
    error at x. A corner that has taken no update yet moves by the whole error; one that has
    taken many moves little, so a prototype averages what it was asked to be instead of
    being overwritten by the last sample near it. Q(x) moves towards the target and never
    past it (its change is sum(w_c**2 / pc_c) <= 1 of the error)."""
    d = x.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    w = np.empty(1 << d)
    _corner_weights(ni, leaf, x, w)
    err = target - _interp(ni, pv, d, leaf, x)
    for c in range(1 << d):
        if w[c] > 0.0:
            pid = ni[leaf, co + c]
            pc[pid] += w[c]
            pv[pid] += w[c] / pc[pid] * err
    _corner_sharers(ni, nb, pv, state, dtop, ni[leaf, LO:hi0], ni[leaf, hi0:co],
                    np.empty(0, dtype=np.int64), True)


@njit(cache=True, inline="always")
def _corner_of(ni, leaf, x):
    """The index of the corner of ``leaf`` at x (bit i set: x is at the high side in
    dimension i), or -1 when x is not one of its corners."""
    d = x.shape[0]
    corner = 0
    for i in range(d):
        if x[i] == ni[leaf, LO + d + i]:
            corner |= 1 << i
        elif x[i] != ni[leaf, LO + i]:
            return -1
    return corner


@njit(cache=True)
def _set_value(ni, nb, pv, pc, state, settings, dtop, leaf, x, target):
    """Move Q(x) to ``target`` within ``leaf``: exactly at a corner, otherwise by the
    fallback rule (``_spread`` exactly, ``_convex`` and ``_count_steps`` part of the way)."""
    d = x.shape[0]
    corner = _corner_of(ni, leaf, x)
    if corner >= 0:
        _observe(pv, pc, ni[leaf, LO + 2 * d + corner], target)
        _corner_sharers(ni, nb, pv, state, dtop, x, x, np.empty(0, dtype=np.int64), True)
    elif settings[SET_FALLBACK] == FALLBACK_COUNTS:
        _count_steps(ni, nb, pv, pc, state, dtop, leaf, x, target)
    elif settings[SET_FALLBACK] == FALLBACK_CONVEX:
        _convex(ni, nb, pv, state, dtop, leaf, x, target)
    else:
        _spread(ni, nb, pv, state, dtop, leaf, x, target - _interp(ni, pv, d, leaf, x))


# =============================================================================================
# merging
# =============================================================================================
@njit(cache=True)
def _face_neighbor(ni, dtop, leaf, j, side):
    """The leaf sharing ``leaf``'s whole face on ``side`` (0 low, 1 high) of dimension j, or -1.

    Climbs to the ancestor whose split makes that face, then descends its other side towards
    the point just across the face: near neighbours cost a short walk, not a root descent.
    """
    d = dtop.shape[0]
    hi0 = LO + d
    if side == 1:
        c = ni[leaf, hi0 + j]
        if c == dtop[j]:
            return -1
        probe = c
    else:
        c = ni[leaf, LO + j]
        if c == 0:
            return -1
        probe = c - 1
    node = ni[leaf, PARENT]
    while node >= 0 and not (ni[node, DIM] == j and ni[node, SPLIT] == c):
        node = ni[node, PARENT]
    if node < 0:
        return -1
    other = ni[node, RIGHT] if side == 1 else ni[node, LEFT]
    while ni[other, DIM] >= 0:
        jj = ni[other, DIM]
        v = probe if jj == j else ni[leaf, LO + jj]
        other = ni[other, LEFT] if v < ni[other, SPLIT] else ni[other, RIGHT]
    for i in range(d):
        if i == j:
            continue
        if ni[other, LO + i] != ni[leaf, LO + i] or ni[other, hi0 + i] != ni[leaf, hi0 + i]:
            return -1
    return other


@njit(cache=True, inline="always")
def _lost_deviation(ni, pv, co, a, b, bit, c, t):
    """|v - M's interpolation| at the face corner ``c + bit`` of A that a merge of A (lower
    in the dimension of ``bit``) and B loses; ``t`` is that face's position across M."""
    m = (1.0 - t) * pv[ni[a, co + c]] + t * pv[ni[b, co + c + bit]]
    return abs(pv[ni[a, co + c + bit]] - m)


@njit(cache=True)
def _merge_deviation(ni, pv, d, a, b, j):
    """Largest |v - M's interpolation| over the corners A and B lose when merged into M.

    ``a`` is the lower leaf in dimension ``j``; those corners are the shared face's.
    """
    co = LO + 2 * d
    lo = ni[a, LO + j]
    t = (ni[a, LO + d + j] - lo) / (ni[b, LO + d + j] - lo)
    worst = 0.0
    bit = 1 << j
    for c in range(1 << d):
        if c & bit:
            continue
        dev = _lost_deviation(ni, pv, co, a, b, bit, c, t)
        if dev > worst:
            worst = dev
    return worst


@njit(cache=True)
def _state_gap(ni, nb, pv, state, settings, dtop, point, v):
    """How far ``v`` lies below max_a Q at ``point``'s state (0 when it is the max)."""
    x = point.copy()
    g = max_over_actions(ni, nb, pv, state, settings, dtop, x) - v
    return g if g > 0.0 else 0.0


@njit(cache=True)
def _merge_cost(ni, nb, pp, pv, state, settings, dtop, a, b, j):
    """What merging A (lower in j) and B costs: with the value criterion the largest change
    of Q at a lost corner (``_merge_deviation``); with the policy criterion only the part of
    each change that can reach the max over actions at that corner's state, since Q-learning
    reads Q only through that max (backups and the greedy policy).

    The policy path keeps its own loop: one loop with the policy branch inside made the
    default (value) path about 13% slower in ``benchmarks/bench_moving.py``."""
    d = dtop.shape[0]
    if settings[SET_CRITERION] == CRITERION_VALUE:
        return _merge_deviation(ni, pv, d, a, b, j)
    co = LO + 2 * d
    lo = ni[a, LO + j]
    t = (ni[a, LO + d + j] - lo) / (ni[b, LO + d + j] - lo)
    worst = 0.0
    bit = 1 << j
    for c in range(1 << d):
        if c & bit:
            continue
        dev = _lost_deviation(ni, pv, co, a, b, bit, c, t)
        if dev > worst:
            pid = ni[a, co + c + bit]
            dev -= _state_gap(ni, nb, pv, state, settings, dtop, pp[pid], pv[pid])
            if dev > worst:
                worst = dev
    return worst


@njit(cache=True)
def _drop_face(pp, prc, pfree, state, hk, hv, dstride, ni, a, j, d):
    """Release A's and B's references to the shared face corners (A is the lower leaf)."""
    co = LO + 2 * d
    bit = 1 << j
    for c in range(1 << d):
        if c & bit:
            pid = ni[a, co + c]
            _p_decref(pp, prc, pfree, state, hk, hv, dstride, pid)
            _p_decref(pp, prc, pfree, state, hk, hv, dstride, pid)


@njit(cache=True)
def _argsort(keys, order, tmp):
    """``order`` = the indices that sort ``keys`` (stable bottom-up merge sort). Written out
    because numba's own argsort adds about 1.5 s to a fresh compile, for a few hundred keys."""
    m = keys.shape[0]
    for k in range(m):
        order[k] = k
    width = 1
    while width < m:
        lo = 0
        while lo < m - width:
            mid = lo + width
            hi = min(lo + 2 * width, m)
            i, j, k = lo, mid, lo
            while i < mid and j < hi:
                if keys[order[j]] < keys[order[i]]:
                    tmp[k] = order[j]
                    j += 1
                else:
                    tmp[k] = order[i]
                    i += 1
                k += 1
            while i < mid:
                tmp[k] = order[i]
                i += 1
                k += 1
            while j < hi:
                tmp[k] = order[j]
                j += 1
                k += 1
            for k in range(lo, hi):
                order[k] = tmp[k]
            lo += 2 * width
        width *= 2


@njit(cache=True)
def _find_cut(glo, ghi, perm, s, e, d):
    """First dimension (index order) with a guillotine cut; the most balanced one there."""
    m = e - s
    keys = np.empty(m, dtype=np.int64)
    order = np.empty(m, dtype=np.int64)
    tmp = np.empty(m, dtype=np.int64)
    for j in range(d):
        for k in range(m):
            keys[k] = glo[perm[s + k], j]
        _argsort(keys, order, tmp)
        best_c = -1
        best_bal = m + 1
        prefmax = -1
        prev = -1
        for k in range(m):
            b = perm[s + order[k]]
            lo = glo[b, j]
            if k > 0 and lo > prev and prefmax <= lo:
                bal = abs(2 * k - m)
                if bal < best_bal:
                    best_bal = bal
                    best_c = lo
            if ghi[b, j] > prefmax:
                prefmax = ghi[b, j]
            prev = lo
        if best_c >= 0:
            return j, best_c
    return -1, -1


@njit(cache=True)
def _common_ancestor(ni, a, b):
    """The smallest common ancestor of nodes ``a`` and ``b``."""
    da = 0
    n = a
    while ni[n, PARENT] >= 0:
        n = ni[n, PARENT]
        da += 1
    db = 0
    n = b
    while ni[n, PARENT] >= 0:
        n = ni[n, PARENT]
        db += 1
    na_ = a
    nb_ = b
    while da > db:
        na_ = ni[na_, PARENT]
        da -= 1
    while db > da:
        nb_ = ni[nb_, PARENT]
        db -= 1
    while na_ != nb_:
        na_ = ni[na_, PARENT]
        nb_ = ni[nb_, PARENT]
    return na_


@njit(cache=True)
def _subtree(ni, anc, b, leaf_ids, internals):
    """The leaves under ``anc`` except ``b`` into ``leaf_ids`` (A stands for the merged M,
    which keeps A's id) and its internal nodes into ``internals``, depth first; returns how
    many of each."""
    stack = np.empty(leaf_ids.shape[0] + 64, dtype=np.int64)
    n_leaf = 0
    n_int = 0
    stack[0] = anc
    top = 1
    while top > 0:
        top -= 1
        node = stack[top]
        if ni[node, DIM] >= 0:
            internals[n_int] = node
            n_int += 1
            stack[top] = ni[node, LEFT]
            stack[top + 1] = ni[node, RIGHT]
            top += 2
        elif node != b:
            leaf_ids[n_leaf] = node
            n_leaf += 1
    return n_leaf, n_int


@njit(cache=True)
def _merged_boxes(ni, leaf_ids, n_leaf, a, b, j, d):
    """The boxes the rebuilt subtree must tile: its leaves', with A's grown over B's in
    dimension j (the merged leaf M)."""
    hi0 = LO + d
    glo = np.empty((n_leaf, d), dtype=np.int64)
    ghi = np.empty((n_leaf, d), dtype=np.int64)
    for k in range(n_leaf):
        for i in range(d):
            glo[k, i] = ni[leaf_ids[k], LO + i]
            ghi[k, i] = ni[leaf_ids[k], hi0 + i]
        if leaf_ids[k] == a:
            ghi[k, j] = ni[b, hi0 + j]
    return glo, ghi


@njit(cache=True)
def _plan_cuts(glo, ghi, d, tdim, tsplit, tchild):
    """Recursive guillotine cuts of the boxes (D4), planned in scratch arrays only: temp node
    t (0 the subtree's root, parents numbered before children) splits dimension ``tdim[t]`` at
    ``tsplit[t]``; ``tchild[t, side]`` is a temp node (>= 0) or box k as ``-(k+1)``. Returns
    False when some group of boxes has no cut. An explicit stack of (start, end, temp node)."""
    n_leaf = glo.shape[0]
    perm = np.arange(n_leaf)
    tasks = np.empty((n_leaf, 3), dtype=np.int64)
    tasks[0, 0] = 0
    tasks[0, 1] = n_leaf
    tasks[0, 2] = 0
    n_tasks = 1
    t_used = 1
    while n_tasks > 0:
        n_tasks -= 1
        s = tasks[n_tasks, 0]
        e = tasks[n_tasks, 1]
        tn = tasks[n_tasks, 2]
        cj, cc = _find_cut(glo, ghi, perm, s, e, d)
        if cj < 0:
            return False
        # partition perm[s:e]: boxes below the cut first
        lo_i = s
        hi_i = e - 1
        while lo_i <= hi_i:
            if ghi[perm[lo_i], cj] <= cc:
                lo_i += 1
            else:
                tmp = perm[lo_i]
                perm[lo_i] = perm[hi_i]
                perm[hi_i] = tmp
                hi_i -= 1
        mid = lo_i
        tdim[tn] = cj
        tsplit[tn] = cc
        for side in range(2):
            ss = s if side == 0 else mid
            ee = mid if side == 0 else e
            if ee - ss == 1:
                tchild[tn, side] = -(perm[ss] + 1)
            else:
                tchild[tn, side] = t_used
                tasks[n_tasks, 0] = ss
                tasks[n_tasks, 1] = ee
                tasks[n_tasks, 2] = t_used
                n_tasks += 1
                t_used += 1
    return True


@njit(cache=True)
def _commit_rebuild(ni, pp, prc, pfree, nfree, hk, hv, state, dstride, a, b, j, anc, internals,
                    n_int, leaf_ids, tdim, tsplit, tchild, node_of):
    """Carry out a planned rebuild: M takes A's slot, B and the old internal nodes under the
    ancestor (but the ancestor itself, temp node 0) are freed, the other temp nodes get slots
    (``node_of``), and links and boxes are set top-down."""
    d = dstride.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    n_t = tdim.shape[0]
    for k in range(n_int):
        if internals[k] != anc:
            _n_free(ni, nfree, state, internals[k])
    bit = 1 << j
    _drop_face(pp, prc, pfree, state, hk, hv, dstride, ni, a, j, d)
    for c in range(1 << d):
        if c & bit:
            ni[a, co + c] = ni[b, co + c]
    ni[a, hi0 + j] = ni[b, hi0 + j]
    _n_free(ni, nfree, state, b)
    node_of[0] = anc
    for t in range(1, n_t):
        node_of[t] = _n_alloc(ni, nfree, state)
    # temp nodes were numbered parent-before-child, so boxes can be set top-down
    for t in range(n_t):
        nid = node_of[t]
        jj = tdim[t]
        ni[nid, DIM] = jj
        ni[nid, SPLIT] = tsplit[t]
        for side in range(2):
            ch = tchild[t, side]
            cid = node_of[ch] if ch >= 0 else leaf_ids[-ch - 1]
            ni[nid, LEFT + side] = cid
            ni[cid, PARENT] = nid
            if ch >= 0:
                for i in range(d):
                    ni[cid, LO + i] = ni[nid, LO + i]
                    ni[cid, hi0 + i] = ni[nid, hi0 + i]
                if side == 0:
                    ni[cid, hi0 + jj] = tsplit[t]
                else:
                    ni[cid, LO + jj] = tsplit[t]


@njit(cache=True)
def _rebuild_bounds(ni, nb, pv, d, a, anc, node_of):
    """Bounds after a rebuild: M, then the new internal nodes children-first (they were
    numbered parent-first), then up from the ancestor."""
    nb[a] = leaf_bound(ni, pv, d, a)
    for t in range(node_of.shape[0] - 1, -1, -1):
        nid = node_of[t]
        nb[nid] = max(nb[ni[nid, LEFT]], nb[ni[nid, RIGHT]])
    _refresh_up(ni, nb, pv, d, ni[anc, PARENT])


@njit(cache=True)
def _rebuild(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters, dstride, a, b, j):
    """Merge non-siblings A (lower in j) and B: guillotine rebuild under their smallest common
    ancestor (thesis 3.6 a-h). Returns False, with the tree untouched, if it is impossible:
    the cuts are planned in scratch arrays (``_plan_cuts``) before anything is changed."""
    d = dstride.shape[0]
    anc = _common_ancestor(ni, a, b)
    cap = state[ST_NLEAVES] + 1
    leaf_ids = np.empty(cap, dtype=np.int64)
    internals = np.empty(cap, dtype=np.int64)
    n_leaf, n_int = _subtree(ni, anc, b, leaf_ids, internals)
    glo, ghi = _merged_boxes(ni, leaf_ids, n_leaf, a, b, j, d)
    n_t = n_leaf - 1
    tdim = np.empty(n_t, dtype=np.int64)
    tsplit = np.empty(n_t, dtype=np.int64)
    tchild = np.empty((n_t, 2), dtype=np.int64)
    if not _plan_cuts(glo, ghi, d, tdim, tsplit, tchild):
        counters[C_REBUILD_FAILS] += 1
        return False
    node_of = np.empty(n_t, dtype=np.int64)
    _commit_rebuild(ni, pp, prc, pfree, nfree, hk, hv, state, dstride, a, b, j, anc, internals,
                    n_int, leaf_ids, tdim, tsplit, tchild, node_of)
    _rebuild_bounds(ni, nb, pv, d, a, anc, node_of)
    state[ST_NLEAVES] -= 1
    counters[C_NONSIBLING_MERGES] += 1
    return True


@njit(cache=True, inline="always")
def _try_merge(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
               dstride, x_leaf, other, j):
    """Merge two face-sharing leaves if the merging threshold allows; the merged leaf or -1."""
    if ni[x_leaf, LO + j] < ni[other, LO + j]:
        a = x_leaf
        b = other
    else:
        a = other
        b = x_leaf
    if settings[SET_CRITERION] == CRITERION_VALUE:  # the hot path: keep it a plain call
        cost = _merge_deviation(ni, pv, dstride.shape[0], a, b, j)
    else:
        cost = _merge_cost(ni, nb, pp, pv, state, settings, dtop, a, b, j)
    if cost > fp[FP_MTH]:
        return -1
    return _merge(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters, dstride, a, b, j)


@njit(cache=True)
def _merge_siblings(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters, dstride, a, b, j):
    """Merge sibling leaves A (lower in j) and B into their parent, which becomes a leaf;
    returns the parent."""
    d = dstride.shape[0]
    co = LO + 2 * d
    parent = ni[a, PARENT]
    bit = 1 << j
    for c in range(1 << d):
        ni[parent, co + c] = ni[b, co + c] if c & bit else ni[a, co + c]
    # parent's references replace A's lower-face and B's upper-face ones
    _drop_face(pp, prc, pfree, state, hk, hv, dstride, ni, a, j, d)
    ni[parent, DIM] = -1
    ni[parent, LEFT] = -1
    ni[parent, RIGHT] = -1
    _n_free(ni, nfree, state, a)
    _n_free(ni, nfree, state, b)
    state[ST_NLEAVES] -= 1
    counters[C_SIBLING_MERGES] += 1
    _refresh_up(ni, nb, pv, d, parent)
    return parent


@njit(cache=True)
def _merge(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters, dstride, a, b, j):
    """Merge face-sharing leaves A (lower in dimension j) and B; the merged leaf, or -1 when
    the guillotine rebuild is impossible (the tree is then untouched)."""
    parent = ni[a, PARENT]
    if parent >= 0 and parent == ni[b, PARENT]:
        merged = _merge_siblings(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters,
                                 dstride, a, b, j)
    elif _rebuild(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters, dstride, a, b, j):
        merged = a
    else:
        return -1
    counters[C_MERGES] += 1
    ni[merged, EVIDENCE] = 0  # a merged leaf gathers its evidence afresh
    return merged


@njit(cache=True, inline="always")
def _try_leaf(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
              dstride, leaf):
    """One merge attempt: probe the leaf's faces in order and merge with the first that passes."""
    d = dtop.shape[0]
    counters[C_ATTEMPTS] += 1
    for j in range(d):
        for side in range(2):
            other = _face_neighbor(ni, dtop, leaf, j, side)
            if other < 0:
                continue
            merged = _try_merge(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings,
                                counters, fp, dtop, dstride, leaf, other, j)
            if merged >= 0:
                return merged
    return -1


@njit(cache=True)
def _is_leaf(ni, state, node):
    return 0 <= node < state[ST_NODE_HW] and ni[node, ALIVE] == 1 and ni[node, DIM] < 0


@njit(cache=True)
def _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
                dstride, cand, n_cand, target):
    """Spend the update's merge attempts (``state[ST_LEFT]``): first the candidate leaves (cascading
    into each merged leaf), keeping a quarter of the budget for the round-robin cursor, which
    then gets everything left. With ``target >= 0`` it stops as soon as at most ``target``
    prototypes are held. Returns the number of merges."""
    merges = 0
    reserve = settings[SET_BUDGET] // 4
    stack = np.empty(n_cand + 2, dtype=np.int64)
    for k in range(n_cand):
        stack[k] = cand[n_cand - 1 - k]
    top = n_cand
    while top > 0 and state[ST_LEFT] > reserve:
        if target >= 0 and state[ST_NPROTO] <= target:
            return merges
        top -= 1
        leaf = stack[top]
        if not _is_leaf(ni, state, leaf):
            continue
        state[ST_LEFT] -= 1
        merged = _try_leaf(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp,
                           dtop, dstride, leaf)
        if merged >= 0:
            merges += 1
            stack[top] = merged
            top += 1
    while state[ST_LEFT] > 0:
        if target >= 0 and state[ST_NPROTO] <= target:
            return merges
        hw = state[ST_NODE_HW]
        node = state[ST_CURSOR_NODE]
        if not _is_leaf(ni, state, node) or state[ST_CURSOR_DIR] != 0:
            # advance to the next live leaf slot, round robin
            node = (node + 1) % hw
            for _ in range(hw):
                if _is_leaf(ni, state, node):
                    break
                node = (node + 1) % hw
        state[ST_LEFT] -= 1
        merged = _try_leaf(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp,
                           dtop, dstride, node)
        if merged >= 0:
            merges += 1
            state[ST_CURSOR_NODE] = merged  # cascade: the merged leaf goes next
            state[ST_CURSOR_DIR] = 0
        else:
            state[ST_CURSOR_NODE] = node
            state[ST_CURSOR_DIR] = 1
    return merges


@njit(cache=True)
def merge_pass(tree, budget):
    """``budget`` merge attempts on the round-robin cursor, outside any update, with the
    thresholds of the current fill. Returns the number of merges."""
    update_thresholds(tree.fp, tree.state, tree.settings)
    tree.state[ST_LEFT] = budget
    return _merge_pass(tree.ni, tree.nb, tree.pp, tree.pv, tree.prc, tree.pfree, tree.nfree,
                       tree.hk, tree.hv, tree.state, tree.settings, tree.counters, tree.fp,
                       tree.dtop, tree.dstride, np.empty(0, dtype=np.int64), np.int64(0),
                       np.int64(-1))


@njit(cache=True)
def _cheapest_pair(ni, nb, pp, pv, state, settings, dtop, skip, n_skip, out):
    """The face-sharing pair of leaves whose merge moves Q least: ``out`` = (A, B, j) with A
    the lower leaf in dimension j; returns its deviation (inf if there is none). Pairs
    ``a * d + j`` listed in ``skip[:n_skip]`` (failed rebuilds) are passed over."""
    d = dtop.shape[0]
    best = np.inf
    out[0] = -1
    for node in range(state[ST_NODE_HW]):
        if ni[node, ALIVE] != 1 or ni[node, DIM] >= 0:
            continue
        for j in range(d):
            # np.int64, not the literal 1: numba would compile a second _face_neighbor for
            # the type Literal[int](1)
            other = _face_neighbor(ni, dtop, node, j, np.int64(1))
            if other < 0:
                continue
            dev = _merge_cost(ni, nb, pp, pv, state, settings, dtop, node, other, j)
            if dev < best:
                skipped = False
                for k in range(n_skip):
                    if skip[k] == node * d + j:
                        skipped = True
                if not skipped:
                    best = dev
                    out[0] = node
                    out[1] = other
                    out[2] = j
    return best


@njit(cache=True)
def _corner_sharers(ni, nb, pv, state, dtop, lo, hi, out, refresh):
    """Visit every leaf with a corner in ``{lo_i, hi_i}`` in every dimension i (the corners of
    the box ``[lo, hi]``; with ``lo == hi`` the leaves that have that point as a corner), in
    one descent over the nodes touching the closed box. Stores the first ``len(out)`` of them
    in ``out``, refreshes their bounds if ``refresh``, and returns how many it stored."""
    d = dtop.shape[0]
    hi0 = LO + d
    stack = np.empty(64 + np.sum(dtop), dtype=np.int64)
    stack[0] = state[ST_ROOT]
    top = 1
    n = 0
    while top > 0:
        top -= 1
        node = stack[top]
        j = ni[node, DIM]
        if j >= 0:
            c = ni[node, SPLIT]
            if lo[j] <= c:
                stack[top] = ni[node, LEFT]
                top += 1
            if hi[j] >= c:
                stack[top] = ni[node, RIGHT]
                top += 1
            continue
        shares = True
        for i in range(d):
            a = ni[node, LO + i]
            b = ni[node, hi0 + i]
            if a != lo[i] and a != hi[i] and b != lo[i] and b != hi[i]:
                shares = False
                break
        if not shares:
            continue
        if refresh:
            _refresh_up(ni, nb, pv, d, node)
        if n < out.shape[0]:
            out[n] = node
            n += 1
    return n


# =============================================================================================
# one update (thesis 3.7, steps 2-6)
# =============================================================================================
@njit(cache=True)
def _rupture_point(ni, settings, dtop, leaf, x, y):
    """Where the leaf owning x ruptures: at x itself (thesis 3.7), or with ``RUPTURE_HALVE``
    at the leaf's middle in every ordered dimension where x is strictly inside (coarse
    first, as in Munos and Moore's variable-resolution grids), so x lands in a child half
    the size. ``RUPTURE_BISECT`` cuts one of those ordered dimensions only, the one where
    the leaf is widest as a fraction of the domain (the lowest index on ties), so a cut
    adds ``2**(d-1)`` prototypes instead of up to ``3**d - 2**d``. Either way a
    categorical dimension (``SET_CATEGORICAL``) where x is inside is cut at x: between two
    codes there is nothing to interpolate."""
    d = x.shape[0]
    for i in range(d):
        y[i] = x[i]
    if settings[SET_RUPTURE] == RUPTURE_POINT:
        return
    best = -1
    best_w = -1.0
    for i in range(d):
        lo = ni[leaf, LO + i]
        hi = ni[leaf, LO + d + i]
        if lo < x[i] < hi and not (settings[SET_CATEGORICAL] >> i) & 1:
            y[i] = (lo + hi) // 2
            w = (hi - lo) / max(dtop[i], 1)
            if w > best_w:
                best_w = w
                best = i
    if settings[SET_RUPTURE] == RUPTURE_BISECT:
        for i in range(d):
            if i != best and not (settings[SET_CATEGORICAL] >> i) & 1:
                y[i] = ni[leaf, LO + i]  # on the leaf's face: that dimension is not cut


@njit(cache=True)
def _make_room(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, dtop, dstride,
               x, need, gain):
    """Global make-room: merge the cheapest pairs anywhere in the tree while each costs less
    than ``gain`` and the rupture at x does not fit, within the update's merge attempts."""
    d = x.shape[0]
    capacity = prc.shape[0]
    skip = np.empty(state[ST_LEFT] + 1, dtype=np.int64)
    n_skip = np.int64(0)  # not 0: typing would compile _cheapest_pair for Literal[int](0) too
    pair = np.empty(3, dtype=np.int64)
    y = np.empty(d, dtype=np.int64)
    while state[ST_NPROTO] + need > capacity and state[ST_LEFT] > 0:
        cost = _cheapest_pair(ni, nb, pp, pv, state, settings, dtop, skip, n_skip, pair)
        if pair[0] < 0 or not cost < gain:
            return
        state[ST_LEFT] -= 1
        counters[C_ATTEMPTS] += 1
        if _merge(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, counters, dstride, pair[0],
                  pair[1], pair[2]) < 0:
            skip[n_skip] = pair[0] * d + pair[2]
            n_skip += 1
            continue
        counters[C_ROOM_MERGES] += 1
        leaf = _find_leaf(ni, state[ST_ROOT], x)
        _rupture_point(ni, settings, dtop, leaf, x, y)
        need = _count_missing(hk, hv, dstride, _cross_points(ni, leaf, y, d))


# inlined into q_update (and so into q_update_batch), so the bundle is not passed on: that
# took learn_batch from 8.1 to 7.8 us an experience, a334dd4's speed
@njit(cache=True, inline="always")
def adjust(tree, x, delta):
    """Apply ``delta`` to Q at grid point ``x``. Returns 1 if the tree changed, else 0."""
    ni, nb, pp, pv, prc, pfree = tree.ni, tree.nb, tree.pp, tree.pv, tree.prc, tree.pfree
    nfree, hk, hv, state, settings = tree.nfree, tree.hk, tree.hv, tree.state, tree.settings
    pc = tree.pc
    counters, fp, dtop = tree.counters, tree.fp, tree.dtop
    dstride = tree.dstride
    d = x.shape[0]
    # the arrays' prototypes: N, or the grid's points where fewer (then no rupture needs room)
    capacity = prc.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    leaf = _find_leaf(ni, state[ST_ROOT], x)
    target = np.nan  # Q_before(x) + delta, computed only where it is needed
    if settings[SET_SCALE] == SCALE_RANGE or settings[SET_CRITERION] == CRITERION_POLICY:
        target = _interp(ni, pv, d, leaf, x) + delta
        if target < fp[FP_QLO]:
            fp[FP_QLO] = target
        if target > fp[FP_QHI]:
            fp[FP_QHI] = target
    update_thresholds(fp, state, settings)
    gain = abs(delta)
    if settings[SET_CRITERION] == CRITERION_POLICY:
        # only the part of the change that reaches the max over actions at x's state counts
        gain -= _state_gap(ni, nb, pv, state, settings, dtop, x, max(target, target - delta))
        if gain < 0.0:
            gain = 0.0
    small = not gain > fp[FP_BTH]
    wait = False  # a large update the leaf does not rupture for yet
    if not small and settings[SET_EVIDENCE] > 1:
        # one large error may be one sample's: the leaf ruptures on its SET_EVIDENCE-th
        ni[leaf, EVIDENCE] += 1
        wait = ni[leaf, EVIDENCE] < settings[SET_EVIDENCE]
    if (wait or small and settings[SET_SMALL] == SMALL_ADJUST) and delta != 0.0 \
            and settings[SET_CATEGORICAL] != 0:
        # adjusting would interpolate between categories: separate x's category instead
        for i in range(d):
            if (settings[SET_CATEGORICAL] >> i) & 1 and ni[leaf, LO + i] < x[i] < ni[leaf, hi0 + i]:
                small = False
                wait = False
                break
    if small and (settings[SET_SMALL] == SMALL_SKIP or delta == 0.0):
        counters[C_SKIPPED] += 1
        return 0
    counters[C_APPLIED] += 1
    state[ST_LEFT] = settings[SET_BUDGET]
    cand = np.empty((1 << d) + 1, dtype=np.int64)
    corner = _corner_of(ni, leaf, x)
    if corner >= 0:
        pid = ni[leaf, co + corner]
        _observe(pv, pc, pid, pv[pid] + delta)
        counters[C_CORNER_UPDATES] += 1
    elif small or wait:
        if np.isnan(target):
            target = _interp(ni, pv, d, leaf, x) + delta
        if wait:
            # non-expansive: a large step spread over a coarse leaf would overshoot
            # (Gordon 1995), and the max over actions would pick the overshoot up
            _convex(ni, nb, pv, state, dtop, leaf, x, target)
            counters[C_EVIDENCE_WAITS] += 1
        else:
            _set_value(ni, nb, pv, pc, state, settings, dtop, leaf, x, target)
            counters[C_SMALL_ADJUSTS] += 1
        cand[0] = leaf
        _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
                    dstride, cand, np.int64(1), np.int64(-1))
        return 1
    else:
        y = np.empty(d, dtype=np.int64)
        _rupture_point(ni, settings, dtop, leaf, x, y)
        pts = _cross_points(ni, leaf, y, d)
        need = _count_missing(hk, hv, dstride, pts)
        if state[ST_NPROTO] + need > capacity:
            # free prototypes first, then look again: the owning leaf may have merged, and
            # Q(x) with it, so the update keeps its target Q_before(x) + delta
            if np.isnan(target):
                target = _interp(ni, pv, d, leaf, x) + delta
            if settings[SET_ROOM] == ROOM_GLOBAL:
                _make_room(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters,
                           dtop, dstride, x, need, gain)
            else:
                cand[0] = leaf
                _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters,
                            fp, dtop, dstride, cand, np.int64(1), np.int64(capacity - need))
            leaf = _find_leaf(ni, state[ST_ROOT], x)
            delta = target - _interp(ni, pv, d, leaf, x)
            _rupture_point(ni, settings, dtop, leaf, x, y)
            pts = _cross_points(ni, leaf, y, d)
            need = _count_missing(hk, hv, dstride, pts)
        if state[ST_NPROTO] + need > capacity:
            _set_value(ni, nb, pv, pc, state, settings, dtop, leaf, x, target)
            counters[C_FALLBACKS] += 1
            cand[0] = leaf
            _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp,
                        dtop, dstride, cand, np.int64(1), np.int64(-1))
            return 1
        if settings[SET_RUPTURE] == RUPTURE_POINT:
            _rupture(ni, nb, pp, pv, pc, prc, pfree, nfree, hk, hv, state, counters, dstride,
                     leaf, x, delta, pts)
        else:
            # structure only, then the update lands in x's new, smaller leaf
            if np.isnan(target):
                target = _interp(ni, pv, d, leaf, x) + delta
            _rupture(ni, nb, pp, pv, pc, prc, pfree, nfree, hk, hv, state, counters, dstride,
                     leaf, y, 0.0, pts)
            _set_value(ni, nb, pv, pc, state, settings, dtop, _find_leaf(ni, state[ST_ROOT], x), x,
                       target)
    # the leaves around x: their bounds changed, and they are the merge candidates
    n = _corner_sharers(ni, nb, pv, state, dtop, x, x, cand, True)
    _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
                dstride, cand, np.int64(n), np.int64(-1))
    return 1


# inlined into q_update_batch, for the same reason as adjust
@njit(cache=True, inline="always")
def q_update(tree, s, a, r, s2, terminal, alpha, gamma, out):
    """One Q-learning experience (thesis 3.7 step 1, then ``adjust``) on float coordinates.

    ``out`` receives ``(delta, applied, Q(s, a) before, max_a' Q(s', a'))``.
    """
    ni, nb, pv, state, settings = tree.ni, tree.nb, tree.pv, tree.state, tree.settings
    counters, dtop, dlow = tree.counters, tree.dtop, tree.dlow
    dres = tree.dres
    d = dtop.shape[0]
    ns = s.shape[0]
    x = np.empty(d, dtype=np.int64)
    xf = np.empty(d)
    nxt = 0.0
    if not terminal:
        for i in range(ns):
            xf[i] = s2[i]
        for i in range(ns, d):
            xf[i] = dlow[i]
        if snap(xf, dlow, dres, dtop, x):
            counters[C_CLIPS] += 1
        nxt = max_over_actions(ni, nb, pv, state, settings, dtop, x)
    for i in range(ns):
        xf[i] = s[i]
    for i in range(ns, d):
        xf[i] = a[i - ns]
    if snap(xf, dlow, dres, dtop, x):
        counters[C_CLIPS] += 1
    q = value_at(ni, pv, state, x)
    delta = alpha * (r + gamma * nxt - q)
    out[0] = delta
    out[1] = adjust(tree, x, delta)
    out[2] = q
    out[3] = nxt


@njit(cache=True)
def q_update_batch(tree, S, A, R, S2, T, alpha, gamma, out):
    """``q_update`` over rows of experiences; ``out`` is ``(n, 5)``: ``q_update``'s four
    values, then the prototypes held after the row."""
    state = tree.state
    for k in range(S.shape[0]):
        q_update(tree, S[k], A[k], R[k], S2[k], T[k], alpha, gamma, out[k])
        out[k, 4] = state[ST_NPROTO]
