"""``/approx/partition``: a tree learner's partition of the domain as a Foxglove
``foxglove.SceneUpdate`` (JSON, the schema Foxglove publishes), made from the snapshot the
run logs on ``/approx/snapshot`` by :func:`partition_update`.

The picture (docs/decisions.md, issue 28): one flat cube per leaf in the frame
:data:`FRAME_ID`, seen from above. x and y are the plane's two dimensions, each scaled so
the domain spans :data:`DISPLAY_SIZE` metres from the origin; a cube is the leaf's box in
that plane, :data:`THICKNESS` thick, coloured by the leaf's value on :data:`VIRIDIS` over
the drawn leaves' values (Moving Prototypes: the mean of the leaf's corner values; the
batch learner: its leaf's value). Each leaf is its own entity (``leaf/<k>``), because
Foxglove keeps metadata per entity: its bounds, value and (Moving Prototypes) the
prototypes lying in its closed box. The entity ``partition`` labels the axes and carries
what the picture shows: axis names and ranges, the value range, the slice.

A 2-D domain (one state and one action dimension: seller, worm, gridworld) is drawn whole,
x = dimension 0, y = dimension 1. Above 2-D the picture is a slice: x, y are the first two
state dimensions (the first two dimensions when there are fewer states), every other state
dimension is cut at the grid point at the centre of its range, and the action dimensions at
the greedy action at the centre of the state domain (the action grid point with the
greatest Q there). Only the leaves whose box holds the slice point, by the learner's own
rule for a point on a boundary, are drawn, so the cubes tile the plane.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpq_cli.log.snapshot_q import SnapshotQ, q_from_snapshot

__all__ = ["DISPLAY_SIZE", "ENTITY_ID", "FRAME_ID", "THICKNESS", "VIRIDIS", "colours",
           "drawn_partition", "partition_json", "partition_update"]

log = logging.getLogger(__name__)

FRAME_ID = "mpq"
"""The frame every entity is in (the 3D panel's display frame)."""
ENTITY_ID = "partition"
"""The entity with the axis labels and the picture's metadata; leaves are ``leaf/<k>``."""
DISPLAY_SIZE = 10.0
"""Metres the domain spans along x and along y."""
THICKNESS = 0.02
"""The cubes' height (m): flat tiles, seen from above."""

VIRIDIS = ((0.267004, 0.004874, 0.329415), (0.278826, 0.17549, 0.483397),
           (0.229739, 0.322361, 0.545706), (0.172719, 0.448791, 0.557885),
           (0.127568, 0.566949, 0.550556), (0.157851, 0.683765, 0.501686),
           (0.369214, 0.788888, 0.382914), (0.678489, 0.863742, 0.189503),
           (0.993248, 0.906157, 0.143936))
"""matplotlib's viridis at 9 even points (tests check them against matplotlib), so the log
writer need not import matplotlib; between them the colour is interpolated linearly."""
_NO_VALUE = (0.5, 0.5, 0.5)  # grey: a leaf whose value is null
_WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
_MAX_ACTION_POINTS = 1 << 16  # the greedy action's search; above it, the action grid's centre


def _time(log_time: int) -> dict[str, int]:
    sec, nsec = divmod(int(log_time), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _number(v: float) -> str:
    return f"{v:.6g}"


def _entity(id_: str, stamp: dict[str, int], metadata: Sequence[tuple[str, str]],
            cubes: list[Any] | None = None, texts: list[Any] | None = None) -> dict[str, Any]:
    """A foxglove.SceneEntity (every field present, as its schema requires)."""
    return {"timestamp": stamp, "frame_id": FRAME_ID, "id": id_,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": k, "value": v} for k, v in metadata],
            "arrows": [], "cubes": cubes or [], "spheres": [], "cylinders": [], "lines": [],
            "triangles": [], "texts": texts or [], "models": []}


def _pose(x: float, y: float, z: float) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


class _Leaves:
    """A snapshot's leaves as arrays: boxes in real coordinates, values, which rule puts a
    point on a boundary into which leaf, and (Moving Prototypes) Q itself."""

    def __init__(self, dims: list[Mapping[str, Any]], low: np.ndarray, high: np.ndarray,
                 values: np.ndarray, upper: bool, q: SnapshotQ | None = None,
                 counts: np.ndarray | None = None) -> None:
        self.dims = dims
        self.low, self.high, self.values = low, high, values
        self.upper = upper
        """True: a point on a split goes to the upper leaf (the prototype tree, boxes
        ``low <= x < high``); False: to the lower (the regression tree, ``low < x <= high``)."""
        self.q = q
        self.counts = counts
        self.d_low = np.array([float(x["low"]) for x in dims])
        self.d_high = np.array([float(x["high"]) for x in dims])
        self.res = np.array([float(x["resolution"]) for x in dims])

    def holding(self, point: np.ndarray, axes: Sequence[int]) -> np.ndarray:
        """Which leaves hold ``point`` along the dimensions ``axes``."""
        ok = np.ones(len(self.low), dtype=bool)
        for i in axes:
            lo, hi, x = self.low[:, i], self.high[:, i], point[i]
            if self.upper:
                ok &= (lo <= x) & ((x < hi) | (hi >= self.d_high[i]))
            else:
                ok &= ((lo < x) | (lo <= self.d_low[i])) & (x <= hi)
        return ok

    def greedy(self, state: np.ndarray, actions: Sequence[int]) -> np.ndarray:
        """``state`` with the action dimensions set to the greedy action there."""
        sizes = [int(round((self.d_high[i] - self.d_low[i]) / self.res[i])) + 1
                 for i in actions]
        point = state.copy()
        if math.prod(sizes) > _MAX_ACTION_POINTS:
            for i, n in zip(actions, sizes, strict=True):
                point[i] = self.d_low[i] + (n - 1) // 2 * self.res[i]
            return point
        grid = np.stack(np.meshgrid(*[np.arange(n) for n in sizes], indexing="ij"),
                        axis=-1).reshape(-1, len(actions))
        if self.q is not None:  # Q exactly as the tree computes it
            axes = [np.array([int(round((state[i] - self.d_low[i]) / self.res[i]))])
                    for i in range(len(self.dims)) if i not in actions]
            axes += [np.arange(n) for n in sizes]
            values = self.q.grid(axes).reshape(-1)
        else:  # the leaf values of the leaves holding each action
            values = np.full(len(grid), np.nan)
            for k, idx in enumerate(grid):
                p = state.copy()
                p[list(actions)] = self.d_low[list(actions)] + idx * self.res[list(actions)]
                held = np.flatnonzero(self.holding(p, range(len(self.dims))))
                if len(held):
                    values[k] = self.values[held[0]]
        best = int(np.nanargmax(values)) if np.isfinite(values).any() else 0
        point[list(actions)] = self.d_low[list(actions)] + grid[best] * self.res[list(actions)]
        return point


_COUNT_GRID_MAX = 1 << 24
"""Most grid points the prototype counts are summed over (beyond: counted leaf by leaf)."""


def _box_counts(q: SnapshotQ) -> np.ndarray:
    """How many prototypes lie in each leaf's closed box: inclusion-exclusion over a
    d-dimensional prefix sum of the prototypes on the grid, O(grid + leaves * 2**d)."""
    pts = np.rint((q.points - q.low) / q.resolution).astype(np.int64)
    d = q.d
    if math.prod(q.shape) > _COUNT_GRID_MAX:  # a huge grid: one leaf at a time
        return np.array([int(((pts >= lo) & (pts <= hi)).all(axis=1).sum())
                         for lo, hi in zip(q.leaf_lo, q.leaf_hi, strict=True)])
    grid = np.zeros(tuple(n + 1 for n in q.shape), dtype=np.int64)  # a zero border first
    np.add.at(grid, tuple(pts[:, i] + 1 for i in range(d)), 1)
    for i in range(d):
        np.cumsum(grid, axis=i, out=grid)
    counts = np.zeros(len(q.leaf_lo), dtype=np.int64)
    for corner in range(1 << d):  # hi + 1 where bit i is set, else lo (the border's offset)
        bits = [(corner >> i) & 1 for i in range(d)]
        idx = tuple(np.where(b, q.leaf_hi[:, i] + 1, q.leaf_lo[:, i]) for i, b in
                    enumerate(bits))
        sign = -1 if (d - sum(bits)) % 2 else 1
        counts += sign * grid[idx]
    return counts


def _leaves(snapshot: Mapping[str, Any]) -> _Leaves | None:
    """The leaves to draw of a snapshot, or None if it has none (not a tree learner)."""
    approx = snapshot.get("approx")
    tree: Mapping[str, Any] | None = None
    if approx == "moving":
        tree = snapshot
    elif approx == "batch" and isinstance(snapshot.get("tree"), Mapping):
        tree = snapshot["tree"]  # approx.leaf=interpolated: a prototype tree
    if tree is not None:
        q = q_from_snapshot(dict(tree))
        low = np.array([lf["low"] for lf in tree["leaves"]], dtype=np.float64)
        high = np.array([lf["high"] for lf in tree["leaves"]], dtype=np.float64)
        return _Leaves(list(tree["dims"]), low, high, q.corners.mean(axis=1), upper=True, q=q,
                       counts=_box_counts(q))
    if approx == "batch" and snapshot.get("leaves"):
        leaves = snapshot["leaves"]
        low = np.array([lf["low"] for lf in leaves], dtype=np.float64)
        high = np.array([lf["high"] for lf in leaves], dtype=np.float64)
        values = np.array([np.nan if lf.get("value") is None else lf["value"]
                           for lf in leaves], dtype=np.float64)
        return _Leaves(list(snapshot["dims"]), low, high, values, upper=False)
    return None


_LEAF = ('{"timestamp":%s,"frame_id":"' + FRAME_ID + '","id":"leaf/%d",'
         '"lifetime":{"sec":0,"nsec":0},"frame_locked":false,"metadata":[%s],"arrows":[],'
         '"cubes":[{"pose":{"position":{"x":%r,"y":%r,"z":%r},'
         '"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}},"size":{"x":%r,"y":%r,"z":%r},'
         '"color":{"r":%r,"g":%r,"b":%r,"a":1.0}}],"spheres":[],"cylinders":[],"lines":[],'
         '"triangles":[],"texts":[],"models":[]}')
"""One leaf's entity as JSON text (every field its schema requires), filled in by
:func:`partition_json`: a template, because a partition of thousands of leaves is made at
every snapshot and nested dicts through ``json.dumps`` cost twice as much."""


def colours(t: np.ndarray) -> np.ndarray:
    """The colours at ``t`` (each in [0, 1]) on :data:`VIRIDIS`, interpolated linearly
    between its stops, as ``(n, 3)`` r, g, b."""
    table = np.array(VIRIDIS)
    x = np.clip(t, 0.0, 1.0) * (len(VIRIDIS) - 1)
    k = np.minimum(x.astype(np.int64), len(VIRIDIS) - 2)
    f = (x - k)[:, None]
    return table[k] + f * (table[k + 1] - table[k])


def _floats(values: Sequence[float]) -> str:
    """A list of floats as ``json.dumps`` writes it."""
    return "[" + ", ".join(map(repr, values)) + "]"


def partition_update(snapshot: Mapping[str, Any], log_time: int) -> dict[str, Any] | None:
    """The ``foxglove.SceneUpdate`` showing ``snapshot``'s partition (module docstring), with
    ``log_time`` (ns) as every entity's timestamp; None for a snapshot without leaf boxes
    (table, tiles, LSPI). :func:`partition_json`'s message, read back."""
    data = partition_json(snapshot, log_time)
    return None if data is None else json.loads(data)


def partition_json(snapshot: Mapping[str, Any], log_time: int) -> bytes | None:
    """:func:`partition_update`'s message as the JSON bytes the log writes; None for a
    snapshot without leaf boxes. Replaces everything the topic showed before (a deletion of
    all)."""
    leaves = _leaves(snapshot)
    if leaves is None or len(leaves.low) == 0:
        return None
    dims, d = leaves.dims, len(leaves.dims)
    kinds = [str(x.get("kind", "state")) for x in dims]
    states = [i for i in range(d) if kinds[i] == "state"]
    actions = [i for i in range(d) if kinds[i] != "state"]
    ax, ay = (states[:2] if len(states) >= 2 else [0, 1])
    stamp = _time(log_time)
    meta: list[tuple[str, str]] = [("index", str(snapshot.get("index", ""))),
                                   ("approx", str(snapshot.get("approx")))]
    drawn = np.ones(len(leaves.low), dtype=bool)
    if d > 2:
        centre = leaves.d_low + np.floor(
            np.rint((leaves.d_high - leaves.d_low) / leaves.res) / 2) * leaves.res
        cut = [i for i in range(d) if i not in (ax, ay)]
        point = leaves.greedy(centre, [i for i in actions if i in cut])
        drawn = leaves.holding(point, cut)
        meta.append(("slice", json.dumps({str(dims[i]["name"]): float(point[i])
                                          for i in cut})))
        if actions:  # where the greedy action was taken
            meta.append(("greedy_at", json.dumps({str(dims[i]["name"]): float(centre[i])
                                                  for i in states})))
    idx = np.flatnonzero(drawn)
    vals = leaves.values[idx]
    finite = np.isfinite(vals)
    vmin, vmax = (float(vals[finite].min()), float(vals[finite].max())) if finite.any() \
        else (0.0, 0.0)
    span = vmax - vmin
    scale = [DISPLAY_SIZE / max(leaves.d_high[i] - leaves.d_low[i], leaves.res[i])
             for i in (ax, ay)]
    lo, hi = leaves.low[idx], leaves.high[idx]
    xl, xh = ((lo[:, ax] - leaves.d_low[ax]) * scale[0], (hi[:, ax] - leaves.d_low[ax]) * scale[0])
    yl, yh = ((lo[:, ay] - leaves.d_low[ay]) * scale[1], (hi[:, ay] - leaves.d_low[ay]) * scale[1])
    rgb = colours((vals - vmin) / span if span > 0 else np.full(len(vals), 0.5))
    rgb[~finite] = _NO_VALUE
    ts = json.dumps(stamp, separators=(",", ":"))
    parts = []
    # the leaves' metadata values are numbers and lists of numbers: no character in them
    # needs escaping in a JSON string, so they go into the template as they are
    lows, highs = leaves.low[idx].tolist(), leaves.high[idx].tolist()
    counts = leaves.counts[idx].tolist() if leaves.counts is not None else None
    xs = ((xl + xh) / 2).tolist(), ((yl + yh) / 2).tolist(), (xh - xl).tolist(), \
        (yh - yl).tolist()
    rgbs = rgb.tolist()
    for j, k in enumerate(idx.tolist()):
        v = float(vals[j])
        pairs = (f'{{"key":"low","value":"{_floats(lows[j])}"}},'
                 f'{{"key":"high","value":"{_floats(highs[j])}"}},'
                 f'{{"key":"value","value":"{_number(v) if math.isfinite(v) else "null"}"}}')
        if counts is not None:
            pairs += f',{{"key":"prototypes","value":"{counts[j]}"}}'
        r, g, b = rgbs[j]
        parts.append(_LEAF % (ts, k, pairs, xs[0][j], xs[1][j], THICKNESS / 2, xs[2][j],
                              xs[3][j], THICKNESS, r, g, b))
    names = [str(dims[i]["name"]) for i in (ax, ay)]
    meta += [("x", names[0]), ("x_range", json.dumps([leaves.d_low[ax], leaves.d_high[ax]])),
             ("y", names[1]), ("y_range", json.dumps([leaves.d_low[ay], leaves.d_high[ay]])),
             ("value_range", json.dumps([vmin, vmax])), ("leaves_drawn", str(len(idx))),
             ("display_size_m", _number(DISPLAY_SIZE))]
    if snapshot.get("leaves_truncated"):
        meta.append(("leaves_truncated", "true"))

    def label(text: str, x: float, y: float) -> dict[str, Any]:
        return {"pose": _pose(x, y, THICKNESS), "billboard": True, "font_size": 14.0,
                "scale_invariant": True, "color": _WHITE, "text": text}

    texts = [label(f"{names[0]} [{_number(leaves.d_low[ax])}, {_number(leaves.d_high[ax])}]",
                   DISPLAY_SIZE / 2, -0.6),
             label(f"{names[1]} [{_number(leaves.d_low[ay])}, {_number(leaves.d_high[ay])}]",
                   -0.6, DISPLAY_SIZE / 2),
             label(f"value {_number(vmin)} .. {_number(vmax)}", DISPLAY_SIZE / 2,
                   DISPLAY_SIZE + 0.6)]
    head = json.dumps(_entity(ENTITY_ID, stamp, meta, texts=texts), separators=(",", ":"))
    deletion = json.dumps([{"timestamp": stamp, "type": 1, "id": ""}], separators=(",", ":"))
    return (f'{{"deletions":{deletion},"entities":[{",".join([head, *parts])}]}}').encode()


def drawn_partition(snapshot: Mapping[str, Any], log_time: int) -> bytes | None:
    """:func:`partition_json` for a writer (the log and the live view): None, after one
    warning, for a snapshot it cannot draw, because a picture is not worth the run's log."""
    try:
        return partition_json(snapshot, log_time)
    except ValueError as exc:
        log.warning("/approx/partition at index %s: no partition drawn (%s)",
                    snapshot.get("index"), exc)
        return None

