"""Q as a Moving Prototypes snapshot describes it (``PrototypeTree.snapshot()`` on
``/approx/snapshot``): :func:`q_from_snapshot` rebuilds the function from the logged leaves
and prototypes. The log writer uses it for ``/approx/partition`` (the greedy action of a
slice), the report for its Q maps (:mod:`mpq_cli.report.snapshot`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["SnapshotQ", "q_from_snapshot"]


@dataclass
class SnapshotQ:
    """A Moving Prototypes ``snapshot()`` read back as arrays, to evaluate Q anywhere on the
    grid exactly as the tree does.

    Every coordinate is turned into its grid index (``rint((c - low) / resolution)``); each
    leaf's ``2**d`` corner values are looked up among the prototypes by point (corner ``c``
    takes the box's high end in dimension ``i`` when bit ``i`` of ``c`` is set, as the tree
    numbers them). A grid point belongs to the leaf whose box holds it half-open,
    ``low <= x < high``, closed at the domain's top (the tree's descent sends a point on a
    split to the upper side), and its value is the multilinear interpolation of that leaf's
    corners, reduced one dimension at a time in the tree's order with ``a + t (b - a)`` — so
    the values are the tree's ``value`` at those points, to the last bit.
    """

    names: list[str]
    kinds: list[str]
    """``"state"`` or ``"action"`` per dimension."""
    low: np.ndarray
    resolution: np.ndarray
    shape: tuple[int, ...]
    """Grid points per dimension."""
    leaf_lo: np.ndarray
    """``(leaves, d)`` grid indices of each leaf's low corner."""
    leaf_hi: np.ndarray
    corners: np.ndarray
    """``(leaves, 2**d)`` corner values."""
    points: np.ndarray
    """``(prototypes, d)`` prototype points, real coordinates."""
    values: np.ndarray
    """The prototypes' values."""

    @property
    def d(self) -> int:
        return len(self.names)

    @property
    def n_state(self) -> int:
        return sum(k == "state" for k in self.kinds)

    def coords(self, dim: int, index: np.ndarray) -> np.ndarray:
        """Real coordinates of grid indices along ``dim``."""
        return self.low[dim] + np.asarray(index, dtype=np.float64) * self.resolution[dim]

    def grid(self, axes: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """Q at the grid points ``axes[0] x axes[1] x ...`` (sorted grid indices per dimension;
        default: every grid point), shaped ``(len(axes[0]), len(axes[1]), ...)``."""
        d = self.d
        if axes is None:
            axes = [np.arange(n) for n in self.shape]
        ax = [np.asarray(a, dtype=np.int64) for a in axes]
        if len(ax) != d:
            raise ValueError(f"need {d} axes, got {len(ax)}")
        top = np.array(self.shape, dtype=np.int64) - 1
        out = np.full(tuple(len(a) for a in ax), np.nan)
        for lo, hi, corner in zip(self.leaf_lo, self.leaf_hi, self.corners, strict=True):
            block: list[slice] = []
            ts: list[np.ndarray] = []
            for i in range(d):
                start = int(np.searchsorted(ax[i], lo[i], side="left"))
                stop = int(np.searchsorted(ax[i], hi[i], side="right" if hi[i] == top[i]
                                           else "left"))
                if stop <= start:
                    break
                shape = [1] * d
                shape[i] = stop - start
                ts.append(((ax[i][start:stop] - lo[i]) / (hi[i] - lo[i])).reshape(shape))
                block.append(slice(start, stop))
            else:
                buf: list[Any] = list(corner)
                n = len(buf)
                for t in ts:  # the tree's order: dimension 0 first, pairs differing in bit i
                    n >>= 1
                    buf = [buf[2 * k] + t * (buf[2 * k + 1] - buf[2 * k]) for k in range(n)]
                sel = tuple(block)
                out[sel] = np.broadcast_to(buf[0], out[sel].shape)
        return out


def _number(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{what} is not a finite number ({v!r})")
    return float(v)


def q_from_snapshot(snap: dict[str, Any]) -> SnapshotQ:
    """Read a Moving Prototypes snapshot (``PrototypeTree.snapshot()``, as logged on
    ``/approx/snapshot``) into a :class:`SnapshotQ`. Raises ``ValueError`` for anything that is
    not such a snapshot (missing fields, a leaf corner without a prototype, ...)."""
    if not isinstance(snap, dict):
        raise ValueError("the snapshot is not an object")
    dims, leaves, protos = snap.get("dims"), snap.get("leaves"), snap.get("prototypes")
    if not isinstance(dims, list) or not dims or not all(isinstance(x, dict) for x in dims):
        raise ValueError("the snapshot has no dims")
    if not isinstance(leaves, list) or not leaves:
        raise ValueError("the snapshot has no leaves")
    if not isinstance(protos, list) or not protos:
        raise ValueError("the snapshot has no prototypes")
    d = len(dims)
    if d > 12:
        raise ValueError(f"{d} dimensions")
    low = np.array([_number(x.get("low"), "a dim's low") for x in dims])
    high = np.array([_number(x.get("high"), "a dim's high") for x in dims])
    res = np.array([_number(x.get("resolution"), "a dim's resolution") for x in dims])
    if np.any(res <= 0) or np.any(high < low):
        raise ValueError("a dim has a non-positive resolution or high < low")
    shape = tuple(int(round((h - lo) / r)) + 1 for lo, h, r in zip(low, high, res, strict=True))
    names = [str(x.get("name", f"dim {i}")) for i, x in enumerate(dims)]
    kinds = [str(x.get("kind", "state")) for x in dims]
    if kinds != sorted(kinds, key=lambda k: k != "state"):
        raise ValueError("the state dims do not come first")

    def index(rows: Any, what: str) -> np.ndarray:
        try:
            a = np.array(rows, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{what} are not lists of {d} numbers") from None
        if a.ndim != 2 or a.shape[1] != d or not np.all(np.isfinite(a)):
            raise ValueError(f"{what} are not lists of {d} finite numbers")
        return np.rint((a - low) / res).astype(np.int64)

    try:
        lo = index([lf["low"] for lf in leaves], "leaf lows")
        hi = index([lf["high"] for lf in leaves], "leaf highs")
        pts = np.array([p["point"] for p in protos], dtype=np.float64)
        vals = np.array([_number(p["value"], "a prototype's value") for p in protos])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"malformed leaves or prototypes ({type(exc).__name__}: {exc})") from None
    pidx = index(pts, "prototype points")
    top = np.array(shape, dtype=np.int64) - 1
    if np.any(lo < 0) or np.any(hi > top) or np.any(lo >= hi):
        raise ValueError("a leaf box is empty or outside the domain")
    stride = np.ones(d, dtype=np.int64)
    for i in range(d - 2, -1, -1):
        stride[i] = stride[i + 1] * (top[i + 1] + 1)
    keys = pidx @ stride
    order = np.argsort(keys, kind="stable")
    skeys, svals = keys[order], vals[order]
    bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1  # (2**d, d)
    cidx = np.where(bits[None, :, :] == 1, hi[:, None, :], lo[:, None, :])  # (L, 2**d, d)
    ckeys = cidx @ stride
    pos = np.clip(np.searchsorted(skeys, ckeys), 0, len(skeys) - 1)
    found = skeys[pos] == ckeys
    if not np.all(found):
        leaf, c = (int(v[0]) for v in np.nonzero(~found))
        raise ValueError(f"leaf {leaf}'s corner {c} at {cidx[leaf, c].tolist()} has no "
                         f"prototype")
    return SnapshotQ(names, kinds, low, res, shape, lo, hi, svals[pos], pts, vals)
