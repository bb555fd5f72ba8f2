"""Per-leaf statistics (docs/decisions.md D69): for a bounded pool of leaves, the count and
the sum of the errors of the updates each leaf received, binned along every ordered
dimension at its candidate cut positions, so that a cut can go where it removes the most
squared error (CART's gain on the errors) and come when the evidence for it is reliable
(a Hoeffding bound, as in Domingos and Hulten's VFDT and Ikonomovska et al.'s FIMT-DD).

A leaf holds a slot of the pool while ``ni[leaf, STATS]`` names it and the slot's
``SL_LEAF`` names the leaf; a rupture or a merge sets the leaf's ``STATS`` to -1, which frees
the slot (its old statistics describe a box that no longer exists). The only writers of
``sl sm sf`` are the kernels here; of the ``STATS`` column, these and the structural steps
(which only reset it).

Binning along dimension i of a leaf ``[lo, hi]``: ``w = ceil((hi - lo) / bins)`` grid steps
per bin, so every grid position is its own bin where the leaf is at most ``bins`` steps
wide; a candidate cut lies at each inner bin edge ``lo + k w``. Categorical dimensions get
one bin (no candidate: they are cut at the update's point, as before).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    ALIVE,
    C_STAT_EVICTIONS,
    DIM,
    FP_BTH,
    FP_DELTA,
    FP_PLACED,
    FP_TAU,
    LO,
    SET_CATEGORICAL,
    SET_GRACE,
    SF_CHECK,
    SF_N,
    SF_SQ,
    SF_SUM,
    SL_LAST,
    SL_LEAF,
    SL_LO,
    ST_CLOCK,
    STATS,
)

announce_compiles()  # one line on stderr if numba compiles this module's kernels


@njit(cache=True, inline="always")
def _stat_slot(ni, sl, leaf):
    """The leaf's statistics slot, or -1."""
    s = ni[leaf, STATS]
    if s >= 0 and sl[s, SL_LEAF] == leaf:
        return s
    return -1


@njit(cache=True)
def _stat_live(ni, sl, s):
    owner = sl[s, SL_LEAF]
    return owner >= 0 and ni[owner, ALIVE] == 1 and ni[owner, DIM] < 0 and \
        ni[owner, STATS] == s


@njit(cache=True)
def _stat_take(ni, sl, sm, sf, state, settings, counters, dtop, leaf):
    """Give ``leaf`` a slot (a free one, else the least recently updated leaf's) with empty
    bins over its box. Returns ``(slot, slots in use)``; the slot is -1 when the pool has
    none."""
    n_slots = sl.shape[0]
    if n_slots == 0:
        return -1, 0
    d = dtop.shape[0]
    free = -1
    evict = -1
    oldest = np.iinfo(np.int64).max
    used = 0
    for s in range(n_slots):
        if _stat_live(ni, sl, s):
            used += 1
            if sl[s, SL_LAST] < oldest:
                oldest = sl[s, SL_LAST]
                evict = s
        elif free < 0:
            free = s
    if free >= 0:
        s = free
        used += 1
    else:
        s = evict
        ni[sl[s, SL_LEAF], STATS] = -1
        counters[C_STAT_EVICTIONS] += 1
    sl[s, SL_LEAF] = leaf
    sl[s, SL_LAST] = state[ST_CLOCK]
    bins = sm.shape[2]
    for i in range(d):
        lo = ni[leaf, LO + i]
        span = ni[leaf, LO + d + i] - lo
        w = (span + bins - 1) // bins
        if w < 1:
            w = 1
        nb = (span + w - 1) // w
        if (settings[SET_CATEGORICAL] >> i) & 1 or nb < 1:
            nb = 1
        sl[s, SL_LO + i] = lo
        sl[s, SL_LO + d + i] = w
        sl[s, SL_LO + 2 * d + i] = nb
        for k in range(bins):
            sm[s, i, k, 0] = 0.0
            sm[s, i, k, 1] = 0.0
    for k in range(sf.shape[1]):
        sf[s, k] = 0.0
    ni[leaf, STATS] = s
    return s, used


@njit(cache=True)
def _stat_add(sl, sm, sf, state, s, x, e):
    """One sample of error ``e`` at grid point ``x`` into slot ``s``."""
    d = x.shape[0]
    for i in range(d):
        nb = sl[s, SL_LO + 2 * d + i]
        k = (x[i] - sl[s, SL_LO + i]) // sl[s, SL_LO + d + i]
        if k < 0:
            k = 0
        elif k >= nb:
            k = nb - 1
        sm[s, i, k, 0] += 1.0
        sm[s, i, k, 1] += e
    sf[s, SF_N] += 1.0
    sf[s, SF_SUM] += e
    sf[s, SF_SQ] += e * e
    sl[s, SL_LAST] = state[ST_CLOCK]


@njit(cache=True)
def _stat_best(sl, sm, sf, s, d, cut):
    """The best cut by slot ``s``'s statistics: ``cut`` = (dimension, position), -1 if none.
    Returns ``(gain, second)``: the squared error the cut removes, and the most any cut in
    another dimension removes (0 if none)."""
    n = sf[s, SF_N]
    total = sf[s, SF_SUM]
    base = total * total / n if n > 0 else 0.0
    best = 0.0
    second = 0.0
    cut[0] = -1
    cut[1] = -1
    for i in range(d):
        nb = sl[s, SL_LO + 2 * d + i]
        if nb < 2:
            continue
        n_left = 0.0
        s_left = 0.0
        dim_best = 0.0
        dim_pos = -1
        for k in range(nb - 1):
            n_left += sm[s, i, k, 0]
            s_left += sm[s, i, k, 1]
            n_right = n - n_left
            if n_left < 1.0 or n_right < 1.0:
                continue
            s_right = total - s_left
            g = s_left * s_left / n_left + s_right * s_right / n_right - base
            if g > dim_best:
                dim_best = g
                dim_pos = sl[s, SL_LO + i] + (k + 1) * sl[s, SL_LO + d + i]
        if dim_pos < 0:
            continue
        if dim_best > best:
            second = best
            best = dim_best
            cut[0] = i
            cut[1] = dim_pos
        elif dim_best > second:
            second = dim_best
    return best, second


@njit(cache=True)
def _stat_cut(sl, sm, sf, settings, fp, s, d, cut, check):
    """Whether slot ``s``'s statistics place a cut (``cut`` = dimension, position): enough
    samples (``SET_GRACE``), and a best cut removing at least ``FP_PLACED`` of the squared
    error about the mean. With ``check`` (trigger="statistics"), only once per grace period
    of new samples, and only when the errors' variance is above b_th**2 and the cut's
    dimension is reliably better than the others (Hoeffding bound at ``FP_DELTA`` on the
    ratio of their gains, or a bound below ``FP_TAU``)."""
    n = sf[s, SF_N]
    grace = settings[SET_GRACE]
    if n < grace:
        return False
    if check:
        if n - sf[s, SF_CHECK] < grace:
            return False
        sf[s, SF_CHECK] = n
    sse = sf[s, SF_SQ] - sf[s, SF_SUM] * sf[s, SF_SUM] / n
    if not sse > 0.0:
        return False
    gain, second = _stat_best(sl, sm, sf, s, d, cut)
    if cut[0] < 0 or gain < fp[FP_PLACED] * sse:
        return False
    if not check:
        return True
    if not sse > n * fp[FP_BTH] * fp[FP_BTH]:
        return False
    eps = math.sqrt(math.log(1.0 / fp[FP_DELTA]) / (2.0 * n))
    return second / gain < 1.0 - eps or eps < fp[FP_TAU]
