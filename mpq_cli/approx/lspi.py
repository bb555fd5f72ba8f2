"""Least-Squares Policy Iteration (Lagoudakis and Parr, "Least-Squares Policy Iteration",
JMLR 4, 2003): LSTDQ evaluates a policy from a fixed batch of samples with a linear
architecture ``Q(s, a) = phi(s, a) . w``, and policy iteration repeats it on the greedy
policy of the last weights until ``||w_new - w_old||_2 < epsilon``.

``phi(s, a)`` is the ``k`` basis features of ``s`` placed in block ``a`` of an
``n_actions * k`` vector (zeros elsewhere), so ``w`` is laid out action by action. For the
policy ``pi`` LSTDQ solves ``A w = b`` with

    A = sum_i phi(s_i, a_i) (phi(s_i, a_i) - gamma phi(s'_i, pi(s'_i)))^T
    b = sum_i phi(s_i, a_i) r_i

and a terminal ``s'`` contributes no future term. Everything is vectorised over samples:
features are computed once per fit, and ``A`` is assembled block by block with matrix
products (Python loops only run over actions and action pairs).
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from mpq_cli.approx.base import (
    Approximator,
    Block,
    Update,
    check_memory,
    gigabytes,
)
from mpq_cli.constraints import (
    UNIT,
    Constraint,
    FieldError,
    Interval,
    Options,
    check,
    check_value,
)
from mpq_cli.domain import Domain, Point, check_experiences, coordinate_error
from mpq_cli.logfields import BOOL, COUNT, NUM, VEC, LogFields, obj
from mpq_cli.registry import ApproxSpec

log = logging.getLogger(__name__)

# np.linalg.lstsq on the (k, k) LSTDQ matrix holds A, its copy and the SVD's workspace
_LSTDQ_MATRICES = 3
# above this a fit is slow enough (minutes) to say so before the run
_LSTDQ_WARN_BYTES = 256 * 2**20


def lstdq_bytes(features: int) -> int:
    """Memory an LSTDQ solve on ``features`` features needs (float64 matrices)."""
    return _LSTDQ_MATRICES * 8 * features * features



__all__ = [
    "LSPI",
    "Basis",
    "LSPIApproximator",
    "LSPIConfig",
    "PolynomialBasis",
    "RBFBasis",
    "TabularBasis",
    "pendulum_basis",
    "polynomial_basis",
    "rbf_grid_basis",
    "tabular_basis",
]

# Rows per chunk when computing features, so temporaries stay small on millions of samples.
_CHUNK = 1 << 17


# --------------------------------------------------------------------------- basis functions


class Basis(ABC):
    """``k`` features of a state, the same for every action (LSPI puts them in block ``a``)."""

    k: int
    """Features per action."""

    @abstractmethod
    def features(self, states: np.ndarray) -> np.ndarray:
        """``(n, ds)`` states -> ``(n, k)`` features (vectorised)."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description (for snapshots)."""

    def _states(self, states: np.ndarray, ds: int) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.ndim == 1:
            s = s.reshape(-1, ds) if ds > 1 else s.reshape(-1, 1)
        if s.ndim != 2 or s.shape[1] != ds:
            raise ValueError(f"basis: states must be (n, {ds}), got shape {np.shape(states)}")
        return s


class RBFBasis(Basis):
    """A constant 1 plus Gaussian RBFs ``exp(-||s - mu||^2 / (2 sigma^2))``."""

    def __init__(self, centres: np.ndarray, sigma: float) -> None:
        c = np.asarray(centres, dtype=np.float64)
        if c.ndim != 2 or c.shape[0] < 1:
            raise ValueError(f"centres must be a non-empty (m, ds) array, got shape {c.shape}")
        sigma = float(sigma)
        if not (sigma > 0 and math.isfinite(sigma)):
            raise ValueError(f"sigma must be positive and finite, got {sigma}")
        self.centres = c
        self.sigma = sigma
        self.k = 1 + c.shape[0]

    def features(self, states: np.ndarray) -> np.ndarray:
        s = self._states(states, self.centres.shape[1])
        out = np.empty((s.shape[0], self.k))
        out[:, 0] = 1.0
        for i in range(0, s.shape[0], _CHUNK):
            d = s[i:i + _CHUNK, None, :] - self.centres[None, :, :]
            out[i:i + _CHUNK, 1:] = np.exp(np.einsum("nmd,nmd->nm", d, d)
                                           / (-2.0 * self.sigma ** 2))
        return out

    def describe(self) -> dict[str, Any]:
        return {"kind": "rbf", "k": self.k, "sigma": self.sigma,
                "centres": self.centres.tolist()}


