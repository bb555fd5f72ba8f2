"""The learning agent's settings (``agent.*``): step size, discount, experience budget and
how on-line protocols explore (uniform random actions, or epsilon-greedy with a schedule).

Q-learning itself (Watkins 1989; thesis 2.2) lives in each approximator's ``learn``; the
protocols decide where experiences come from and use an :class:`Explorer` wherever they
follow the agent's own choices on-line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from mpq_cli.approx.base import Approximator
from mpq_cli.constraints import Constraint, Interval, Options, check
from mpq_cli.domain import Point

__all__ = ["AgentConfig", "ExplorationConfig", "Explorer"]

EXPLORATION_KINDS = ("uniform", "epsilon_greedy")


@dataclass
class ExplorationConfig:
    """How an on-line protocol picks actions (``agent.exploration.*``)."""

    kind: str = "epsilon_greedy"
    """"uniform": every action uniformly at random; "epsilon_greedy": a random action with
    probability epsilon, else the greedy one (ties: lowest index)."""
    epsilon: float = 0.1
    """The exploration probability at the first experience."""
    epsilon_end: float | None = None
    """The probability after ``decay_experiences`` experiences (linear in between);
    None keeps ``epsilon`` throughout."""
    decay_experiences: int = 0
    """Experiences over which epsilon moves linearly to ``epsilon_end`` (0: no schedule)."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "kind": Options(EXPLORATION_KINDS), "epsilon": Interval(float, 0, 1),
        "epsilon_end": Interval(float, 0, 1, none=True),
        "decay_experiences": Interval(int, 0)}

    def __post_init__(self) -> None:
        check(self)

    def unread(self) -> dict[str, str]:
        """The exploration settings these leave unread, each with what reads it."""
        key = "agent.exploration"
        if self.kind == "uniform":
            return {f"{key}.{k}": "read only with agent.exploration.kind=epsilon_greedy "
                                  "(this run: uniform)"
                    for k in ("epsilon", "epsilon_end", "decay_experiences")}
        if self.epsilon_end is None:
            return {f"{key}.decay_experiences": "read only with an agent.exploration.epsilon_end"}
        if self.decay_experiences == 0:
            return {f"{key}.epsilon_end": "read only with agent.exploration.decay_experiences "
                                          "above 0 (this run: 0, no schedule)"}
        return {}


@dataclass
class AgentConfig:
    """The learner's settings shared by every protocol (``agent.*``)."""

    alpha: float = 0.5
    """Step size of the Q-learning update, in (0, 1] (unused by LSPI)."""
    gamma: float = 0.7
    """Discount rate, in [0, 1]; below 1 where no episode ends (the seller, the worm)."""
    experiences: int | None = None
    """The budget: learning experiences to feed, at least 1, the one key that sets it. None
    uses the protocol's own (seller 10,800, pendulum a 10,800 budget in rounds or LSPI's
    thesis count with ``protocol.thesis_experiences``, worm 25,000 steps, grid world 2,000,
    gymnasium 20,000), or a batch learner's whole batches."""
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    """Action choice in on-line protocols (worm, gridworld, gym, seller sampling=online)."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "alpha": Interval(float, 0, 1, closed="right"), "gamma": Interval(float, 0, 1),
        # a run of no experiences judges the initial Q, not a learner: every problem refuses it
        "experiences": Interval(int, 1, none=True)}

    def __post_init__(self) -> None:
        check(self)
        if isinstance(self.exploration, dict):  # built from plain data
            self.exploration = ExplorationConfig(**self.exploration)


class Explorer:
    """Chooses actions for an on-line protocol under an :class:`ExplorationConfig`."""

    def __init__(self, cfg: ExplorationConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng

    def epsilon(self, index: int) -> float:
        """The exploration probability at experience ``index`` (0-based)."""
        c = self.cfg
        if c.kind == "uniform":
            return 1.0
        if c.epsilon_end is None or c.decay_experiences == 0:
            return c.epsilon
        f = min(1.0, index / c.decay_experiences)
        return c.epsilon + f * (c.epsilon_end - c.epsilon)

    def choose(self, approx: Approximator, state: Point, index: int) -> int:
        """An action index for ``state`` at experience ``index``: random with probability
        ``epsilon(index)``, else the approximator's greedy action."""
        dom = approx.domain
        eps = self.epsilon(index)
        # the random draw happens even when eps is 0 or 1, so a schedule never shifts the stream
        if self.rng.random() < eps:
            return int(self.rng.integers(dom.n_actions))
        return approx.greedy_index(state)
