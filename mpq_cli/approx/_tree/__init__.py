"""The compiled hot path of the Moving Prototypes tree (thesis ch. 3; README "The approximator",
docs/decisions.md D1-D13), a private package: ``prototype_tree.py``, ``moving.py``,
``batch_tree.py`` and the pendulum's compiled episode use what ``__all__`` names.

Everything works on integer grid coordinates and on preallocated arrays, in the
style of scikit-learn's ``_tree``. Each array has one owner, the only code that writes it:

``ni`` (int64, one row per node slot)
    ``LEFT RIGHT PARENT DIM SPLIT ALIVE EVIDENCE STATS`` then ``d`` columns of the box's
    low corner, ``d`` of its high corner and ``2**d`` prototype ids of its corners
    (leaves only). ``LEFT = RIGHT = DIM = -1`` for a leaf. A leaf's ``EVIDENCE``
    counts the updates above b_th it has received since it was made or merged
    (``SET_EVIDENCE``); its ``STATS`` is its slot in the statistics pool, or -1.
    Boxes are half-open ``[lo, hi)`` in every dimension, closed at
    the domain's upper bound. Corner ``c`` takes ``hi`` in dimension ``i`` when bit
    ``i`` of ``c`` is set.
    *Written by* the structural steps: ``_n_alloc`` / ``_n_free`` (a slot's life),
    ``_init_root``, ``_rupture``, ``_merge_siblings`` and ``_commit_rebuild`` (links,
    splits, boxes), ``_set_corners`` (a new leaf's corner ids); the ``EVIDENCE`` column by
    ``adjust`` (counts) and ``_merge`` (resets); the ``STATS`` column by ``stats``'
    ``_stat_take`` (a slot given or taken back), and reset to -1 by ``_n_alloc``,
    ``_n_free``, ``_rupture`` and ``_merge`` (the box it described is gone).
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
    corner of (docs/decisions.md D52). The ``FALLBACK_COUNTS`` and ``FALLBACK_AVERAGE``
    rules divide by it.
    *Written by* ``_p_alloc`` (0), ``_observe`` (an update at the prototype's point:
    ``adjust`` and ``_set_value`` at a corner, ``_rupture`` at the rupture point) and
    ``_count_steps``.
``sl, sm, sf``
    the statistics pool (docs/decisions.md D69): for each of ``stat_leaves`` slots, the
    leaf holding it and when it was last updated, its bins' first position, width and
    count per dimension (``sl``, ``SL_*``), the count and the sum of the errors in each bin
    (``sm``) and the slot's sample count, error sum and sum of squares (``sf``, ``SF_*``).
    Empty unless a rule reads them (``rupture="placed"``, ``trigger="statistics"``).
    *Written by* ``stats``' kernels only.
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

The modules, one concern each, each importing only those above it (the private helpers,
named with a leading underscore, are shared inside the package and nowhere else):

``layout``
    the node row's columns, the ``ST_*``, ``SET_*``, ``C_*`` and ``FP_*`` slots and the
    settings' codes: plain integers, which numba compiles in as constants;
``storage``
    the point map and the prototype and node allocators;
``lookups``
    snapping, the owning leaf, interpolation, the bounds and the exact max over actions;
``thresholds``
    the thresholds in force;
``stats``
    the statistics pool: a leaf's slot, its samples, and the cut they place;
``merging``
    sibling merges, the guillotine rebuild, the merge cursor and the cheapest pair (which
    ``update``'s global make-room merges);
``rupture``
    the full cross, and the update rules that move a leaf's corners;
``update``
    one update (``adjust``) and the Q-learning experience (``q_update``, ``q_update_batch``);
``arrays``
    ``TreeArrays``, sizing and ``allocate`` (which makes the first leaf), ``GreedySearch``,
    ``bind``.

Every kernel is a module-level ``@njit(cache=True)`` function that the kernels of other
modules import by name, so each is cached on disk by its own module. Numba checks only the
caller's own source file against its cache, so before any module here defines a kernel,
``_fresh`` (imported first) has :func:`mpq_cli._kernel_cache.refresh` make numba compile
the whole family again when any of its sources changed: these modules and the pendulum's
compiled episode, which calls the search.
"""

