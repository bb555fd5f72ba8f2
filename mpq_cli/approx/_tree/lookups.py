"""Look-ups: snapping a point to the grid, the leaf owning a grid point, interpolation, the
nodes' bounds and the exact max over actions (branch and bound)."""

from __future__ import annotations

import numpy as np
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import DIM, LEFT, LO, PARENT, RIGHT, SET_NSTATE, SPLIT, ST_ROOT

announce_compiles()  # one line on stderr if numba compiles this module's kernels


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
