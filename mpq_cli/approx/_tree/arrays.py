"""The arrays of one tree: their bundle (``TreeArrays``), their sizes, their allocation with
the first leaf, the bundle handed to compiled callers of the greedy search
(``GreedySearch``), and ``bind``, which fetches a kernel's machine code for their types."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, cast

import numba
import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    ALIVE,
    C_CLIPS,
    COUNTERS_SIZE,
    FP_QHI,
    FP_QLO,
    FP_SIZE,
    LO,
    PARENT,
    SET_CATEGORICAL,
    SET_NSTATE,
    SETTINGS_SIZE,
    SF_SIZE,
    SL_LO,
    ST_NFREE_TOP,
    ST_NLEAVES,
    ST_PFREE_TOP,
    ST_ROOT,
    STATE_SIZE,
)
from mpq_cli.approx._tree.lookups import leaf_bound
from mpq_cli.approx._tree.rupture import _set_corners
from mpq_cli.approx._tree.storage import _n_alloc, _p_alloc
from mpq_cli.approx._tree.thresholds import update_thresholds
from mpq_cli.approx.tree_config import KERNEL, MovingConfig, kernel_value

announce_compiles()  # one line on stderr if numba compiles this module's kernels


class TreeArrays(NamedTuple):
    """Every array of one tree, passed to the entry points as one argument.

    The bundle stops at the entry points: numba passes a named tuple as a struct but updates
    the reference count of every array in it at each call, and passing it on to the rupture
    and merge steps made ``learn_batch`` about 15% slower in ``benchmarks/bench_moving.py``'s
    seller run. For the same reason ``_try_leaf`` and ``_try_merge``, called once per merge
    attempt and probed face, are inlined into ``_merge_pass``, and ``adjust`` and ``q_update``
    into their callers in compiled code."""

    # written by (see the package docstring):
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
    sl: np.ndarray  # statistics slots: leaf, clock, bins (SL_*): stats.py's kernels
    sm: np.ndarray  # statistics bins: (slots, d, bins, 2) count and sum of errors: stats.py
    sf: np.ndarray  # statistics totals (SF_*): stats.py


class GreedySearch(NamedTuple):
    """What compiled code needs to run a tree's greedy search itself (the pendulum's
    evaluation episode), without the tree: its arrays and its index buffer.

    ``max_args`` are ``max_over_actions``' arguments (the index buffer's first ``n_state``
    entries are read, the rest written with the winning action); states are snapped with
    ``snap`` and the arrays' ``dlow dres dtop``, as ``PrototypeTree`` snaps them; the caller
    counts the states it had to clip with :meth:`count_clips`."""

    arrays: TreeArrays
    x: np.ndarray  # the tree's own grid-index buffer (int64, the domain's d entries)

    @property
    def n_state(self) -> int:
        """The state dimensions (the first ones); the others are the action grid's."""
        return int(self.arrays.settings[SET_NSTATE])

    @property
    def action_shape(self) -> tuple[int, ...]:
        """The action grid's points per action dimension."""
        return tuple(int(k) + 1 for k in self.arrays.dtop[self.n_state:])

    @property
    def max_args(self) -> tuple[np.ndarray, ...]:
        """``(ni, nb, pv, state, settings, dtop, x)``: ``max_over_actions``' arguments."""
        t = self.arrays
        return t.ni, t.nb, t.pv, t.state, t.settings, t.dtop, self.x

    def count_clips(self, n: int) -> None:
        """Count ``n`` more snapped points that had to be clipped to the grid (the tree's
        ``stats["clipped_points"]``)."""
        self.arrays.counters[C_CLIPS] += int(n)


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


def stat_slots(config: MovingConfig) -> int:
    """The leaves that can keep statistics at once: ``config.stat_leaves`` where its rules read
    statistics (rupture="placed", trigger="statistics"), else none."""
    uses = config.rupture == "placed" or config.trigger == "statistics"
    return int(config.stat_leaves) if uses else 0


def tree_bytes(capacity: int, n_points: Sequence[int], stat_leaves: int = 0,
               stat_bins: int = 0) -> int:
    """The bytes :func:`allocate` takes for a tree of ``capacity`` prototypes on the grid, with
    statistics for ``stat_leaves`` leaves of ``stat_bins`` bins per dimension."""
    d = len(n_points)
    slots = prototype_slots(capacity, n_points)
    n_nodes, h = _sizes(slots, d)
    stats = stat_leaves * (2 + 3 * d + SF_SIZE + 2 * d * stat_bins)
    return 8 * (n_nodes * (LO + 2 * d + 2**d + 2) + slots * (d + 4) + 2 * h + stats)


def allocate(config: MovingConfig, n_points: Sequence[int], lows: np.ndarray,
             resolutions: np.ndarray, n_state: int, categorical: int) -> TreeArrays:
    """The arrays of a tree with ``config``'s settings, holding at most ``config.capacity``
    prototypes on a grid of ``n_points[i]`` points in dimension i (from ``lows[i]``,
    ``resolutions[i]`` apart), sized here once and for all (for :func:`prototype_slots`: a
    capacity beyond the grid's points holds the same trees), and its one leaf: the whole
    domain, Q = ``config.initial_value``. ``categorical`` has bit i set when dimension i is
    categorical. Every setting the kernels read goes where :data:`KERNEL` puts it."""
    d = len(n_points)
    n = np.array(n_points, dtype=np.int64)
    dstride = np.ones(d, dtype=np.int64)  # linear grid key = x . dstride
    for i in range(d - 2, -1, -1):
        dstride[i] = dstride[i + 1] * n[i + 1]
    capacity = int(config.capacity)
    slots = prototype_slots(capacity, n_points)
    n_stats = stat_slots(config)
    n_nodes, h = _sizes(slots, d)
    ni = np.full((n_nodes, LO + 2 * d + 2**d), -1, dtype=np.int64)
    ni[:, ALIVE] = 0
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[ST_PFREE_TOP] = slots
    state[ST_NFREE_TOP] = n_nodes
    settings = np.zeros(SETTINGS_SIZE, dtype=np.int64)
    settings[SET_NSTATE] = n_state
    settings[SET_CATEGORICAL] = categorical
    fp = np.zeros(FP_SIZE, dtype=np.float64)
    for name in KERNEL.ints:
        settings[KERNEL.slot(name)] = kernel_value(config, name)
    for name in KERNEL.floats:
        fp[KERNEL.slot(name)] = kernel_value(config, name)
    initial_value = float(config.initial_value)
    fp[FP_QLO] = fp[FP_QHI] = initial_value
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
        sl=np.full((n_stats, SL_LO + 3 * d), -1, dtype=np.int64),
        sm=np.zeros((n_stats, d, int(config.stat_bins), 2), dtype=np.float64),
        sf=np.zeros((n_stats, SF_SIZE), dtype=np.float64),
    )
    _init_root(tree, initial_value)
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
