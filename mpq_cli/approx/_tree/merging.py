"""Merging face-sharing leaves (thesis 3.7): sibling merges, the guillotine
rebuild of non-siblings (D4), the round-robin cursor and the cheapest pair."""

from __future__ import annotations

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    ALIVE,
    C_ATTEMPTS,
    C_MERGES,
    C_NONSIBLING_MERGES,
    C_REBUILD_FAILS,
    C_SIBLING_MERGES,
    CRITERION_VALUE,
    DIM,
    EVIDENCE,
    FP_MARGIN,
    FP_MTH,
    LEFT,
    LO,
    PARENT,
    RIGHT,
    SET_BUDGET,
    SET_CRITERION,
    SET_ROOM_CRITERION,
    SPLIT,
    ST_CURSOR_DIR,
    ST_CURSOR_NODE,
    ST_LEFT,
    ST_NLEAVES,
    ST_NODE_HW,
    ST_NPROTO,
    STATS,
)
from mpq_cli.approx._tree.lookups import _refresh_up, leaf_bound, max_over_actions
from mpq_cli.approx._tree.storage import _n_alloc, _n_free, _p_decref
from mpq_cli.approx._tree.thresholds import update_thresholds

announce_compiles()  # one line on stderr if numba compiles this module's kernels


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


@njit(cache=True, inline="always")
def _reaches_max(change, gap, margin):
    """Whether a ``change`` of Q at a point ``gap`` below its state's max over actions (as
    ``_state_gap`` gives it) moves that max: it rises to within ``margin`` of it or past it,
    or it falls at a point within ``margin`` of it (the policy criterion's test, and
    ``guard_states``' with no margin)."""
    return change > gap - margin or (change < 0.0 and gap <= margin)


@njit(cache=True)
def _merge_cost(ni, nb, pp, pv, state, settings, fp, dtop, a, b, j, criterion):
    """What merging A (lower in j) and B costs under ``criterion`` (``CRITERION_*``): with the
    value criterion the largest change of Q at a lost corner (``_merge_deviation``); with the
    policy criterion the largest change at a lost corner whose change reaches the max over
    actions at that corner's state (raised above it, or lowered from it), since Q-learning
    reads Q only through that max (backups and the greedy policy). A change that lifts a
    corner above its state's max costs all of it, not only the part above: the greedy
    action would move there, and what it is worth is the value before the merge.

    The policy path keeps its own loop: one loop with the policy branch inside made the
    default (value) path about 13% slower in ``benchmarks/bench_moving.py``."""
    d = dtop.shape[0]
    if criterion == CRITERION_VALUE:
        return _merge_deviation(ni, pv, d, a, b, j)
    co = LO + 2 * d
    lo = ni[a, LO + j]
    t = (ni[a, LO + d + j] - lo) / (ni[b, LO + d + j] - lo)
    worst = 0.0
    bit = 1 << j
    for c in range(1 << d):
        if c & bit:
            continue
        pid = ni[a, co + c + bit]
        v = pv[pid]
        change = (1.0 - t) * pv[ni[a, co + c]] + t * pv[ni[b, co + c + bit]] - v
        if abs(change) > worst:
            gap = _state_gap(ni, nb, pv, state, settings, dtop, pp[pid], v)
            if _reaches_max(change, gap, fp[FP_MARGIN]):
                worst = abs(change)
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
def stable_argsort(keys, order, tmp):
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
        stable_argsort(keys, order, tmp)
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
        cost = _merge_cost(ni, nb, pp, pv, state, settings, fp, dtop, a, b, j,
                           settings[SET_CRITERION])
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
    ni[merged, STATS] = -1  # and its statistics: a slot it had described a smaller box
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
def _cheapest_pair(ni, nb, pp, pv, state, settings, fp, dtop, skip, n_skip, out):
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
            dev = _merge_cost(ni, nb, pp, pv, state, settings, fp, dtop, node, other, j,
                              settings[SET_ROOM_CRITERION])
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
