"""A generic on-line protocol for any gymnasium environment with a 1-D Box observation and a
Discrete action space (``env=gym``; domain from ``mpq_cli.envs.gym_adapter.gym_domain``):
Q-learning episodes with the explorer choosing every action, and the greedy policy judged
every ``eval_every`` experiences on a separate instance of the environment, always on the
same episode seeds so evaluations compare."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium
import numpy as np

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.constraints import Constraint, Interval, check
from mpq_cli.envs.gym_adapter import GymConfig, make_gym
from mpq_cli.logfields import NUM, VEC, LogFields
from mpq_cli.protocols.base import EvaluatesEvery, Outcome, Recorder
from mpq_cli.protocols.online import run_online, state_of
from mpq_cli.registry import EnvSpec, FigureSpec

__all__ = ["GymProtocolConfig", "evaluate_gym", "make_eval_env", "run_gym"]


@dataclass
class GymProtocolConfig(EvaluatesEvery):
    """Settings of the gymnasium protocol (``protocol.*`` for ``env=gym``)."""

    experiences: int = 20_000
    """On-line learning experiences (environment steps), over as many episodes as they make."""
    eval_every: int = 5_000
    """Experiences between evaluations of the greedy policy (0: only at the end)."""
    eval_episodes: int = 5
    """Greedy-policy episodes per evaluation, on seeds drawn once per run."""
    max_episode_steps: int | None = None
    """Steps after which an episode (learning or evaluation) is cut, as a truncation (the
    last experience is not terminal); None leaves it to the environment's own TimeLimit,
    which must then exist."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "experiences": Interval(int, 0), "eval_every": Interval(int, 0),
        "eval_episodes": Interval(int, 1), "max_episode_steps": Interval(int, 1, none=True)}

    def __post_init__(self) -> None:
        check(self)


def make_eval_env(env: gymnasium.Env) -> gymnasium.Env:
    """A separate instance of ``env``, made again from its spec (same id, keyword arguments
    and TimeLimit), so evaluating never disturbs the learning episode or its random stream."""
    spec = env.spec
    if spec is None:
        raise ValueError("env: cannot make an evaluation copy of an environment without a "
                         "spec (not made by gymnasium.make); pass eval_env")
    return gymnasium.make(spec)


def _time_limit(env: gymnasium.Env) -> int | None:
    return env.spec.max_episode_steps if env.spec is not None else None


def _greedy_action(approx: Approximator, state: list[float]) -> int:
    # the action's coordinate, not its index: the environment's actions may start above 0
    coords, _ = approx.greedy(state)
    return int(round(coords[0]))


def evaluate_gym(approx: Approximator, env: gymnasium.Env, seeds: list[int],
                 cap: int | None) -> dict[str, Any]:
    """One greedy episode per seed: ``return`` (mean total reward), ``returns`` (each) and
    ``steps`` (mean length). Episodes end when terminated, truncated or after ``cap`` steps."""
    returns: list[float] = []
    lengths: list[int] = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, n = 0.0, 0
        while cap is None or n < cap:
            obs, r, terminated, truncated, _ = env.step(_greedy_action(approx, state_of(obs)))
            total += float(r)
            n += 1
            if terminated or truncated:
                break
        returns.append(total)
        lengths.append(n)
    return {"return": float(np.mean(returns)), "returns": returns,
            "steps": float(np.mean(lengths))}


def run_gym(approx: Approximator, env: gymnasium.Env, cfg: GymProtocolConfig,
            rng: np.random.Generator, explorer: Explorer, recorder: Recorder | None = None,
            eval_env: gymnasium.Env | None = None) -> Outcome:
    """On-line Q-learning on ``env`` for ``cfg.experiences`` steps with ``explorer`` choosing
    every action, evaluating the greedy policy every ``eval_every`` experiences and at the end
    on ``eval_env`` (default: ``make_eval_env(env)``). ``approx.domain`` must be
    ``gym_domain(env, ...)``: its action coordinate is the environment's action. Learning
    sees ``terminated`` as terminal, never a truncation. ``rng`` seeds the learning
    environment and draws the evaluation seeds, once."""
    judge = eval_env if eval_env is not None else make_eval_env(env)
    if cfg.max_episode_steps is None and (_time_limit(env) is None or
                                          _time_limit(judge) is None):
        # without any limit an evaluation episode of a policy that never terminates never ends
        raise ValueError("max_episode_steps: the environment has no TimeLimit of its own; "
                         "give protocol.max_episode_steps")
    seeds = [int(x) for x in rng.integers(2**31, size=cfg.eval_episodes)]
    return run_online(approx, env, cfg.experiences, cfg.eval_every, cfg.max_episode_steps, rng,
                      explorer, recorder,
                      lambda: evaluate_gym(approx, judge, seeds, cfg.max_episode_steps))


COMPONENT = EnvSpec(
    name="gym", config=GymConfig, make=make_gym, protocol=GymProtocolConfig, run=run_gym,
    headline="return",
    smoke=("agent.experiences=300", "protocol.eval_every=150", "protocol.eval_episodes=1",
           "protocol.max_episode_steps=50"),
    agent={"alpha": 0.5, "gamma": 0.99,
           "exploration": {"kind": "epsilon_greedy", "epsilon": 1.0, "epsilon_end": 0.05,
                           "decay_experiences": 10000}},
    eval=LogFields(properties={
        "return": {**NUM, "description": "the greedy return, mean over episodes"},
        "returns": {**VEC, "description": "each episode's return"},
        "steps": {"type": "number", "minimum": 0, "description": "mean episode length"},
    }, required=("return", "returns", "steps")),
    figures=FigureSpec("return per evaluation episode", split_by=("env.id",)))
"""``env=gym``: its registration (mpq_cli.registry)."""
