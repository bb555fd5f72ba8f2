"""One update (thesis 3.7, steps 2-6): ``adjust`` at a grid point, and the Q-learning
experience on float coordinates (``q_update``, ``q_update_batch``)."""

from __future__ import annotations

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    C_APPLIED,
    C_ATTEMPTS,
    C_CLIPS,
    C_CORNER_UPDATES,
    C_EVIDENCE_WAITS,
    C_FALLBACKS,
    C_GUARD_CUTS,
    C_PLACED,
    C_ROOM_MERGES,
    C_SKIPPED,
    C_SMALL_ADJUSTS,
    C_STAT_MAX,
    CRITERION_POLICY,
    EVIDENCE,
    FALLBACK_AVERAGE,
    FALLBACK_COUNTS,
    FP_BTH,
    FP_MARGIN,
    FP_QHI,
    FP_QLO,
    LO,
    ROOM_GLOBAL,
    RUPTURE_HALVE,
    RUPTURE_PLACED,
    RUPTURE_POINT,
    SCALE_RANGE,
    SET_BUDGET,
    SET_CATEGORICAL,
    SET_EVIDENCE,
    SET_FALLBACK,
    SET_GAIN_CRITERION,
    SET_GUARD_STATES,
    SET_NSTATE,
    SET_ROOM,
    SET_RUPTURE,
    SET_SCALE,
    SET_SMALL,
    SET_TRIGGER,
    SF_SIZE,
    SMALL_ADJUST,
    SMALL_SKIP,
    ST_CLOCK,
    ST_LEFT,
    ST_NLEAVES,
    ST_NPROTO,
    ST_ROOT,
    ST_STAT_USED,
    TRIGGER_ERRORS,
    TRIGGER_STATISTICS,
)
from mpq_cli.approx._tree.lookups import (
    _corner_sharers,
    _find_leaf,
    _interp,
    max_over_actions,
    snap,
    value_at,
)
from mpq_cli.approx._tree.merging import (
    _cheapest_pair,
    _merge,
    _merge_pass,
    _reaches_max,
    _state_gap,
)
from mpq_cli.approx._tree.rupture import (
    _convex,
    _corner_of,
    _count_missing,
    _cross_points,
    _observe,
    _rupture,
    _set_value,
)
from mpq_cli.approx._tree.stats import _stat_add, _stat_cut, _stat_slot, _stat_take
from mpq_cli.approx._tree.thresholds import update_thresholds

announce_compiles()  # one line on stderr if numba compiles this module's kernels


@njit(cache=True)
def _rupture_point(ni, sl, sm, sf, settings, fp, dtop, leaf, x, y):
    """Where the leaf owning x ruptures: at x itself (thesis 3.7), or with ``RUPTURE_HALVE``
    at the leaf's middle in every ordered dimension where x is strictly inside (coarse
    first, as in Munos and Moore's variable-resolution grids), so x lands in a child half
    the size. ``RUPTURE_BISECT`` cuts one of those ordered dimensions only, the one where
    the leaf is widest as a fraction of the domain (the lowest index on ties), so a cut
    adds ``2**(d-1)`` prototypes instead of up to ``3**d - 2**d``. ``RUPTURE_PLACED`` cuts
    one ordered dimension where the leaf's statistics place the cut (``_stat_cut``), and
    as ``RUPTURE_BISECT`` when they place none. Either way a categorical dimension
    (``SET_CATEGORICAL``) where x is inside is cut at x: between two codes there is nothing
    to interpolate. Returns True when the statistics placed the cut."""
    d = x.shape[0]
    for i in range(d):
        y[i] = x[i]
    if settings[SET_RUPTURE] == RUPTURE_POINT:
        return False
    if settings[SET_RUPTURE] == RUPTURE_PLACED:
        s = _stat_slot(ni, sl, leaf)
        cut = np.empty(2, dtype=np.int64)
        if s >= 0 and _stat_cut(sl, sm, sf, settings, fp, s, d, cut, False):
            for i in range(d):
                if not ((settings[SET_CATEGORICAL] >> i) & 1
                        and ni[leaf, LO + i] < x[i] < ni[leaf, LO + d + i]):
                    y[i] = ni[leaf, LO + i]  # on the leaf's face: not cut there
            y[cut[0]] = cut[1]
            return True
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
    if settings[SET_RUPTURE] != RUPTURE_HALVE:
        for i in range(d):
            if i != best and not (settings[SET_CATEGORICAL] >> i) & 1:
                y[i] = ni[leaf, LO + i]  # on the leaf's face: that dimension is not cut
    return False