class PolynomialBasis(Basis):
    """A constant 1 plus ``s_j ** p`` for each dimension ``j`` and ``p = 1 .. degree``."""

    def __init__(self, degree: int, n_dims: int) -> None:
        if int(degree) != degree or degree < 1:
            raise ValueError(f"degree must be an integer >= 1, got {degree}")
        if int(n_dims) != n_dims or n_dims < 1:
            raise ValueError(f"n_dims must be an integer >= 1, got {n_dims}")
        self.degree = int(degree)
        self.n_dims = int(n_dims)
        self.k = 1 + self.degree * self.n_dims

    def features(self, states: np.ndarray) -> np.ndarray:
        s = self._states(states, self.n_dims)
        powers = np.arange(1, self.degree + 1)
        # (n, ds, degree) -> (n, ds * degree): dimension 0's powers, then dimension 1's, ...
        poly = (s[:, :, None] ** powers[None, None, :]).reshape(s.shape[0], -1)
        return np.concatenate([np.ones((s.shape[0], 1)), poly], axis=1)

    def describe(self) -> dict[str, Any]:
        return {"kind": "polynomial", "k": self.k, "degree": self.degree,
                "n_dims": self.n_dims}


class TabularBasis(Basis):
    """One-hot on an integer state index ``0 .. n_states - 1`` (LSPI then is exact policy
    iteration on the sampled model)."""

    def __init__(self, n_states: int) -> None:
        if int(n_states) != n_states or n_states < 1:
            raise ValueError(f"n_states must be an integer >= 1, got {n_states}")
        self.k = int(n_states)

    def features(self, states: np.ndarray) -> np.ndarray:
        s = self._states(states, 1)[:, 0]
        idx = np.rint(s).astype(np.int64)
        if np.any(idx != s) or np.any(idx < 0) or np.any(idx >= self.k):
            raise ValueError(f"tabular basis: states must be integers in [0, {self.k})")
        out = np.zeros((s.shape[0], self.k))
        out[np.arange(s.shape[0]), idx] = 1.0
        return out

    def describe(self) -> dict[str, Any]:
        return {"kind": "tabular", "k": self.k}


class GridTabularBasis(TabularBasis):
    """One-hot on the grid index of a one-dimensional state grid ``low + k * resolution``."""

    def __init__(self, low: float, resolution: float, n_states: int) -> None:
        super().__init__(n_states)
        self.low = float(low)
        self.resolution = float(resolution)

    def features(self, states: np.ndarray) -> np.ndarray:
        s = self._states(states, 1)
        return super().features(np.rint((s - self.low) / self.resolution))

    def describe(self) -> dict[str, Any]:
        return {"kind": "tabular", "k": self.k, "low": self.low,
                "resolution": self.resolution}


def rbf_grid_basis(centres: Sequence[Sequence[float]], sigma: float = 1.0) -> RBFBasis:
    """A constant plus RBFs centred on the grid ``centres[0] x centres[1] x ...`` (the first
    dimension varies slowest)."""
    axes = [np.asarray(c, dtype=np.float64).reshape(-1) for c in centres]
    if not axes or any(a.size == 0 for a in axes):
        raise ValueError("centres must give at least one centre for each dimension")
    grids = np.meshgrid(*axes, indexing="ij")
    return RBFBasis(np.stack([g.ravel() for g in grids], axis=1), sigma)