from __future__ import annotations

from mpq_cli.approx._tree import _fresh  # noqa: F401 - first: before any kernel is defined
from mpq_cli.approx._tree.arrays import (
    GreedySearch,
    TreeArrays,
    allocate,
    bind,
    prototype_slots,
    stat_slots,
    tree_bytes,
)
from mpq_cli.approx._tree.layout import (
    ALIVE,
    C_CLIPS,
    CRITERION_POLICY,
    CRITERION_VALUE,
    DIM,
    EVIDENCE,
    FALLBACK_CONVEX,
    FALLBACK_COUNTS,
    FALLBACK_SPREAD,
    FP_BTH,
    FP_MTH,
    LEFT,
    LO,
    PARENT,
    RIGHT,
    ROOM_GLOBAL,
    ROOM_LOCAL,
    RUPTURE_BISECT,
    RUPTURE_HALVE,
    RUPTURE_PLACED,
    RUPTURE_POINT,
    SCALE_ABSOLUTE,
    SCALE_RANGE,
    SCHEDULE_CONSTANT,
    SCHEDULE_RISING,
    SET_CATEGORICAL,
    SF_N,
    SL_LEAF,
    SL_LO,
    SMALL_ADJUST,
    SMALL_SKIP,
    SPLIT,
    ST_HLIVE,
    ST_NLEAVES,
    ST_NPROTO,
    ST_PFREE_TOP,
    ST_ROOT,
    STAT_NAMES,
    STATS,
)
from mpq_cli.approx._tree.lookups import (
    leaf_bound,
    max_over_actions,
    snap,
    value_at,
    values_of,
)
from mpq_cli.approx._tree.merging import merge_pass, stable_argsort
from mpq_cli.approx._tree.storage import h_find
from mpq_cli.approx._tree.thresholds import update_thresholds
from mpq_cli.approx._tree.update import adjust, q_update, q_update_batch

# What the modules outside the package use; nothing outside imports anything else from it.
__all__ = [
    # node row columns, read by PrototypeTree's snapshot and check()
    "LEFT", "RIGHT", "PARENT", "DIM", "SPLIT", "ALIVE", "EVIDENCE", "STATS", "LO",
    # the statistics pool's slots and the domain's categorical bits, read by check()
    "SL_LEAF", "SL_LO", "SF_N", "SET_CATEGORICAL",
    # the state, counter and float slots PrototypeTree reads (and C_CLIPS, which it counts)
    "ST_ROOT", "ST_NPROTO", "ST_NLEAVES", "ST_PFREE_TOP", "ST_HLIVE", "C_CLIPS", "STAT_NAMES",
    "FP_BTH", "FP_MTH",
    # the settings' codes
    "SCHEDULE_CONSTANT", "SCHEDULE_RISING", "SCALE_ABSOLUTE", "SCALE_RANGE", "ROOM_LOCAL",
    "ROOM_GLOBAL", "FALLBACK_SPREAD", "FALLBACK_CONVEX", "FALLBACK_COUNTS", "SMALL_SKIP",
    "SMALL_ADJUST",
    "CRITERION_VALUE", "CRITERION_POLICY", "RUPTURE_POINT", "RUPTURE_HALVE", "RUPTURE_BISECT",
    "RUPTURE_PLACED",
    # the arrays: their bundle, sizes (PrototypeTree and batch_tree's hybrid check memory
    # with them), allocation, binding, and the greedy search for compiled callers
    "TreeArrays", "prototype_slots", "stat_slots", "tree_bytes", "allocate", "bind",
    "GreedySearch",
    # look-ups (snap and max_over_actions: also the pendulum's compiled evaluation episode's)
    "snap", "h_find", "leaf_bound", "value_at", "values_of", "max_over_actions",
    # updates
    "update_thresholds", "adjust", "merge_pass", "q_update", "q_update_batch",
    # the merge sort the rebuild orders boxes with, tested on its own against numpy's
    "stable_argsort",
]
