"""``env=chain``: the chain walk, with its protocol and its registration, in one file.

The n-state chain of Koller and Parr (2000), as Lagoudakis and Parr's LSPI paper (JMLR
2003, section 9.1) runs it: a walk along states 0 .. n-1 with two actions, left and right,
each of which moves one state that way with probability ``success`` and the other way
otherwise (the ends hold the walker in). Reaching a rewarded state pays 1, and the task never
ends. The model is known, so the optimal values are too: value iteration gives Q*, and the
greedy policy's own values follow from one linear solve. The evaluation compares both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mpq_cli import (
    Approximator,
    Dim,
    Domain,
    EnvSpec,
    EvaluatesEvery,
    Explorer,
    FieldError,
    FigureSpec,
    Interval,
    LogFields,
    Outcome,
    Recorder,
    Reference,
    check,
    run_online,
)

__all__ = ["COMPONENT", "ChainConfig", "ChainEnv", "ChainProtocolConfig", "chain_model",
           "optimal_q", "policy_values", "run_chain"]

LEFT, RIGHT = 0, 1
"""The actions (``Discrete(2)``)."""


@dataclass
class ChainConfig:
    """Settings of the chain walk (``env.*`` for ``env=chain``)."""

    n_states: int = 20
    """States along the chain, 0 .. n_states - 1 (LSPI's paper: 4, 20 and 50)."""
    success: float = 0.9
    """Probability that an action moves the way it says; otherwise it moves the other way."""
    rewarded: list[int] = field(default_factory=lambda: [0, 19])
    """States whose arrival pays a reward of 1 (LSPI's 20-state chain: the two ends)."""
    gamma: float = 0.9
    """The discount the problem's values are measured in: the optimum and the greedy
    policy's values the evaluation compares (LSPI's paper: 0.9). The learner discounts
    with ``agent.gamma``, whose default here is the same 0.9."""

    constraints: ClassVar[dict[str, Any]] = {
        "n_states": Interval(int, 2), "success": Interval(float, 0, 1),
        "gamma": Interval(float, 0, 1, closed="left")}

    def __post_init__(self) -> None:
        check(self)
        self.rewarded = [int(s) for s in self.rewarded]
        bad = [s for s in self.rewarded if not 0 <= s < self.n_states]
        if bad:
            raise FieldError("rewarded", f"states must be within 0 .. {self.n_states - 1} "
                                         f"(n_states), got {bad}")


def chain_model(config: ChainConfig) -> tuple[np.ndarray, np.ndarray]:
    """The known model: ``P[s, a, s']``, the transition probabilities, and ``R[s, a]``, the
    expected reward of taking ``a`` in ``s``."""
    n = config.n_states
    P = np.zeros((n, 2, n))
    for s in range(n):
        left, right = max(s - 1, 0), min(s + 1, n - 1)
        P[s, LEFT, left] += config.success
        P[s, LEFT, right] += 1 - config.success
        P[s, RIGHT, right] += config.success
        P[s, RIGHT, left] += 1 - config.success
    pays = np.zeros(n)
    pays[config.rewarded] = 1.0
    return P, P @ pays


def optimal_q(config: ChainConfig, gamma: float, tol: float = 1e-12) -> np.ndarray:
    """Q*, ``(n_states, 2)``, by value iteration on the known model (gamma < 1)."""
    P, R = chain_model(config)
    q = np.zeros_like(R)
    while True:
        new = R + gamma * P @ q.max(axis=1)
        if np.max(np.abs(new - q)) < tol:
            return new
        q = new


def policy_values(config: ChainConfig, gamma: float, policy: np.ndarray) -> np.ndarray:
    """V of the deterministic ``policy`` (an action per state): ``(I - gamma P_pi) V = R_pi``."""
    P, R = chain_model(config)
    states = np.arange(config.n_states)
    P_pi, R_pi = P[states, policy], R[states, policy]
    return np.linalg.solve(np.eye(config.n_states) - gamma * P_pi, R_pi)


class ChainEnv(gym.Env[np.int64, np.int64]):
    """## Description

    The chain walk (Koller and Parr 2000; Lagoudakis and Parr 2003): states 0 .. n-1 in a
    row, and two actions that move one state left or right, slipping the other way with
    probability ``1 - success``. A continuing task: it never terminates or truncates.

    ## Action space
    ``Discrete(2)``: 0 left, 1 right.

    ## Observation space
    ``Discrete(n_states)``: the walker's state.

    ## Rewards
    1 on arriving at (or staying in) a state of ``rewarded``, else 0.

    ## Starting state
    Uniform over the states, from ``self.np_random``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, config: ChainConfig | None = None) -> None:
        self.config = config if config is not None else ChainConfig()
        self.observation_space = spaces.Discrete(self.config.n_states)
        self.action_space = spaces.Discrete(2)
        self._pays = np.zeros(self.config.n_states)
        self._pays[self.config.rewarded] = 1.0
        self.state = 0

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = int(self.np_random.integers(self.config.n_states))
        return np.int64(self.state), {}

    def step(self, action: Any) -> tuple[np.int64, float, bool, bool, dict[str, Any]]:
        way = -1 if int(action) == LEFT else 1
        if self.np_random.random() >= self.config.success:
            way = -way
        self.state = min(max(self.state + way, 0), self.config.n_states - 1)
        return np.int64(self.state), float(self._pays[self.state]), False, False, {}


def make_chain(config: ChainConfig) -> tuple[ChainEnv, Domain]:
    """The chain and the learners' domain: the state 0 .. n-1 and the move 0 .. 1."""
    domain = Domain([Dim("state", 0, config.n_states - 1, 1)], [Dim("move", 0, 1, 1)])
    return ChainEnv(config), domain


# ------------------------------------------------------------------------------ protocol
@dataclass
class ChainProtocolConfig(EvaluatesEvery):
    """Settings of the chain's protocol (``protocol.*`` for ``env=chain``)."""

    experiences: int = 5000
    """The budget when ``agent.experiences`` is not given: on-line steps."""
    eval_every: int = 500
    """Experiences between evaluations of the greedy policy (0: only at the end)."""
    walk_length: int = 50
    """Steps after which the walker starts again from a uniform state (the chain never
    ends, so this is what spreads the experiences along it)."""

    constraints: ClassVar[dict[str, Any]] = {
        "eval_every": Interval(int, 0), "walk_length": Interval(int, 1)}

    def __post_init__(self) -> None:
        check(self)


def evaluate_chain(approx: Approximator, config: ChainConfig) -> dict[str, Any]:
    """The greedy policy against the optimum, both in the problem's discount
    ``config.gamma``: ``value_fraction`` (its mean value over the states over the optimal
    mean), ``optimal_actions`` (the share of states where it takes an optimal action) and
    ``q_error`` (the RMS of Q - Q* over every state and action)."""
    gamma = config.gamma
    q_star = optimal_q(config, gamma)
    states = range(config.n_states)
    policy = np.array([approx.greedy_index([float(s)]) for s in states])
    values = policy_values(config, gamma, policy)
    best = q_star.max(axis=1)
    learned = np.array([[approx.value([float(s)], [float(a)]) for a in (LEFT, RIGHT)]
                        for s in states])
    return {"value_fraction": float(values.mean() / best.mean()),
            "optimal_actions": float(np.mean(q_star[np.arange(len(policy)), policy]
                                              >= best - 1e-9)),
            "q_error": float(np.sqrt(np.mean((learned - q_star) ** 2)))}


def run_chain(approx: Approximator, env: ChainEnv, cfg: ChainProtocolConfig,
              rng: np.random.Generator, explorer: Explorer,
              recorder: Recorder | None = None) -> Outcome:
    """On-line Q-learning along the chain for ``cfg.experiences`` steps, restarting every
    ``walk_length`` steps, judged every ``eval_every`` and at the end."""
    return run_online(approx, env, cfg.experiences, cfg.eval_every, cfg.walk_length, rng,
                      explorer, recorder, lambda: evaluate_chain(approx, env.config))


# -------------------------------------------------------------------------- registration
COMPONENT = EnvSpec(
    name="chain", config=ChainConfig, make=make_chain, protocol=ChainProtocolConfig,
    run=run_chain, headline="value_fraction", terminates=False,
    smoke=("agent.experiences=300", "protocol.eval_every=150"),
    agent={"alpha": 0.2, "gamma": 0.9,
           "exploration": {"kind": "epsilon_greedy", "epsilon": 0.3}},
    eval=LogFields(properties={
        "value_fraction": {"type": ["number", "null"], "description": "the greedy "
                           "policy's mean value over the states / the optimal mean"},
        "optimal_actions": {"type": "number", "minimum": 0, "description": "share of "
                            "states where the greedy action is optimal"},
        "q_error": {"type": ["number", "null"], "description": "RMS of Q - Q* over every "
                    "state and action"},
    }, required=("value_fraction", "optimal_actions", "q_error")),
    figures=FigureSpec("greedy policy's value / the optimum",
                       reference=Reference("the optimum (1)", value=1.0),
                       dims={"state": "state along the chain", "move": "move (left, right)"},
                       value_label="Q: discounted reward"))
"""``env=chain``: its registration, found through the ``mpq.components`` entry point."""
