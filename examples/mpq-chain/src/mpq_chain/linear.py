"""``approx=linear``: linear Q-learning with one-hot or RBF features, and its registration,
in one file.

Q(s, a) = w_a . phi(s), one weight vector per action of the domain's action grid, learned by
semi-gradient Q-learning (Watkins 1989 with a linear function, Sutton and Barto 2018,
section 10.1): ``w_a += alpha * (r + gamma max_b w_b . phi(s') - w_a . phi(s)) phi(s)``.
The features ``phi`` are one-hot over the state grid (a table, exactly) or Gaussian radial
basis functions at ``centres`` points per state dimension plus a constant.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from mpq_cli import (
    Approximator,
    ApproxSpec,
    Domain,
    Interval,
    LogFields,
    Options,
    Update,
    check,
)

__all__ = ["COMPONENT", "LinearConfig", "LinearQ"]


@dataclass
class LinearConfig:
    """Settings of linear Q (``approx.*`` for ``approx=linear``)."""

    features: str = "onehot"
    """"onehot": one feature per point of the state grid (the table, exactly); "rbf":
    Gaussian radial basis functions on a grid of centres, plus a constant."""
    centres: int = 5
    """With "rbf": centres per state dimension, evenly from its low to its high."""
    width: float = 1.0
    """With "rbf": each Gaussian's standard deviation, in spacings between centres."""

    constraints: ClassVar[dict[str, Any]] = {
        "features": Options(("onehot", "rbf")), "centres": Interval(int, 2),
        "width": Interval(float, 0, closed="neither")}

    def __post_init__(self) -> None:
        check(self)

    def unread(self) -> dict[str, str]:
        """With one-hot features, the RBF settings are not read."""
        if self.features == "rbf":
            return {}
        why = "read only with approx.features=rbf"
        return {"approx.centres": why, "approx.width": why}


class LinearQ(Approximator):
    """Linear Q over ``domain``'s states, one weight vector per action of its grid."""

    held = "weights"
    in_hand = 1

    def __init__(self, domain: Domain, config: LinearConfig | None = None,
                 alpha: float = 0.5, gamma: float = 0.9) -> None:
        self.domain = domain
        self.config = config if config is not None else LinearConfig()
        self.alpha, self.gamma = float(alpha), float(gamma)
        dims = domain.state
        if self.config.features == "onehot":
            self._n = math.prod(d.n for d in dims)
        else:
            axes = [np.linspace(d.low, d.high, self.config.centres) for d in dims]
            self._centres = np.array(list(itertools.product(*axes)))
            spacing = np.array([(d.high - d.low) / (self.config.centres - 1) or 1.0
                                for d in dims])
            self._sigma = self.config.width * spacing
            self._n = len(self._centres) + 1
        self.w = np.zeros((domain.n_actions, self._n))

    def features(self, state: Any) -> np.ndarray:
        """phi(state), ``(features,)``."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(s)):
            raise ValueError(f"state must be finite, got {s.tolist()}")
        if self.config.features == "onehot":  # the state's grid point (clipped to the grid)
            idx, _ = self.domain.cell(s.tolist())
            phi = np.zeros(self._n)
            phi[np.ravel_multi_index(idx, tuple(d.n for d in self.domain.state))] = 1.0
            return phi
        z = (s - self._centres) / self._sigma
        return np.append(np.exp(-0.5 * np.sum(z * z, axis=1)), 1.0)

    def _q(self, state: Any) -> np.ndarray:
        return self.w @ self.features(state)

    def _action(self, action: Any) -> int:
        """The flat index of an action given as its coordinates."""
        coords = np.asarray(action, dtype=np.float64).reshape(-1).tolist()
        idx, _ = self.domain.cell(coords, self.domain.n_state)
        return self.domain.action_index(idx)

    def value(self, state: Any, action: Any) -> float:
        return float(self.w[self._action(action)] @ self.features(state))

    def greedy(self, state: Any) -> tuple[tuple[float, ...], float]:
        q = self._q(state)
        best = int(np.argmax(q))  # the first maximum: ties go to the lowest index
        return self.domain.action_point(best), float(q[best])

    def greedy_index(self, state: Any) -> int:
        return int(np.argmax(self._q(state)))

    def learn(self, state: Any, action: Any, reward: float, next_state: Any,
              terminal: bool) -> Update:
        if not math.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward}")
        phi = self.features(state)
        a = self._action(action)
        future = 0.0 if terminal else self.gamma * float(np.max(self._q(next_state)))
        delta = self.alpha * (float(reward) + future - float(self.w[a] @ phi))
        self.w[a] += delta * phi
        return Update(delta, True)

    @property
    def tuples(self) -> int:
        """The weights plus the experience in hand."""
        return int(self.w.size) + 1

    def snapshot(self) -> dict[str, Any]:
        return {"approx": "linear", "config": asdict(self.config), "tuples": self.tuples,
                "features": self.config.features, "weights": self.w.reshape(-1).tolist()}


COMPONENT = ApproxSpec(
    name="linear", config=LinearConfig, make=LinearQ, label="linear Q", colour="tab:brown",
    snapshot=LogFields(properties={
        "features": {"type": "string", "enum": ["onehot", "rbf"],
                     "description": "the features (approx.features)"},
        "weights": {"type": "array", "items": {"type": ["number", "null"]},
                    "description": "the weights, action by action"},
    }, required=("features", "weights")))
"""``approx=linear``: its registration, found through the ``mpq.components`` entry point."""
