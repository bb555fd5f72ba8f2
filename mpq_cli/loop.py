"""On-line Q-learning on any gymnasium environment from Python, without Hydra: the loop
``mpq run env=gym`` runs (:func:`mpq_cli.protocols.gym.run_gym`), seeded the way the runner
seeds it, so ``learn_gym(approx, env, n, seed=s)`` learns what ``mpq run env=gym seed=s``
learns with the same settings.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from mpq_cli.agent import ExplorationConfig, Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.protocols.gym import GymProtocolConfig, run_gym

__all__ = ["learn_gym"]


def learn_gym(approx: Approximator, env: gymnasium.Env, experiences: int, *,
              exploration: ExplorationConfig | None = None, seed: int = 0,
              eval_episodes: int = 5, max_episode_steps: int | None = None) -> dict[str, Any]:
    """Learn ``experiences`` on-line steps of ``env`` into ``approx``, then judge its greedy
    policy on ``eval_episodes`` episodes of a separate copy of ``env``.

    ``approx.domain`` must be ``gym_domain(env, ...)`` (one state dimension per observation
    coordinate, the environment's action as the one action coordinate). ``exploration``
    chooses the learning actions (default: epsilon-greedy with epsilon 0.1); ``seed`` seeds
    the environment and the explorer; ``max_episode_steps`` cuts episodes where the
    environment has no time limit of its own. Returns the evaluation: ``return`` (the mean
    total reward), ``returns`` and ``steps``."""
    cfg = GymProtocolConfig(experiences=int(experiences), eval_every=0,
                            eval_episodes=eval_episodes, max_episode_steps=max_episode_steps)
    explorer = Explorer(exploration if exploration is not None else ExplorationConfig(),
                        np.random.default_rng([seed, 1]))  # as the runner seeds it
    return run_gym(approx, env, cfg, np.random.default_rng(seed), explorer).eval