@njit(cache=True)
def _guard_cuts(ni, nb, pv, state, settings, dtop, leaf, x, delta, out):
    """The cuts ``SET_GUARD_STATES`` asks for before Q(x) moves by ``delta`` in a point
    rupture of ``leaf``: ``out[k]`` = (state dimension, position next to x's); returns k.

    After the cross at x, Q at a point p of the leaf moves by delta times x's weight at p. On
    the line through x along state dimension i that weight is largest, and at p's state only
    the points at x's actions move, so they are where another state's max over actions can
    change. A side of x needs its cut when, at some state of the leaf on that side, the moved
    value would pass that state's max (delta > 0) or the point is that max (delta < 0):
    ``_reaches_max``, the policy criterion's test, with no margin."""
    d = x.shape[0]
    n = 0
    if delta == 0.0:
        return n
    p = np.empty(d, dtype=np.int64)
    for i in range(settings[SET_NSTATE]):
        lo = ni[leaf, LO + i]
        hi = ni[leaf, LO + d + i]
        if (settings[SET_CATEGORICAL] >> i) & 1 or not lo < x[i] < hi:
            continue
        for side in (-1, 1):
            far = lo if side < 0 else hi
            for k in range(1, abs(far - x[i])):
                for m in range(d):
                    p[m] = x[m]
                p[i] = x[i] + side * k
                before = _interp(ni, pv, d, leaf, p)
                gap = _state_gap(ni, nb, pv, state, settings, dtop, p, before)
                if _reaches_max(delta * (p[i] - far) / (x[i] - far), gap, 0.0):
                    out[n, 0] = i
                    out[n, 1] = x[i] + side
                    n += 1
                    break
    return n


@njit(cache=True)
def _make_room(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
               dstride, sl, sm, sf, x, need, extra, gain):
    """Global make-room: merge the cheapest pairs anywhere in the tree while each costs less
    than ``gain`` and the rupture at x (with ``extra`` prototypes besides its cross) does not
    fit, within the update's merge attempts."""
    d = x.shape[0]
    capacity = prc.shape[0]
    skip = np.empty(state[ST_LEFT] + 1, dtype=np.int64)
    n_skip = np.int64(0)  # not 0: typing would compile _cheapest_pair for Literal[int](0) too
    pair = np.empty(3, dtype=np.int64)
    y = np.empty(d, dtype=np.int64)
    while state[ST_NPROTO] + need + extra > capacity and state[ST_LEFT] > 0:
        cost = _cheapest_pair(ni, nb, pp, pv, state, settings, fp, dtop, skip, n_skip, pair)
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
        _rupture_point(ni, sl, sm, sf, settings, fp, dtop, leaf, x, y)
        need = _count_missing(hk, hv, dstride, _cross_points(ni, leaf, y, d))


