"""The box every approximator models Q over: state dimensions, then action dimensions.

Each dimension is a regular grid ``low + k * resolution`` for ``k = 0 .. n - 1``
(docs/decisions.md D2). Points snap to the nearest grid point; points outside
the box are clipped into it, and the approximators count how often that happens.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

Point = Sequence[float] | np.ndarray
"""Coordinates in the domain's units: a sequence or a 1-D array."""


def finite_reward(reward: float) -> float:
    """``reward`` as a float, or the one line every learner refuses a non-finite reward
    with: a NaN or infinite reward would reach every value that bootstraps from it."""
    r = float(reward)
    if not math.isfinite(r):
        raise ValueError(f"reward must be finite, got {r!r}")
    return r


def finite_rewards(rewards: np.ndarray) -> None:
    """:func:`finite_reward` for every entry of ``rewards``, checked before any is learnt."""
    bad = ~np.isfinite(rewards)
    if bad.any():
        finite_reward(float(np.asarray(rewards)[bad][0]))


def coordinate_error(j: int, n_state: int, c: float, state: str = "state") -> ValueError:
    """The one line for a non-finite coordinate ``j`` of a point (state dims first; ``state``
    names the state part: "state" or "next state")."""
    where = f"{state} coordinate {j}" if j < n_state else f"action coordinate {j - n_state}"
    return ValueError(f"{where} must be finite, got {c!r}")


def check_finite(point: Point, n_state: int, state: str = "state") -> None:
    """Refuse a point (or a state alone) with a coordinate that is not finite, with
    :func:`coordinate_error`'s line; plain floats, as cheap as one learning step needs."""
    for j, c in enumerate(point):
        if not math.isfinite(c):
            raise coordinate_error(j, n_state, float(c), state)


def check_experiences(states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                      next_states: np.ndarray, terminals: np.ndarray) -> None:
    """Refuse rows of experiences (``(n, state dims)``, ``(n, action dims)``, ``(n,)``,
    ``(n, state dims)``, ``(n,)``) holding a number that is not finite, before any is
    learnt, with the one line of :func:`finite_reward` or :func:`coordinate_error`; a next
    state only where it is read (not terminal)."""
    finite_rewards(rewards)
    s = np.asarray(states, dtype=np.float64)
    ns = s.shape[1]
    pairs = np.concatenate([s, np.asarray(actions, dtype=np.float64).reshape(len(s), -1)],
                           axis=1)
    read = ~np.asarray(terminals, dtype=np.bool_).reshape(len(s))
    for what, rows in (("state", pairs), ("next state", np.asarray(next_states)[read])):
        bad = ~np.isfinite(rows)
        if bad.any():
            r, j = np.argwhere(bad)[0]
            raise coordinate_error(int(j), ns, float(rows[r, j]), what)


# How far (in grid steps) a range may be from a whole number of steps and still count as whole.
_WHOLE_STEPS_TOLERANCE = 1e-6


def on_grid(value: float, low: float, step: float) -> bool:
    """Whether ``value`` is a whole number of ``step`` from ``low`` (to a millionth of a
    step, so 0.1-steps written in decimals count as whole)."""
    k = (value - low) / step
    return abs(k - round(k)) <= _WHOLE_STEPS_TOLERANCE


@dataclass(frozen=True)
class Dim:
    """One dimension of the domain: a closed range ``[low, high]`` on a grid of ``resolution``."""

    name: str
    low: float
    high: float
    resolution: float
    categorical: bool = False
    """The grid points are unordered categories (e.g. the worm's gait codes): a coarse
    rupture never halves this dimension, and cuts it only at a point learned."""

    def __post_init__(self) -> None:
        for field in ("low", "high", "resolution"):
            value = getattr(self, field)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(
                    f"dimension {self.name!r}: {field} must be a finite number, got {value!r}")
        if self.low >= self.high:
            raise ValueError(
                f"dimension {self.name!r}: low ({self.low}) must be below high ({self.high})"
            )
        if self.resolution <= 0:
            raise ValueError(
                f"dimension {self.name!r}: resolution must be positive, got {self.resolution}"
            )
        steps = (self.high - self.low) / self.resolution
        if not on_grid(self.high, self.low, self.resolution):
            raise ValueError(
                f"dimension {self.name!r}: range [{self.low}, {self.high}] is not a whole number "
                f"of steps of {self.resolution} ({steps:.6g} steps)"
            )

    @property
    def n(self) -> int:
        """Number of grid points, both ends included."""
        return int(round((self.high - self.low) / self.resolution)) + 1

    def coord(self, k: int) -> float:
        """The coordinate of grid index ``k``."""
        return float(self.low + k * self.resolution)

    def grid(self) -> np.ndarray:
        """All grid coordinates, ascending."""
        return self.low + np.arange(self.n) * self.resolution


