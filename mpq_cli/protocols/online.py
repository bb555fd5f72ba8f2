"""The on-line episodic loop the gridworld and generic gym protocols share: the explorer
chooses every action, each step is one learning experience (terminal = ``terminated``, never
a truncation), episodes restart on termination, truncation or ``max_episode_steps``, and the
greedy policy is judged every ``eval_every`` experiences and at the end."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.protocols.base import NullRecorder, Outcome, Recorder, evaluate_and_record


def state_of(obs: Any) -> list[float]:
    """An observation as the approximator's state coordinates."""
    return [float(x) for x in np.asarray(obs, dtype=np.float64).reshape(-1)]


def run_online(approx: Approximator, env: gymnasium.Env, experiences: int, eval_every: int,
               max_episode_steps: int | None, rng: np.random.Generator, explorer: Explorer,
               recorder: Recorder | None, judge: Callable[[], dict[str, Any]]) -> Outcome:
    """``experiences`` on-line steps on ``env`` (seeded once from ``rng``); ``judge()``
    evaluates the greedy policy (after ``approx.finish()``)."""
    rec: Recorder = recorder if recorder is not None else NullRecorder()
    history: list[dict[str, Any]] = []

    def evaluate(index: int) -> dict[str, Any]:
        return evaluate_and_record(approx, rec, history, index, judge)

    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    s = state_of(obs)
    episode, length = 0, 0
    for i in range(experiences):
        a = explorer.choose(approx, s, i)
        action = approx.domain.action_point(a)
        obs, r, terminated, truncated, _ = env.step(int(round(action[0])))
        s_next = state_of(obs)
        update = approx.learn(s, action, float(r), s_next, bool(terminated))
        rec.experience(i, episode, np.array(s), np.array(action), float(r), np.array(s_next),
                       bool(terminated), update)
        length += 1
        cut = max_episode_steps is not None and length >= max_episode_steps
        if terminated or truncated or cut:
            episode += 1
            length = 0
            obs, _ = env.reset()  # continues the seeded stream
            s = state_of(obs)
        else:
            s = s_next
        done = i + 1
        if eval_every > 0 and done % eval_every == 0 and done < experiences:
            evaluate(done)

    final = evaluate(experiences)
    return Outcome(experiences=experiences, eval=final, history=history)
