"""Rupture (thesis 3.7): the full cross at a point, and the update rules that move a leaf's
corners when no rupture happens (spread, convex, counts)."""

from __future__ import annotations

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    C_RUPTURES,
    DIM,
    FALLBACK_AVERAGE,
    FALLBACK_CONVEX,
    FALLBACK_COUNTS,
    LEFT,
    LO,
    PARENT,
    RIGHT,
    SET_FALLBACK,
    SET_GUARD_MAX,
    SPLIT,
    ST_NLEAVES,
    STATS,
)
from mpq_cli.approx._tree.lookups import (
    _corner_sharers,
    _interp,
    _refresh_up,
    leaf_bound,
    max_over_actions,
)
from mpq_cli.approx._tree.storage import _n_alloc, _p_alloc, _p_decref, _point_key, h_find

announce_compiles()  # one line on stderr if numba compiles this module's kernels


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
    ni[leaf, STATS] = -1  # its statistics slot, if any, is free: the box is gone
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
def _caps(ni, nb, pv, state, settings, dtop, leaf, w, caps):
    """With ``SET_GUARD_MAX``, ``caps[c]`` is the max over actions at the state of corner c
    of ``leaf`` (for each corner with weight ``w[c] > 0``), before the update moves any: an
    update at another point may raise the corner up to it, never past it, so only a sample
    at a prototype's own point can make the prototype its state's greedy action (what the
    backups and the greedy policy read). Without it, ``caps`` is +inf."""
    d = dtop.shape[0]
    y = np.empty(d, dtype=np.int64)
    for c in range(1 << d):
        caps[c] = np.inf
        if settings[SET_GUARD_MAX] == 0 or not w[c] > 0.0:
            continue
        for i in range(d):
            y[i] = ni[leaf, LO + d + i] if (c >> i) & 1 else ni[leaf, LO + i]
        caps[c] = max_over_actions(ni, nb, pv, state, settings, dtop, y)


@njit(cache=True, inline="always")
def _capped(old, new, cap):
    """``new``, lowered to ``cap`` (but never below ``old``) when it would rise past it."""
    if new > cap:
        return old if old > cap else cap
    return new


@njit(cache=True)
def _count_steps(ni, nb, pv, pc, state, settings, dtop, leaf, x, target, average):
    """The visit-count rules: each corner c of the leaf adds its interpolation weight w_c at
    x to its visit weight and moves by ``w_c / pc_c``, so a prototype averages what it was
    asked to be instead of being overwritten by the last sample near it; a corner that has
    taken no update yet moves by its whole share. ``FALLBACK_COUNTS`` (``average`` False)
    moves it by that fraction of the error at x, so Q(x) moves towards the target and never
    past it (its change is sum(w_c**2 / pc_c) <= 1 of the error). ``FALLBACK_AVERAGE``
    (``average`` True) moves it that fraction of the way to the target itself, so a
    prototype is the weighted mean of the targets asked of the points around it (Gordon
    1995's averager, with visit-count steps). ``_caps`` may hold a corner back."""
    d = x.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    w = np.empty(1 << d)
    _corner_weights(ni, leaf, x, w)
    caps = np.empty(1 << d)
    _caps(ni, nb, pv, state, settings, dtop, leaf, w, caps)
    err = target - _interp(ni, pv, d, leaf, x)
    for c in range(1 << d):
        if w[c] > 0.0:
            pid = ni[leaf, co + c]
            pc[pid] += w[c]
            step = target - pv[pid] if average else err
            pv[pid] = _capped(pv[pid], pv[pid] + w[c] / pc[pid] * step, caps[c])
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
    fallback rule (``_spread`` exactly, ``_convex`` and ``_count_steps`` part of the
    way)."""
    d = x.shape[0]
    corner = _corner_of(ni, leaf, x)
    if corner >= 0:
        _observe(pv, pc, ni[leaf, LO + 2 * d + corner], target)
        _corner_sharers(ni, nb, pv, state, dtop, x, x, np.empty(0, dtype=np.int64), True)
    elif settings[SET_FALLBACK] == FALLBACK_COUNTS or settings[SET_FALLBACK] == FALLBACK_AVERAGE:
        _count_steps(ni, nb, pv, pc, state, settings, dtop, leaf, x, target,
                     settings[SET_FALLBACK] == FALLBACK_AVERAGE)
    elif settings[SET_FALLBACK] == FALLBACK_CONVEX:
        _convex(ni, nb, pv, state, dtop, leaf, x, target)
    else:
        _spread(ni, nb, pv, state, dtop, leaf, x, target - _interp(ni, pv, d, leaf, x))