class Domain:
    """The box ``state dims x action dims`` on which Q is modelled.

    A point is the state coordinates followed by the action coordinates.
    """

    def __init__(self, state: Iterable[Dim], action: Iterable[Dim]) -> None:
        self.state: tuple[Dim, ...] = tuple(state)
        self.action: tuple[Dim, ...] = tuple(action)
        if not self.state:
            raise ValueError("domain: at least one state dimension is needed")
        if not self.action:
            raise ValueError("domain: at least one action dimension is needed")
        names = [d.name for d in self.dims]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise ValueError(f"domain: dimension names must be unique, repeated: {duplicated}")
        for d in self.dims:
            if not isinstance(d, Dim):
                raise ValueError(f"domain: expected Dim objects, got {d!r}")
        # the grid as arrays, once: snapping is on every look-up's path
        self._lows = np.array([d.low for d in self.dims], dtype=np.float64)
        self._res = np.array([d.resolution for d in self.dims], dtype=np.float64)
        self._top = np.array([d.n - 1 for d in self.dims], dtype=np.float64)
        self._action_points: dict[int, tuple[float, ...]] = {}  # action_point's, as asked
        # and as plain numbers, for snapping one point (cell)
        self._lows_list = [d.low for d in self.dims]
        self._res_list = [d.resolution for d in self.dims]
        self._top_list = [d.n - 1 for d in self.dims]

    @property
    def dims(self) -> tuple[Dim, ...]:
        return self.state + self.action

    @property
    def d(self) -> int:
        """Total number of dimensions (state + action)."""
        return len(self.state) + len(self.action)

    @property
    def n_state(self) -> int:
        return len(self.state)

    @property
    def n_action_dims(self) -> int:
        return len(self.action)

    @property
    def shape(self) -> tuple[int, ...]:
        """Grid points per dimension."""
        return tuple(d.n for d in self.dims)

    @property
    def n_actions(self) -> int:
        """Number of points of the action grid."""
        return math.prod(d.n for d in self.action)

    def lows(self) -> np.ndarray:
        return self._lows.copy()

    def resolutions(self) -> np.ndarray:
        return self._res.copy()

    def grid_index(self, points: np.ndarray | Point,
                   first: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices of rows of coordinates for dimensions ``first, first + 1, ...``
        (snapped to the nearest grid point, clipped into the box), and which rows were
        clipped. A single row gives ``(k,)`` indices and a 0-d flag. A coordinate that is
        not finite is refused: NaN has no grid point, and an infinity is a broken input,
        not a far one."""
        x = np.asarray(points, dtype=np.float64)
        rows = np.atleast_2d(x)
        k = rows.shape[1]
        if first < 0 or first + k > self.d:
            raise ValueError(f"domain: dimensions {first}..{first + k - 1} are not among its "
                             f"{self.d}")
        finite = np.isfinite(rows)
        if not finite.all():
            r, j = np.argwhere(~finite)[0]
            raise coordinate_error(first + int(j), self.n_state, float(rows[r, j]))
        q = np.rint((rows - self._lows[first:first + k]) / self._res[first:first + k])
        top = self._top[first:first + k]
        clipped = np.any((q < 0) | (q > top), axis=1)
        idx = np.clip(q, 0, top).astype(np.int64)
        return (idx[0], clipped[0]) if x.ndim == 1 else (idx, clipped)

    def cell(self, coords: Sequence[float],
             first: int = 0) -> tuple[tuple[int, ...], bool]:
        """``grid_index`` of one point, in plain Python numbers: the grid indices of
        ``coords`` for dimensions ``first, first + 1, ...`` and whether it was clipped.
        The same indices (``round()`` and ``np.rint`` both round half to even) without
        numpy's cost per call, which on one point is most of a learning step's; a
        coordinate that is not finite is refused as ``grid_index`` refuses it."""
        k = len(coords)
        if first < 0 or first + k > self.d:
            raise ValueError(f"domain: dimensions {first}..{first + k - 1} are not among its "
                             f"{self.d}")
        out = []
        clipped = False
        lows, res, tops = self._lows_list, self._res_list, self._top_list
        for j in range(k):
            c = float(coords[j])
            if not math.isfinite(c):
                raise coordinate_error(first + j, self.n_state, c)
            q = round((c - lows[first + j]) / res[first + j])
            if q < 0:
                q, clipped = 0, True
            elif q > tops[first + j]:
                q, clipped = tops[first + j], True
            out.append(q)
        return tuple(out), clipped

    def index(self, point: Point) -> tuple[np.ndarray, bool]:
        """Grid indices of ``point`` (snapped, clipped into the box) and whether it was clipped."""
        x = np.asarray(point, dtype=np.float64)
        if x.shape != (self.d,):
            raise ValueError(f"domain: a point has {self.d} coordinates, got shape {x.shape}")
        idx, clipped = self.grid_index(x)
        return idx, bool(clipped)

    def state_index(self, state: Point) -> tuple[np.ndarray, bool]:
        """Grid indices of a state (snapped, clipped into the box) and whether it was clipped."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (self.n_state,):
            raise ValueError(f"domain: a state has {self.n_state} coordinates, got {s.shape[0]}")
        idx, clipped = self.grid_index(s)
        return idx, bool(clipped)

    def coords(self, index: Sequence[int]) -> tuple[float, ...]:
        """The coordinates of a grid index vector."""
        return tuple(dim.coord(int(k)) for dim, k in zip(self.dims, index, strict=True))

    def action_index(self, action_grid_index: Sequence[int] | np.ndarray) -> int:
        """Flat index of an action (C order: the first action dimension varies slowest)."""
        return int(np.ravel_multi_index(tuple(int(k) for k in action_grid_index),
                                        tuple(d.n for d in self.action)))

    def action_point(self, flat: int) -> tuple[float, ...]:
        """The action coordinates of flat action index ``flat``."""
        flat = int(flat)
        point = self._action_points.get(flat)
        if point is None:  # once per action: on-line protocols ask on every step
            ks = np.unravel_index(flat, tuple(d.n for d in self.action))
            point = tuple(dim.coord(int(k)) for dim, k in zip(self.action, ks, strict=True))
            self._action_points[flat] = point
        return point

    def action_grid(self) -> np.ndarray:
        """All action points, ``(n_actions, n_action_dims)``, in flat-index order."""
        grids = np.meshgrid(*(d.grid() for d in self.action), indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)

    def __repr__(self) -> str:
        return f"Domain(state={list(self.state)!r}, action={list(self.action)!r})"
