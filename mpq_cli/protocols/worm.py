"""The worm protocol (DESIGN.md 5b): on-line epsilon-greedy Q-learning over heading bin x gait,
with the greedy policy's speed measured on a separate worm every ``eval_every`` steps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mpq_cli.approx.base import Approximator
from mpq_cli.envs.worm import N_ACTIONS, WormEnv
from mpq_cli.protocols.base import NullRecorder, Outcome, Recorder, action_index


@dataclass
class WormProtocolConfig:
    """Settings of the worm protocol (``protocol.*`` for ``env=worm``)."""

    steps: int = 25_000
    """On-line learning steps (one experience each; the thesis: 25,000)."""
    epsilon: float = 0.1
    """Probability of a uniformly random gait at each learning step."""
    eval_every: int = 2_500
    """Learning steps between evaluations of the greedy policy (0: only at the end)."""
    eval_steps: int = 100
    """Steps the greedy policy swims from each evaluation heading."""
    eval_headings: int = 5
    """Random start headings per evaluation (uniform in [-180, 180) about the target)."""

    def __post_init__(self) -> None:
        if self.steps < 0 or self.eval_every < 0:
            raise ValueError("steps and eval_every must be >= 0")
        if self.eval_steps < 1 or self.eval_headings < 1:
            raise ValueError("eval_steps and eval_headings must be >= 1")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon}")


def _greedy_gait(approx: Approximator, heading_bin: int) -> int:
    action, _ = approx.greedy([float(heading_bin)])
    return action_index(approx.domain.action[0], action[0])


def evaluate_worm(approx: Approximator, env: WormEnv, cfg: WormProtocolConfig,
                  rng: np.random.Generator) -> dict[str, Any]:
    """Mean reward per step of the greedy policy over ``eval_steps`` steps from each of
    ``eval_headings`` random headings (``env`` should not be the learning worm)."""
    speeds: list[float] = []
    for h in rng.uniform(-180.0, 180.0, size=cfg.eval_headings):
        obs, _ = env.reset(options={"heading": env.config.offset + float(h)})
        total = 0.0
        for _ in range(cfg.eval_steps):
            obs, r, _, _, _ = env.step(_greedy_gait(approx, obs))
            total += float(r)
        speeds.append(total / cfg.eval_steps)
    return {"speed": float(np.mean(speeds)), "speeds": speeds}


def run_worm(approx: Approximator, env: WormEnv, cfg: WormProtocolConfig,
             rng: np.random.Generator, recorder: Recorder | None = None) -> Outcome:
    """On-line epsilon-greedy Q-learning on ``env`` for ``cfg.steps`` steps, evaluating on a
    separate worm of the same config every ``eval_every`` steps and at the end."""
    rec: Recorder = recorder if recorder is not None else NullRecorder()
    judge = WormEnv(config=env.config)
    history: list[dict[str, Any]] = []

    def evaluate(index: int) -> dict[str, Any]:
        approx.finish()
        results = evaluate_worm(approx, judge, cfg, rng)
        rec.evaluation(index, results)
        history.append({"index": index, **results})
        return results

    s, _ = env.reset(seed=int(rng.integers(2**31)))
    for i in range(cfg.steps):
        if rng.random() < cfg.epsilon:
            a = int(rng.integers(N_ACTIONS))
        else:
            a = _greedy_gait(approx, s)
        s_next, r, _, _, _ = env.step(a)
        gait = approx.domain.action[0].coord(a)
        update = approx.learn([float(s)], [gait], float(r), [float(s_next)], False)
        rec.experience(i, 0, np.array([float(s)]), np.array([gait]), float(r),
                       np.array([float(s_next)]), False, update)
        s = s_next
        done = i + 1
        if cfg.eval_every > 0 and done % cfg.eval_every == 0 and done < cfg.steps:
            evaluate(done)

    final = evaluate(cfg.steps)
    return Outcome(experiences=cfg.steps, eval={"speed": final["speed"],
                                                "speeds": final["speeds"]}, history=history)