def pendulum_basis() -> RBFBasis:
    """Lagoudakis and Parr's inverted-pendulum basis: a constant plus 9 Gaussian RBFs with
    sigma = 1 on {-pi/4, 0, pi/4} x {-1, 0, 1} over (angle, angular velocity); k = 10."""
    q = math.pi / 4
    return rbf_grid_basis([[-q, 0.0, q], [-1.0, 0.0, 1.0]], sigma=1.0)


def polynomial_basis(degree: int, n_dims: int = 2) -> PolynomialBasis:
    """A constant plus per-dimension powers ``1 .. degree``; k = 1 + degree * n_dims."""
    return PolynomialBasis(degree, n_dims)


def tabular_basis(n_states: int) -> TabularBasis:
    """One-hot features of an integer state index (for tests and small discrete MDPs)."""
    return TabularBasis(n_states)


# --------------------------------------------------------------------------- LSTDQ / LSPI


_EPSILON = Interval(float, 0, closed="neither")
_ITERATIONS = Interval(int, 1)


class LSPI:
    """Least-Squares Policy Iteration (Lagoudakis and Parr 2003) with per-action blocks.

    ``A w = b`` is solved with ``np.linalg.lstsq``: exact when ``A`` is non-singular, and the
    minimum-norm solution when it is not (e.g. an action never sampled, whose block of
    weights then stays 0), so no ridge term is ever added.
    """

    def __init__(self, basis: Basis, n_actions: int, gamma: float = 0.95,
                 epsilon: float = 1e-2, max_iterations: int = 20) -> None:
        if int(n_actions) != n_actions or n_actions < 1:
            raise ValueError(f"n_actions must be an integer >= 1, got {n_actions}")
        self.basis = basis
        self.n_actions = int(n_actions)
        self.gamma = float(check_value("gamma", gamma, UNIT))
        self.epsilon = float(check_value("epsilon", epsilon, _EPSILON))
        self.max_iterations = int(check_value("max_iterations", max_iterations, _ITERATIONS))
        self.k = int(basis.k)
        self.weights = np.zeros(self.n_actions * self.k)
        self.iterations = 0
        """Policy-iteration steps (LSTDQ solves) done by the last ``fit``."""
        self.converged = False
        """Whether the last ``fit`` stopped on ``||w_new - w_old|| < epsilon``."""

    # -- look-ups
    def q_values(self, states: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """``(n, n_actions)`` Q-values of ``(n, ds)`` states."""
        return self._q(self.basis.features(states), weights)

    def _q(self, phi: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        w = self.weights if weights is None else np.asarray(weights, dtype=np.float64)
        return phi @ w.reshape(self.n_actions, self.k).T

    def greedy(self, state: Point) -> int:
        """The greedy action index of one state (ties go to the lowest index)."""
        return int(np.argmax(self.q_values(np.asarray(state, dtype=np.float64)
                                           .reshape(1, -1))[0]))

    def value(self, state: Point, action: int) -> float:
        """Q(state, action index)."""
        return float(self.q_values(np.asarray(state, dtype=np.float64).reshape(1, -1))
                     [0, int(action)])

    # -- learning
    def _prepare(self, states, actions, rewards, next_states, terminals):
        phi = self.basis.features(states)
        n = phi.shape[0]
        phi_next = self.basis.features(next_states)
        if phi_next.shape[0] != n:
            raise ValueError(f"next_states has {phi_next.shape[0]} rows, states has {n}")
        a = np.asarray(actions).reshape(-1)
        r = np.asarray(rewards, dtype=np.float64).reshape(-1)
        t = np.asarray(terminals, dtype=bool).reshape(-1)
        for name, arr in (("actions", a), ("rewards", r), ("terminals", t)):
            if arr.shape[0] != n:
                raise ValueError(f"{name} has {arr.shape[0]} entries, states has {n}")
        ai = np.rint(a).astype(np.int64)
        if np.any(ai != a) or np.any(ai < 0) or np.any(ai >= self.n_actions):
            raise ValueError(f"actions must be integer indices in [0, {self.n_actions})")
        discount = np.where(t, 0.0, self.gamma)
        return phi, ai, r, phi_next, discount

    def lstdq_features(self, phi: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                       phi_next: np.ndarray, discount: np.ndarray,
                       next_actions: np.ndarray) -> np.ndarray:
        """LSTDQ on precomputed features: ``discount`` is ``gamma`` (0 at terminal ``s'``),
        ``next_actions`` is ``pi(s')``. Returns the weights of Q^pi."""
        nA, k = self.n_actions, self.k
        A = np.zeros((nA * k, nA * k))
        b = np.zeros(nA * k)
        for a in range(nA):
            rows = np.flatnonzero(actions == a)
            if rows.size == 0:
                continue
            blk = slice(a * k, (a + 1) * k)
            P = phi[rows]
            A[blk, blk] += P.T @ P
            b[blk] = P.T @ rewards[rows]
            D = phi_next[rows] * discount[rows, None]
            na = next_actions[rows]
            for c in range(nA):
                m = na == c
                if m.any():
                    A[blk, c * k:(c + 1) * k] -= P[m].T @ D[m]
        return np.linalg.lstsq(A, b, rcond=None)[0]

    def lstdq(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
              next_states: np.ndarray, terminals: np.ndarray,
              weights: np.ndarray | None = None,
              next_actions: np.ndarray | None = None) -> np.ndarray:
        """One LSTDQ solve for the policy greedy on ``weights`` (default: ``self.weights``),
        or for the explicit ``next_actions`` = pi(s') when given. Does not change ``self``."""
        phi, a, r, phi_next, discount = self._prepare(states, actions, rewards,
                                                      next_states, terminals)
        if next_actions is None:
            na = np.argmax(self._q(phi_next, weights), axis=1)
        else:
            na = np.asarray(next_actions, dtype=np.int64).reshape(-1)
        return self.lstdq_features(phi, a, r, phi_next, discount, na)

    def fit(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
            next_states: np.ndarray, terminals: np.ndarray) -> np.ndarray:
        """Policy iteration from zero weights; returns (and keeps) the final weights."""
        phi, a, r, phi_next, discount = self._prepare(states, actions, rewards,
                                                      next_states, terminals)
        w = np.zeros(self.n_actions * self.k)
        self.iterations = 0
        self.converged = False
        while self.iterations < self.max_iterations:
            na = np.argmax(self._q(phi_next, w), axis=1)
            w_new = self.lstdq_features(phi, a, r, phi_next, discount, na)
            self.iterations += 1
            done = float(np.linalg.norm(w_new - w)) < self.epsilon
            w = w_new
            if done:
                self.converged = True
                break
        self.weights = w
        return w


# --------------------------------------------------------------------------- approximator


@dataclass
class LSPIConfig:
    """Settings of the LSPI approximator (``approx=lspi``)."""

    basis: str = "pendulum"
    """Basis functions: "pendulum" (Lagoudakis and Parr's constant + 3x3 Gaussian RBFs, needs
    a 2-D state), "rbf" (a constant + an RBF grid), "polynomial", or "tabular" (one-hot on
    the grid index of a single state dimension: exact policy iteration on the samples)."""
    # OmegaConf rejects an int inside a typed nested list (``[[-3, 3]]`` as list[list[float]]),
    # so the field takes any list and the basis checks the numbers
    rbf_centres: list[Any] | None = None
    """"rbf": the centres along each state dimension; None spreads ``rbf_per_dim`` evenly
    over each state dimension's range."""
    rbf_per_dim: int = 3
    """"rbf": centres per state dimension when ``rbf_centres`` is None."""
    rbf_sigma: float = 1.0
    """"rbf": the Gaussian width, in state units."""
    degree: int = 2
    """"polynomial": the highest power of each state coordinate."""
    epsilon: float = 1e-2
    """Stop when ||w_new - w_old||_2 < epsilon."""
    max_iterations: int = 20
    """Most policy-iteration steps per ``finish``."""
    max_samples: int = 0
    """Most samples stored (the oldest are dropped beyond it); 0 keeps them all."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "basis": Options(("pendulum", "rbf", "polynomial", "tabular")),
        "rbf_per_dim": Interval(int, 1), "rbf_sigma": Interval(float, 0, closed="neither"),
        "degree": Interval(int, 1), "epsilon": _EPSILON, "max_iterations": _ITERATIONS,
        "max_samples": Interval(int, 0)}

    def __post_init__(self) -> None:
        check(self)

    def unread(self) -> dict[str, str]:
        """The run's settings LSPI leaves unread (see ``ProtocolConfig.unread``)."""
        out = {"agent.alpha": "approx=lspi solves for its weights and takes no step size"}
        for key, basis in (("rbf_centres", "rbf"), ("rbf_per_dim", "rbf"), ("rbf_sigma", "rbf"),
                           ("degree", "polynomial")):
            if self.basis != basis:
                out[f"approx.{key}"] = (f"read only with approx.basis={basis} "
                                        f"(this run: {self.basis})")
        return out


def make_basis(domain: Domain, cfg: LSPIConfig) -> Basis:
    """The basis ``cfg`` names, for ``domain``'s state dimensions."""
    ds = domain.n_state
    if cfg.basis == "pendulum":
        if ds != 2:
            raise FieldError("basis", f"'pendulum' needs 2 state dimensions, the domain has {ds}")
        return pendulum_basis()
    if cfg.basis == "tabular":
        if ds != 1:
            raise FieldError("basis", f"'tabular' needs 1 state dimension, the domain has {ds}")
        d = domain.state[0]
        return GridTabularBasis(d.low, d.resolution, d.n)
    if cfg.basis == "rbf":
        if cfg.rbf_centres is not None:
            if len(cfg.rbf_centres) != ds:
                raise FieldError("rbf_centres", f"must list centres for {ds} state dimensions, "
                                                f"got {len(cfg.rbf_centres)}")
            centres = cfg.rbf_centres
        else:
            centres = [np.linspace(d.low, d.high, cfg.rbf_per_dim).tolist()
                       for d in domain.state]
        return rbf_grid_basis(centres, cfg.rbf_sigma)
    return polynomial_basis(cfg.degree, ds)


class LSPIApproximator(Approximator):
    """LSPI (Lagoudakis and Parr 2003) on the approximator interface: ``learn`` stores each
    sample, ``finish`` runs policy iteration on all stored samples from zero weights."""

    held = "weights and stored samples"

    def __init__(self, domain: Domain, config: LSPIConfig | None = None,
                 gamma: float = 0.95) -> None:
        cfg = config if config is not None else LSPIConfig()
        self.domain = domain
        self.config = cfg
        self.gamma = float(check_value("gamma", gamma, UNIT))
        self.basis = make_basis(domain, cfg)
        features = domain.n_actions * int(self.basis.k)
        need = lstdq_bytes(features)
        check_memory("basis", f"basis {cfg.basis!r} makes an LSTDQ system of {features:,} "
                     f"features ({self.basis.k} per action x {domain.n_actions} actions) that",
                     need,
                     "choose a smaller basis")
        if need > _LSTDQ_WARN_BYTES:
            log.warning("LSPI: the LSTDQ system has %s features and needs about %s; each "
                        "policy-iteration step solves it (slow)", f"{features:,}",
                        gigabytes(need))
        self.lspi = LSPI(self.basis, domain.n_actions, gamma=self.gamma,
                         epsilon=cfg.epsilon, max_iterations=cfg.max_iterations)
        # samples in growing arrays (a ring of max_samples rows when that is set): a
        # million samples are ~50 MB here, against ~1 GB as Python tuples of arrays
        self._cap = int(cfg.max_samples) or 1024
        self._ring = bool(cfg.max_samples)
        self._n = 0  # samples stored
        self._next = 0  # the row the next sample goes to
        self._s = np.empty((self._cap, domain.n_state))
        self._a = np.empty(self._cap, dtype=np.int64)
        self._r = np.empty(self._cap)
        self._s2 = np.empty((self._cap, domain.n_state))
        self._t = np.empty(self._cap, dtype=np.bool_)
        one = domain.n_action_dims == 1
        self._a_low = float(domain.action[0].low) if one else 0.0
        self._a_res = float(domain.action[0].resolution) if one else 1.0
        self._a_top = domain.action[0].n - 1 if one else 0
        self._ns = domain.n_state
        self.clipped = 0
        """Actions given outside the action box (clipped into it)."""

    def _state(self, v: Point, what: str = "a state") -> np.ndarray:
        s = np.asarray(v, dtype=np.float64).reshape(-1)
        if s.shape[0] != self._ns:
            raise ValueError(f"{what} has {self._ns} coordinates, got {s.shape[0]}")
        return s

    def action_index(self, action: Point) -> int:
        """Flat index of the action grid point nearest ``action`` (clipped into the box)."""
        if self.domain.n_action_dims == 1 and len(action) == 1:
            # one action dimension (every thesis problem): plain floats, as grid_index rounds
            c = float(action[0])
            if not math.isfinite(c):
                raise coordinate_error(self._ns, self._ns, c)
            k = round((c - self._a_low) / self._a_res)
            if k < 0 or k > self._a_top:
                self.clipped += 1
                k = min(max(k, 0), self._a_top)
            return int(k)
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape[0] != self.domain.n_action_dims:
            raise ValueError(f"an action has {self.domain.n_action_dims} coordinates, "
                             f"got {a.shape[0]}")
        idx, clipped = self.domain.grid_index(a, self.domain.n_state)
        self.clipped += int(clipped)
        return self.domain.action_index(idx)

    def value(self, state: Point, action: Point) -> float:
        return self.lspi.value(self._state(state), self.action_index(action))

    def greedy(self, state: Point) -> tuple[tuple[float, ...], float]:
        q = self.lspi.q_values(self._state(state).reshape(1, -1))[0]
        i = int(np.argmax(q))
        return self.domain.action_point(i), float(q[i])

    def greedy_index(self, state: Point) -> int:
        return int(np.argmax(self.lspi.q_values(self._state(state).reshape(1, -1))[0]))

    def learn(self, state: Point, action: Point, reward: float,
              next_state: Point, terminal: bool) -> Update:
        s, s2 = self._state(state), self._state(next_state, "a next state")
        check_experiences(s[None, :], np.zeros((1, 0)), np.array([float(reward)]),
                          s2[None, :], np.array([terminal]))  # before the clip count moves
        a = self.action_index(action)
        i = self._free_row()
        self._s[i], self._a[i], self._r[i] = s, a, float(reward)
        self._s2[i], self._t[i] = s2, bool(terminal)
        self._next += 1
        self._n = min(self._n + 1, self._cap) if self._ring else self._next
        return Update(0.0, False)

    def learn_block(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                    next_states: np.ndarray, terminals: np.ndarray) -> Block:
        """``learn`` over rows, stored a slice at a time: the same samples, clip count and
        ``tuples`` after each row."""
        n = len(rewards)
        if n == 0:
            return Block(np.zeros(0), np.zeros(0, dtype=np.bool_), np.zeros(0, dtype=np.int64))
        s = np.asarray(states, dtype=np.float64).reshape(n, -1)
        s2 = np.asarray(next_states, dtype=np.float64).reshape(n, -1)
        for what, v in (("a state", s), ("a next state", s2)):
            if v.shape[1] != self._ns:
                raise ValueError(f"{what} has {self._ns} coordinates, got {v.shape[1]}")
        a = self._action_indices(np.asarray(actions, dtype=np.float64).reshape(n, -1))
        r = np.asarray(rewards, dtype=np.float64).reshape(n)
        t = np.asarray(terminals, dtype=np.bool_).reshape(n)
        check_experiences(s, np.zeros((n, 0)), r, s2, t)  # actions are checked as indices
        tuples = np.empty(n, dtype=np.int64)
        done = 0
        while done < n:
            i = self._free_row()
            m = min(n - done, self._cap - i)
            rows = slice(done, done + m)
            self._s[i:i + m], self._a[i:i + m], self._r[i:i + m] = s[rows], a[rows], r[rows]
            self._s2[i:i + m], self._t[i:i + m] = s2[rows], t[rows]
            self._next += m
            counts = self._n + np.arange(1, m + 1)
            if self._ring:
                counts = np.minimum(counts, self._cap)
            tuples[rows] = int(self.lspi.weights.size) + counts
            self._n = int(counts[-1])
            done += m
        return Block(np.zeros(n), np.zeros(n, dtype=np.bool_), tuples)

    def _action_indices(self, actions: np.ndarray) -> np.ndarray:
        """``action_index`` of each row, at once where there is one action dimension."""
        c = actions[:, 0]
        if actions.shape[1] != 1 or self.domain.n_action_dims != 1 or not np.isfinite(c).all():
            return np.array([self.action_index(row) for row in actions], dtype=np.int64)
        k = np.rint((c - self._a_low) / self._a_res)  # np.rint and round() both go to even
        outside = (k < 0) | (k > self._a_top)
        self.clipped += int(np.count_nonzero(outside))
        return np.clip(k, 0, self._a_top).astype(np.int64)

    def _free_row(self) -> int:
        """The row the next sample goes to, wrapping the ring or growing the arrays when
        they are full."""
        if self._next == self._cap:
            if self._ring:
                self._next = 0
            else:
                self._grow()
        return self._next

    def _grow(self) -> None:
        self._cap *= 2
        for name in ("_s", "_a", "_r", "_s2", "_t"):
            old = getattr(self, name)
            new = np.empty((self._cap, *old.shape[1:]), dtype=old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)

    def finish(self) -> None:
        n = self._n
        if n == 0:
            return
        self.lspi.fit(self._s[:n], self._a[:n], self._r[:n], self._s2[:n], self._t[:n])

    @property
    def n_samples(self) -> int:
        return self._n

    @property
    def tuples(self) -> int:
        """Weights plus stored samples (D15)."""
        return int(self.lspi.weights.size) + self.n_samples

    def snapshot(self) -> dict[str, Any]:
        return {
            "approx": "lspi",
            "config": asdict(self.config),
            "basis": self.basis.describe(),
            "weights": [float(x) for x in self.lspi.weights],
            "iterations": int(self.lspi.iterations),
            "converged": bool(self.lspi.converged),
            "n_samples": self.n_samples,
            "tuples": self.tuples,
        }


def make_lspi(domain: Domain, config: LSPIConfig, alpha: float,
              gamma: float) -> LSPIApproximator:
    """The registry's factory: LSPI solves for its weights, so it takes no step size
    (``alpha`` is unused)."""
    return LSPIApproximator(domain, config, gamma=gamma)


_BASIS = obj({"kind": {"type": "string", "enum": ["rbf", "polynomial", "tabular"]},
              "k": COUNT, "sigma": NUM, "centres": {"type": "array", "items": VEC},
              "degree": COUNT, "n_dims": COUNT, "low": NUM, "resolution": NUM},
             ["kind", "k"], "LSPI's basis: sigma and centres (rbf), degree and n_dims "
             "(polynomial), low and resolution (tabular on a grid)")

COMPONENT = ApproxSpec(
    name="lspi", config=LSPIConfig, make=make_lspi, label="LSPI", colour="tab:red",
    snapshot=LogFields(properties={
        "basis": _BASIS,
        "weights": {**VEC, "description": "the weights"},
        "iterations": {**COUNT, "description": "policy iterations of the last fit"},
        "converged": {**BOOL, "description": "whether the last fit converged"},
        "n_samples": {**COUNT, "description": "samples stored"},
    }, required=("basis", "weights", "iterations", "converged", "n_samples")))
"""``approx=lspi``: its registration (mpq_cli.registry)."""