@njit(cache=True)
def _count_statistics(state, settings, counters, sm):
    """The numbers the statistics hold now, into ``C_STAT_MAX`` if it is the most so far:
    each slot in use (as counted when one was last taken: an upper bound), each live
    prototype's visit weight where the value rule reads it, and each leaf's count of large
    errors where a leaf waits for more than one."""
    d = sm.shape[1]
    n = state[ST_STAT_USED] * (2 * d * sm.shape[2] + SF_SIZE)
    if settings[SET_FALLBACK] == FALLBACK_COUNTS or settings[SET_FALLBACK] == FALLBACK_AVERAGE:
        n += state[ST_NPROTO]
    if settings[SET_EVIDENCE] > 1 and settings[SET_TRIGGER] == TRIGGER_ERRORS:
        n += state[ST_NLEAVES]
    if n > counters[C_STAT_MAX]:
        counters[C_STAT_MAX] = n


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
    sl, sm, sf = tree.sl, tree.sm, tree.sf
    d = x.shape[0]
    # the arrays' prototypes: N, or the grid's points where fewer (then no rupture needs room)
    capacity = prc.shape[0]
    hi0 = LO + d
    co = LO + 2 * d
    leaf = _find_leaf(ni, state[ST_ROOT], x)
    target = np.nan  # Q_before(x) + delta, computed only where it is needed
    if settings[SET_SCALE] == SCALE_RANGE or settings[SET_GAIN_CRITERION] == CRITERION_POLICY:
        target = _interp(ni, pv, d, leaf, x) + delta
        if target < fp[FP_QLO]:
            fp[FP_QLO] = target
        if target > fp[FP_QHI]:
            fp[FP_QHI] = target
    update_thresholds(fp, state, settings)
    gain = abs(delta)
    if settings[SET_GAIN_CRITERION] == CRITERION_POLICY:
        # a change counts only where it can reach the max over actions at x's state (x is
        # within |delta| of it, before or after): elsewhere no backup and no greedy choice
        # reads it
        if not _state_gap(ni, nb, pv, state, settings, dtop, x, max(target, target - delta)) \
                < gain + fp[FP_MARGIN]:
            gain = 0.0
    small = not gain > fp[FP_BTH]
    wait = False  # a large update the leaf does not rupture for yet
    if sl.shape[0] > 0:
        # the leaf's statistics: a slot once it has a large error, then every update's error
        state[ST_CLOCK] += 1
        slot = _stat_slot(ni, sl, leaf)
        if slot < 0 and not small:
            slot, used = _stat_take(ni, sl, sm, sf, state, settings, counters, dtop, leaf)
            state[ST_STAT_USED] = used
        if slot >= 0:
            _stat_add(sl, sm, sf, state, slot, x, delta)
        if settings[SET_TRIGGER] == TRIGGER_STATISTICS and not small:
            # the leaf ruptures when its statistics say so, not on one update's size
            cut = np.empty(2, dtype=np.int64)
            wait = not (slot >= 0 and _stat_cut(sl, sm, sf, settings, fp, slot, d, cut, True))
    if not small and settings[SET_TRIGGER] == TRIGGER_ERRORS and settings[SET_EVIDENCE] > 1:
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
        if wait and settings[SET_TRIGGER] == TRIGGER_ERRORS:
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
        _count_statistics(state, settings, counters, sm)
        return 1
    else:
        y = np.empty(d, dtype=np.int64)
        placed = _rupture_point(ni, sl, sm, sf, settings, fp, dtop, leaf, x, y)
        pts = _cross_points(ni, leaf, y, d)
        need = _count_missing(hk, hv, dstride, pts)
        guard = settings[SET_GUARD_STATES] != 0 and settings[SET_RUPTURE] == RUPTURE_POINT
        cuts = np.empty((2 * d, 2), dtype=np.int64)
        n_cuts = 0
        if guard:
            n_cuts = _guard_cuts(ni, nb, pv, state, settings, dtop, leaf, x, delta, cuts)
        extra = n_cuts << (d - 1)  # a cut's new prototypes: the corners of its face
        if state[ST_NPROTO] + need + extra > capacity:
            # free prototypes first, then look again: the owning leaf may have merged, and
            # Q(x) with it, so the update keeps its target Q_before(x) + delta
            if np.isnan(target):
                target = _interp(ni, pv, d, leaf, x) + delta
            if settings[SET_ROOM] == ROOM_GLOBAL:
                _make_room(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters,
                           fp, dtop, dstride, sl, sm, sf, x, need, extra, gain)
            else:
                cand[0] = leaf
                _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters,
                            fp, dtop, dstride, cand, np.int64(1),
                            np.int64(capacity - need - extra))
            leaf = _find_leaf(ni, state[ST_ROOT], x)
            delta = target - _interp(ni, pv, d, leaf, x)
            placed = _rupture_point(ni, sl, sm, sf, settings, fp, dtop, leaf, x, y)
            pts = _cross_points(ni, leaf, y, d)
            need = _count_missing(hk, hv, dstride, pts)
            if guard:
                n_cuts = _guard_cuts(ni, nb, pv, state, settings, dtop, leaf, x, delta, cuts)
        if n_cuts > 0 and np.isnan(target):
            target = _interp(ni, pv, d, leaf, x) + delta
        for k in range(n_cuts):
            # structure only, each where it still fits beside x's cross; an earlier cut
            # shrank the leaf on another side, so the position is still inside it (checked:
            # a cross with no inner dimension would leave the leaf without corners)
            i = cuts[k, 0]
            if not ni[leaf, LO + i] < cuts[k, 1] < ni[leaf, hi0 + i]:
                continue
            for m in range(d):
                y[m] = ni[leaf, LO + m]  # on the leaf's face: not cut there
            y[i] = cuts[k, 1]
            cut_pts = _cross_points(ni, leaf, y, d)
            if state[ST_NPROTO] + _count_missing(hk, hv, dstride, cut_pts) + need > capacity:
                continue
            _rupture(ni, nb, pp, pv, pc, prc, pfree, nfree, hk, hv, state, counters, dstride,
                     leaf, y, 0.0, cut_pts)
            counters[C_GUARD_CUTS] += 1
            leaf = _find_leaf(ni, state[ST_ROOT], x)
            delta = target - _interp(ni, pv, d, leaf, x)  # a cut keeps Q, bar existing points
            pts = _cross_points(ni, leaf, x, d)
            need = _count_missing(hk, hv, dstride, pts)
        if state[ST_NPROTO] + need > capacity:
            if np.isnan(target):
                target = _interp(ni, pv, d, leaf, x) + delta
            _set_value(ni, nb, pv, pc, state, settings, dtop, leaf, x, target)
            counters[C_FALLBACKS] += 1
            cand[0] = leaf
            _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp,
                        dtop, dstride, cand, np.int64(1), np.int64(-1))
            _count_statistics(state, settings, counters, sm)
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
            if placed:
                counters[C_PLACED] += 1
            _set_value(ni, nb, pv, pc, state, settings, dtop,
                       _find_leaf(ni, state[ST_ROOT], x), x, target)
    # the leaves around x: their bounds changed, and they are the merge candidates
    n = _corner_sharers(ni, nb, pv, state, dtop, x, x, cand, True)
    _merge_pass(ni, nb, pp, pv, prc, pfree, nfree, hk, hv, state, settings, counters, fp, dtop,
                dstride, cand, np.int64(n), np.int64(-1))
    _count_statistics(state, settings, counters, sm)
    return 1


@njit(cache=True, inline="always")
def _finite_experience(s, a, r, s2, terminal):
    """Whether every number ``q_update`` reads is finite."""
    if not np.isfinite(r):
        return False
    for i in range(s.shape[0]):
        if not np.isfinite(s[i]):
            return False
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    if not terminal:
        for i in range(s2.shape[0]):
            if not np.isfinite(s2[i]):
                return False
    return True


# inlined into q_update_batch, for the same reason as adjust
@njit(cache=True, inline="always")
def q_update(tree, s, a, r, s2, terminal, alpha, gamma, out):
    """One Q-learning experience (thesis 3.7 step 1, then ``adjust``) on float coordinates.

    ``out`` receives ``(delta, applied, Q(s, a) before, max_a' Q(s', a'))``. A reward or
    coordinate that is not finite (the next state's only when it is read) changes nothing
    and sets ``applied`` to -1, for the caller to refuse.
    """
    if not _finite_experience(s, a, r, s2, terminal):
        out[0] = 0.0
        out[1] = -1.0
        return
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
        if out[k, 1] < 0.0:  # refused: the rows after it are not learnt
            break
