"""The bridge grid-world protocol (thesis 2.2, figures 2.1-2.8): on-line Q-learning episodes
from A (cell 12) with the explorer choosing every move, each ending at the bridge, in the
water or after ``max_episode_steps``; the greedy policy is judged by driving it once from A
(the world is deterministic, so once is enough)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.constraints import Constraint, Interval, check
from mpq_cli.envs.gridworld import (
    BRIDGE,
    GridWorldConfig,
    GridWorldEnv,
    gridworld_domain,
    make_gridworld,
)
from mpq_cli.logfields import BOOL, COUNT, NUM, LogFields
from mpq_cli.protocols.base import EvaluatesEvery, Outcome, Recorder
from mpq_cli.protocols.online import run_online
from mpq_cli.registry import EnvSpec, FigureSpec

__all__ = ["GridWorldProtocolConfig", "evaluate_gridworld", "gridworld_domain",
           "run_gridworld"]


@dataclass
class GridWorldProtocolConfig(EvaluatesEvery):
    """Settings of the grid-world protocol (``protocol.*`` for ``env=gridworld``)."""

    experiences: int = 2000
    """On-line learning experiences (moves), over as many episodes as they make."""
    eval_every: int = 0
    """Experiences between evaluations of the greedy policy (0: only at the end)."""
    max_episode_steps: int = 100
    """Moves after which a learning episode is cut (not terminal: the last move learns a
    bootstrapped target) and the agent starts again from A; the same cap stops the
    evaluation, whose greedy policy may walk in circles."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "experiences": Interval(int, 0), "eval_every": Interval(int, 0),
        "max_episode_steps": Interval(int, 1)}

    def __post_init__(self) -> None:
        check(self)


def _greedy_move(approx: Approximator, cell: int) -> int:
    return approx.greedy_index([float(cell)])


def evaluate_gridworld(approx: Approximator, cap: int) -> dict[str, Any]:
    """Drive the greedy policy from A for at most ``cap`` moves on a fresh grid world:
    ``return`` (total reward), ``steps`` (moves made) and ``reached_bridge``."""
    env = GridWorldEnv()
    cell, _ = env.reset()
    total, steps, terminated = 0.0, 0, False
    while steps < cap and not terminated:
        cell, r, terminated, _, _ = env.step(_greedy_move(approx, cell))
        total += float(r)
        steps += 1
    return {"return": total, "steps": steps,
            "reached_bridge": bool(terminated and cell == BRIDGE)}


def run_gridworld(approx: Approximator, env: gym.Env, cfg: GridWorldProtocolConfig,
                  rng: np.random.Generator, explorer: Explorer,
                  recorder: Recorder | None = None) -> Outcome:
    """On-line Q-learning on ``env`` (a ``GridWorldEnv``, possibly wrapped) for
    ``cfg.experiences`` moves, evaluating the greedy policy every ``eval_every`` experiences
    and at the end. ``approx.domain`` must have the cell number as its state and the move
    index as its action (``gridworld_domain()``). The world is deterministic; ``rng`` only
    seeds it, ``explorer`` makes every choice."""
    return run_online(approx, env, cfg.experiences, cfg.eval_every, cfg.max_episode_steps,
                      rng, explorer, recorder,
                      lambda: evaluate_gridworld(approx, cfg.max_episode_steps))


COMPONENT = EnvSpec(
    name="gridworld", config=GridWorldConfig, make=make_gridworld,
    protocol=GridWorldProtocolConfig, run=run_gridworld, headline="return",
    smoke=("agent.experiences=200",), terminates=True,
    # the thesis's worked example (2.2): alpha = 1, gamma = 0.5
    agent={"alpha": 1.0, "gamma": 0.5,
           "exploration": {"kind": "epsilon_greedy", "epsilon": 0.2}},
    eval=LogFields(properties={
        "return": {**NUM, "description": "the greedy return"},
        "steps": {**COUNT, "description": "moves made"},
        "reached_bridge": {**BOOL, "description": "whether the greedy path reached it"},
    }, required=("return", "steps", "reached_bridge")),
    figures=FigureSpec("return per evaluation episode"))
"""``env=gridworld``: its registration (mpq_cli.registry)."""
