"""The point map (linear grid key -> prototype id, open addressing) and the allocators of
prototypes and node slots: the only writers of ``hk hv``, ``pp prc pfree`` (with
``rupture._set_corners``) and ``nfree``."""

from __future__ import annotations

from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    ALIVE,
    C_MAX_PROTO,
    DIM,
    EVIDENCE,
    LEFT,
    RIGHT,
    SPLIT,
    ST_HLIVE,
    ST_HTOMB,
    ST_NFREE_TOP,
    ST_NODE_HW,
    ST_NPROTO,
    ST_PFREE_TOP,
    STATS,
)

announce_compiles()  # one line on stderr if numba compiles this module's kernels


_EMPTY = -1
_DELETED = -2
_HASH_MUL = -7046029254386353131  # 0x9E3779B97F4A7C15 as a signed 64-bit integer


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
    ni[nid, STATS] = -1
    ni[nid, ALIVE] = 1
    if nid + 1 > state[ST_NODE_HW]:
        state[ST_NODE_HW] = nid + 1
    return nid


@njit(cache=True)
def _n_free(ni, nfree, state, nid):
    ni[nid, ALIVE] = 0
    ni[nid, STATS] = -1
    ni[nid, DIM] = -1
    ni[nid, LEFT] = -1
    ni[nid, RIGHT] = -1
    nfree[state[ST_NFREE_TOP]] = nid
    state[ST_NFREE_TOP] += 1
