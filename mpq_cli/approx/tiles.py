"""Tile coding: Albus's CMAC (Albus 1975, "A new approach to manipulator control: the
cerebellar model articulation controller") as Sutton and Barto describe it (Reinforcement
Learning: An Introduction, 2nd ed., 2018, sections 9.5.4 and 10.1) and as Sutton's tiles3
software computes it.

``tilings`` tilings each cut the state box into ``tiles`` intervals per state dimension;
tiling ``i`` is displaced by ``i * (1, 3, 5, ...) / tilings`` of a tile width (tiles3's
asymmetric offsets). A tile is named by its coordinates ``(tiling, c_1 .. c_d, a_1 .. a_k)``,
the action's grid indices being tiles3's ``ints``, so every action has its own weights. Names
get indices of a fixed-size table in order of first sight until it is full, then share them
through ``hash(name) % memory`` (tiles3's IHT; the hash of a tuple of ints does not depend on
PYTHONHASHSEED, so the table is the same in every process of one Python build), so memory is
bounded as Moving Prototypes's N is. Q(s, a) is the sum of the weights of the ``tilings``
active tiles, and Q-learning moves each of them by ``alpha / tilings`` of the TD error:

    w_i <- w_i + (alpha / tilings) [r + gamma max_a' Q(s', a') - Q(s, a)]

with gamma max = 0 at terminal s'. Only learning gives out indices: ``value`` and ``greedy``
read a tile never seen as the weight it would get now (the initial weight while the table has
room, the weight it would share once full), so evaluating never fills the table.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from mpq_cli.approx.base import Approximator, Update
from mpq_cli.constraints import (
    STEP_SIZE,
    UNIT,
    Constraint,
    FieldError,
    Interval,
    check,
    check_value,
)
from mpq_cli.domain import Domain, Point, check_finite, coordinate_error, finite_reward
from mpq_cli.logfields import COUNT, VEC, LogFields
from mpq_cli.registry import ApproxSpec

__all__ = ["TileCoding", "TilesConfig"]

# Up to this many actions the max over actions loops in Python; beyond, numpy's vectorised
# sum over a mirror of the weights is faster (measured: 101 actions 3.4x faster)
_FEW_ACTIONS = 16


@dataclass
class TilesConfig:
    """Settings of tile coding (``approx=tiles``)."""

    tilings: int = 8
    """n: the number of tilings, hence of active tiles per (s, a) (Sutton and Barto use 8)."""
    tiles: int = 8
    """Intervals per state dimension across the domain's range: a tile is range / tiles wide
    (each tiling holds tiles + 1 per dimension, its displacement pushing one past the end)."""
    memory: int = 4096
    """Size of the hashed index table: the most weights held (tiles3's IHT size)."""
    initial_value: float = 0.0
    """Q everywhere before learning; each weight starts at initial_value / tilings."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "tilings": Interval(int, 1), "tiles": Interval(int, 1), "memory": Interval(int, 1),
        "initial_value": Interval(float)}

    def __post_init__(self) -> None:
        check(self)
        if self.memory < self.tilings:  # the active tiles of one point could not be distinct
            raise FieldError("memory", f"must be >= tilings ({self.tilings}), got {self.memory}")


class TileCoding(Approximator):
    """Q-learning on a linear function of hashed tile-coding features (CMAC)."""

    held = "tiles in use"
    in_hand = 1

    def __init__(self, domain: Domain, config: TilesConfig | None = None,
                 alpha: float = 0.5, gamma: float = 0.7) -> None:
        cfg = config if config is not None else TilesConfig()
        self.domain = domain
        self.config = cfg
        self.alpha = float(check_value("alpha", alpha, STEP_SIZE))
        self.gamma = float(check_value("gamma", gamma, UNIT))
        self.clipped = 0
        # learning's look-ups that found the table full and shared an index (tiles3's
        # overfullCount): how much the memory bound costs
        self.collisions = 0
        n, ns = cfg.tilings, domain.n_state
        self._n = n
        self._ns, self._na = ns, domain.n_action_dims
        self._memory = cfg.memory
        self._step = self.alpha / n
        self._w0 = float(cfg.initial_value) / n
        self._bounds = [(float(d.low), float(d.high), (d.high - d.low) / cfg.tiles)
                        for d in domain.state]
        # tiles3: tiling i adds b = i (1 + 2 j) to dimension j's quantised coordinate
        self._offsets = np.arange(n)[:, None] * (1 + 2 * np.arange(ns))[None, :]
        self._index: dict[tuple[int, ...], int] = {}
        # one weight per index given out: a full table has given out all of 0 .. memory - 1,
        # so a hashed index always exists, and a large memory costs only what is used
        self._weights: list[float] = []
        # the action grid's indices in flat order, and a shortcut for actions on the grid
        shape = tuple(d.n for d in domain.action)
        self._actions: list[tuple[int, ...]] = [
            tuple(int(k) for k in np.unravel_index(f, shape)) for f in range(domain.n_actions)]
        self._points = [domain.action_point(f) for f in range(domain.n_actions)]
        self._on_grid = dict(zip(self._points, self._actions, strict=True))
        # with many actions, the max over actions reads a numpy mirror of the weights (_give
        # and learn write both) through each tiling's row of tile indices, cached per row
        # (-1: not given out) and kept current by _give
        self._vectorised = len(self._actions) > _FEW_ACTIONS
        self._mirror = np.zeros(min(cfg.memory, 1024) if self._vectorised else 0)
        self._flat = {a: f for f, a in enumerate(self._actions)}
        self._row_len = 1 + ns
        self._by_row: dict[tuple[int, ...], np.ndarray] = {}

    # --- tile names -------------------------------------------------------------------------

    def _rows(self, state: Point) -> tuple[list[tuple[int, ...]], bool]:
        """``(tiling, c_1 .. c_d)`` of each tiling's tile holding ``state`` (clipped into the
        box), and whether it was clipped."""
        x = state.tolist() if isinstance(state, np.ndarray) else list(state)
        if len(x) != self._ns or not all(isinstance(v, int | float) for v in x):
            x = np.asarray(state, dtype=np.float64).reshape(-1).tolist()
            if len(x) != self._ns:
                raise ValueError(f"a state has {self._ns} coordinates, got {len(x)}")
        # scalar arithmetic: with a handful of dimensions numpy's call overhead dominates
        n, q, clipped = self._n, [], False
        for j, (v, (low, high, width)) in enumerate(zip(x, self._bounds, strict=True)):
            if not low <= v <= high:  # outside the box, or NaN
                if not math.isfinite(v):
                    raise coordinate_error(j, self._ns, v)
                clipped = True
                v = min(max(v, low), high)
            # tiles3's tiles(): q = floor(f * n) on f in tile widths from the box's low end
            q.append(math.floor((v - low) / width * n))
        # ... then (q + b) // n for every tiling at once
        coords = ((np.array(q, dtype=np.int64) + self._offsets) // n).tolist()
        return [(i, *r) for i, r in enumerate(coords)], clipped

    def _action(self, action: Point) -> tuple[tuple[int, ...], bool]:
        """The action's grid indices (snapped, clipped into the box), and whether it was
        clipped."""
        try:  # the protocols pass grid points: skip the snapping
            return self._on_grid[tuple(float(v) for v in np.asarray(action).reshape(-1))], False
        except (KeyError, TypeError, ValueError):
            pass
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape[0] != self._na:
            raise ValueError(f"an action has {self._na} coordinates, got {a.shape[0]}")
        idx, clipped = self.domain.grid_index(a, self._ns)
        return tuple(int(k) for k in idx), bool(clipped)

    def _point(self, state: Point, action: Point) -> list[tuple[int, ...]]:
        """The names of the tiles active at (state, action), one per tiling (a point clipped
        in any coordinate counts once, as the table counts it)."""
        rows, s_clipped = self._rows(state)
        a, a_clipped = self._action(action)
        self.clipped += int(s_clipped or a_clipped)
        return [r + a for r in rows]

    def _state(self, state: Point) -> list[tuple[int, ...]]:
        """The rows of ``state`` (clipped into the box, counted)."""
        rows, clipped = self._rows(state)
        self.clipped += int(clipped)
        return rows

    def _give(self, name: tuple[int, ...]) -> int:
        """The index of tile ``name``, given out now if it has none (tiles3's getindex)."""
        k = self._index.get(name)
        if k is None:
            if len(self._index) < self._memory:
                k = len(self._index)
                self._index[name] = k
                self._weights.append(self._w0)
                if self._vectorised:
                    self._mirror_new(name, k)
            else:
                self.collisions += 1
                k = hash(name) % self._memory
        return k

    def _sums(self, rows: list[tuple[int, ...]], actions: list[tuple[int, ...]]) -> list[float]:
        """Q(s, a) for each of ``actions`` from the state's rows, reading the weights without
        giving out indices: a tile never seen has the initial weight while the table has
        room, and the weight it would share once the table is full."""
        get, w, w0 = self._index.get, self._weights, self._w0
        full, memory = len(self._index) >= self._memory, self._memory
        out = []
        for a in actions:
            total = 0.0  # the same additions in the same order as learn's Q(s, a)
            for r in rows:
                name = r + a
                k = get(name)
                if k is not None:
                    total += w[k]
                else:
                    total += w[hash(name) % memory] if full else w0
            out.append(total)
        return out

    def _mirror_new(self, name: tuple[int, ...], k: int) -> None:
        """Index ``k``, just given to ``name``, in the mirror and the row cache."""
        if k == len(self._mirror):
            self._mirror = np.concatenate([self._mirror, np.zeros(min(k, self._memory - k))])
        self._mirror[k] = self._w0
        cached = self._by_row.get(name[:self._row_len])
        if cached is not None:
            cached[self._flat[name[self._row_len:]]] = k

    def _all_sums(self, rows: list[tuple[int, ...]]) -> list[float]:
        """``_sums`` over every action of the grid, in flat order. With many actions, one
        tiling at a time for all actions at once: the same additions in the same order."""
        if not self._vectorised:
            return self._sums(rows, self._actions)
        w, full = self._mirror, len(self._index) >= self._memory
        out = np.zeros(len(self._actions))
        for r in rows:
            idx = self._by_row.get(r)
            if idx is None:
                get = self._index.get
                idx = np.array([get(r + a, -1) for a in self._actions], dtype=np.int64)
                self._by_row[r] = idx
            if full:
                for j in np.flatnonzero(idx < 0):  # once full, no index is given out again:
                    idx[j] = hash(r + self._actions[j]) % self._memory  # keep the hashed one
                out += w[idx]
            else:
                out += np.where(idx >= 0, w[idx], self._w0)
        return out.tolist()

    # --- the interface --------------------------------------------------------------------

    def active(self, state: Point, action: Point) -> list[int]:
        """The indices of the ``tilings`` tiles active at (state, action), one per tiling,
        given out if new (what learning at that point would update)."""
        return [self._give(name) for name in self._point(state, action)]

    def value(self, state: Point, action: Point) -> float:
        rows, s_clipped = self._rows(state)
        a, a_clipped = self._action(action)
        self.clipped += int(s_clipped or a_clipped)
        return self._sums(rows, [a])[0]

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        values = self._all_sums(self._state(state))  # the state's part once
        best = values.index(max(values))  # the first maximum: ties go to the lowest index
        return self._points[best], values[best]

    def greedy_index(self, state: Point) -> int:
        values = self._all_sums(self._state(state))
        return values.index(max(values))

    def learn(self, state: Point, action: Point, reward: float, next_state: Point,
              terminal: bool) -> Update:
        reward = finite_reward(reward)  # before any tile is given out
        if not terminal:
            check_finite(next_state, self._ns, "next state")
        idx = self.active(state, action)
        w = self._weights
        q = 0.0
        for k in idx:
            q += w[k]
        future = 0.0
        if not terminal:
            future = self.gamma * max(self._all_sums(self._state(next_state)))
        err = reward + future - q
        step = self._step * err
        mirror = self._mirror if self._vectorised else None
        for k in idx:  # a shared index (a full table) moves once per tile, as in tiles3
            w[k] += step
            if mirror is not None:
                mirror[k] = w[k]
        return Update(self.alpha * err, True)

    @property
    def tiles_in_use(self) -> int:
        """Indices given out so far (at most ``memory``)."""
        return len(self._index)

    @property
    def tuples(self) -> int:
        """Tiles in use plus the one experience in hand (thesis 4.1.4)."""
        return len(self._index) + 1

    def snapshot(self) -> dict[str, Any]:
        return {
            "approx": "tiles",
            "config": asdict(self.config),
            "tiles_in_use": len(self._index),
            "tuples": self.tuples,
            "clipped_points": self.clipped,
            "collisions": self.collisions,
            "weights": [float(v) for v in self._weights],
        }


COMPONENT = ApproxSpec(
    name="tiles", config=TilesConfig, make=TileCoding, label="tile coding (CMAC)",
    colour="tab:purple",
    snapshot=LogFields(properties={
        "tiles_in_use": {**COUNT, "description": "tiles with a weight"},
        "clipped_points": {**COUNT, "description": "points outside the grid, clipped to it"},
        "collisions": {**COUNT, "description": "hash collisions"},
        "weights": {**VEC, "description": "the weights"},
    }, required=("tiles_in_use", "clipped_points", "collisions", "weights")))
"""``approx=tiles``: its registration (mpq_cli.registry)."""
