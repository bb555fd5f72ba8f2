"""The pendulum protocol (thesis 4.2; README "Protocols", docs/decisions.md D23).

Experiences come from random-action episodes that start near upright and end when the pole
falls (reward -1); ``actions="agent"`` lets the explorer choose the actions instead. In
round mode the learner is fitted (``finish``) and its greedy policy evaluated after every
round of 108 experiences (thesis 4.2.4.1), stopping as soon as every evaluation episode
balances for ``eval_cap`` steps or the budget is spent. In the LSPI mode
(``mode="once"``) exactly ``experiences`` experiences are collected, fitted once and evaluated
once. Every evaluation replays the same starts with the same noise seeds, so rounds compare.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.approx.search import GreedySearch
from mpq_cli.constraints import Constraint, FieldError, Interval, Options, check
from mpq_cli.envs.pendulum import (
    ACTIONS_N,
    PendulumConfig,
    PendulumEnv,
    make_pendulum,
    pendulum_domain,
)
from mpq_cli.logfields import COUNT, NUM, LogFields
from mpq_cli.protocols._pendulum_episode import tree_episode
from mpq_cli.protocols.base import (
    NullRecorder,
    Outcome,
    ProtocolConfig,
    Recorder,
    evaluate_and_record,
)
from mpq_cli.registry import EnvSpec, FigureSpec, Reference

THESIS_LSPI_SAMPLES = {"big": 1_902_621, "medium": 183_618, "small": 648}
"""The samples the thesis gave LSPI in each pendulum experiment (4.2.3)."""

__all__ = ["THESIS_LSPI_SAMPLES", "PendulumProtocolConfig", "evaluate", "pendulum_domain",
           "run_pendulum"]


@dataclass
class PendulumProtocolConfig(ProtocolConfig):
    """Settings of the pendulum protocol (``protocol=pendulum``)."""

    own_rounds = True  # it fits (finish) after each round and stops when solved (4.2.4.1)

    round_size: int = 108
    """Learning experiences per round; evaluation follows each round (thesis 4.2.4.1)."""
    experiences: int = 10_800
    """Learning experiences: in round mode the most before giving up, in the LSPI mode
    exactly this many."""
    mode: str = "rounds"
    """"rounds": evaluate after every ``round_size`` experiences and stop once solved (thesis
    4.2.4.1); "once": the LSPI mode, learn all ``experiences``, ``finish`` once and evaluate
    once (``round_size`` is then unused)."""
    thesis_experiences: bool = False
    """Replace ``experiences`` by the sample count the thesis gave LSPI for ``env.preset``
    (1,902,621 / 183,618 / 648, thesis 4.2.3); needs ``mode="once"``.
    ``conf/tuning/pendulum_lspi.yaml`` sets both."""
    start_range: float = 0.2
    """Learning and evaluation episodes start with angle (rad) and angular velocity (rad/s)
    uniform in +-start_range."""
    eval_episodes: int = 10
    """Greedy-policy episodes per evaluation."""
    eval_cap: int = 3000
    """Steps at which an evaluation episode stops; "balanced indefinitely" means every
    evaluation episode reaches it (3000 steps = 5 simulated minutes)."""
    actions: str = "random"
    """How learning actions are chosen: "random" uniformly at random from the protocol's
    generator (the thesis, 4.2.4.1), "agent" by the explorer (``agent.exploration``)."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "actions": Options(("random", "agent")), "mode": Options(("rounds", "once")),
        "round_size": Interval(int, 1), "experiences": Interval(int, 1),
        "eval_episodes": Interval(int, 1), "eval_cap": Interval(int, 1),
        "start_range": Interval(float, 0)}

    def __post_init__(self) -> None:
        check(self)
        if self.thesis_experiences and self.mode != "once":
            raise FieldError("thesis_experiences", "needs mode='once' (the thesis's LSPI runs "
                                                   "were fitted once)")

    def unread(self) -> dict[str, str]:
        out = {}
        if self.actions == "random":  # the thesis's random actions: no explorer
            out["agent.exploration"] = ("protocol=pendulum reads it only with "
                                        "protocol.actions=agent (this run: random)")
        if self.mode == "once":
            out["protocol.round_size"] = "read only with protocol.mode=rounds (this run: once)"
        # its own rounds set the batch learner's batches (own_rounds)
        out["approx.extra_iterations"] = ("protocol=pendulum fits a batch learner after each "
                                          "of its own rounds, so it reads no extra iterations")
        return out


def evaluate(approx: Approximator, env: PendulumEnv, starts: np.ndarray, seeds: list[int],
             cap: int, compiled: bool = True) -> dict[str, Any]:
    """Run the greedy policy from each start (with its noise seed) for at most ``cap`` steps:
    ``steps`` per episode, their mean ``balance_steps`` and ``episodes_balanced`` (at cap).
    A learner with a ``greedy_search`` runs each episode in compiled code (``_tree_episode``;
    ``compiled=False``: step by step, with the same results, tested so)."""
    search = approx.greedy_search() if compiled else None
    steps: list[int] = []
    for start, seed in zip(starts, seeds, strict=True):
        options = {"state": [float(start[0]), float(start[1])]}
        s, _ = env.reset(seed=seed, options=options)
        n = _tree_episode(search, env, cap) if search is not None else None
        if n is None:
            if search is not None:  # the compiled try drew the episode's noise: start afresh
                s, _ = env.reset(seed=seed, options=options)
            n = 0
            while n < cap:
                s, _, terminated, _, _ = env.step(approx.greedy_index(s))
                n += 1
                if terminated:
                    break
        steps.append(n)
    return {
        "balance_steps": float(np.mean(steps)),
        "episodes_balanced": sum(1 for n in steps if n >= cap),
        "steps": steps,
    }


def _tree_episode(search: GreedySearch, env: PendulumEnv, cap: int) -> int | None:
    """The greedy episode ``env`` was just reset for, run by ``tree_episode``: the steps it
    took, with the environment left in its final state and the tree's clip count raised
    as the step-by-step loop would. The noise comes from the environment's generator in
    one draw of ``cap`` numbers, the ones ``cap`` steps would draw one by one (the
    generator then stands after ``cap`` draws, but every episode reseeds it). None, with
    nothing changed but the generator, if a state became NaN (or, before anything is
    drawn, if the search is not over the pendulum's grid): the caller resets the episode
    and runs it step by step, which reports the NaN."""
    if search.n_state != 2 or search.action_shape != (len(ACTIONS_N),):
        return None  # not the pendulum's own grid: the step-by-step loop handles it
    box = env.observation_space
    assert isinstance(box, spaces.Box)
    bounds = np.array([box.low[0], box.high[0], box.low[1], box.high[1]], dtype=np.float64)
    noise = env.config.noise
    noisy = noise > 0.0
    draws = (env.np_random.uniform(-noise, noise, size=cap) if noisy
             else np.zeros(0, dtype=np.float64))
    th, om = env.state
    grid = search.arrays
    n, clips, th, om, ok = tree_episode(search.max_args, grid.dlow, grid.dres, bounds,
                                        env.integrator_args(),
                                        np.array(ACTIONS_N, dtype=np.float64), draws, noisy,
                                        float(env.failure_angle), float(th), float(om),
                                        int(cap))
    if not ok:
        return None
    search.count_clips(clips)
    env.state = (float(th), float(om))
    return int(n)


def _one_step(approx: Approximator, env: PendulumEnv, rng: np.random.Generator,
              explorer: Explorer | None, rec: Recorder, r: float, s: np.ndarray,
              episode: int, i: int) -> tuple[np.ndarray, int]:
    """Experience ``i``, with the explorer's action (None: a uniformly random one), learned
    and recorded; the state and episode the next experience starts from."""
    a = int(rng.integers(3)) if explorer is None else explorer.choose(approx, s, i)
    s2, reward, terminated, _, _ = env.step(a)
    coord = approx.domain.action_point(a)  # the action index as the learner's coordinate
    update = approx.learn(s, coord, reward, s2, terminated)
    rec.experience(i, episode, s, np.array(coord), reward, s2, terminated, update)
    if terminated:
        s2, _ = env.reset(options={"state": rng.uniform(-r, r, size=2).tolist()})
        return s2, episode + 1
    return s2, episode


def _random_block(approx: Approximator, env: PendulumEnv, rng: np.random.Generator,
                  rec: Recorder, r: float, s: np.ndarray, episode: int, start: int,
                  end: int) -> tuple[np.ndarray, int]:
    """Experiences ``start .. end - 1`` with uniformly random actions: the environment steps
    them in compiled code (``PendulumEnv.random_steps``), drawing from ``rng`` in the order
    of a step-by-step loop (the action, and after a failure the next start), then
    ``learn_block`` learns them and the recorder logs them, exactly as one ``learn`` and
    one ``experience`` per step would. Returns the state and episode the next experience
    starts from."""
    n = end - start
    if n <= 0:
        return s, episode
    S, A, R, S2, T = env.random_steps(rng, n, r, s)
    failures = np.cumsum(T)
    episodes = episode + failures - T  # a failing step is the last of its episode
    episode += int(failures[-1])
    dom = approx.domain
    points = np.array([dom.action_point(a) for a in range(3)], dtype=np.float64)[A]
    block = approx.learn_block(S, points, R, S2, T)
    rec.experience_block(start, episodes, S, points, R, S2, T, block)
    if T[-1]:  # the episode after the block starts where the environment was reset
        return env.observation(), episode
    return S2[-1].copy(), episode


def run_pendulum(approx: Approximator, env: PendulumEnv, cfg: PendulumProtocolConfig,
                 rng: np.random.Generator, explorer: Explorer,
                 recorder: Recorder | None = None, blocks: bool = True) -> Outcome:
    """Train ``approx`` on random-action pendulum episodes (or the explorer's actions, if
    ``cfg.actions == "agent"``) and judge its greedy policy (module docstring).
    ``Outcome.eval``: ``balance_steps`` (mean steps of the last evaluation),
    ``solved_after`` (experiences when every episode first reached the cap, else None) and
    ``episodes_balanced``; ``history`` holds every evaluation. Random actions do not depend
    on the learner, so they are learned and recorded in blocks (``learn_block``,
    ``experience_block``; ``blocks=False``: one at a time, with the same results, log and
    random streams, tested so)."""
    rec: Recorder = recorder if recorder is not None else NullRecorder()
    r = cfg.start_range
    env.reset(seed=int(rng.integers(2**31)))
    eval_rng = np.random.default_rng(int(rng.integers(2**63)))
    eval_starts = eval_rng.uniform(-r, r, size=(cfg.eval_episodes, 2))
    eval_seeds = [int(x) for x in eval_rng.integers(2**31, size=cfg.eval_episodes)]
    eval_env = PendulumEnv(config=env.config)

    lspi_mode = cfg.mode == "once"
    limit = cfg.experiences
    history: list[dict[str, Any]] = []
    solved_after: int | None = None
    last: dict[str, Any] = {}
    episode, i = 0, 0
    s, _ = env.reset(options={"state": rng.uniform(-r, r, size=2).tolist()})
    while i < limit:
        if cfg.actions == "agent" or not blocks:
            s, episode = _one_step(approx, env, rng, explorer if cfg.actions == "agent" else None,
                                   rec, r, s, episode, i)
            i += 1
        else:
            # random actions do not depend on the learner: learn and log them in blocks
            due = limit if lspi_mode else min(limit, (i // cfg.round_size + 1) * cfg.round_size)
            end = rec.block_end(i, due)
            s, episode = _random_block(approx, env, rng, rec, r, s, episode, i, end)
            i = end
        if (not lspi_mode and i % cfg.round_size == 0) or i == limit:
            last = evaluate_and_record(
                approx, rec, history, i,
                lambda: evaluate(approx, eval_env, eval_starts, eval_seeds, cfg.eval_cap))
            if last["episodes_balanced"] == cfg.eval_episodes:
                solved_after = i
                break
    return Outcome(
        experiences=i,
        eval={"balance_steps": last["balance_steps"], "solved_after": solved_after,
              "episodes_balanced": last["episodes_balanced"]},
        history=history,
    )


# ------------------------------------------------------------------------- registration
def _prepare(proto: PendulumProtocolConfig, env_config: PendulumConfig, env: Any,
             approx: Approximator) -> PendulumProtocolConfig:
    if not proto.thesis_experiences:
        return proto
    return replace(proto, experiences=THESIS_LSPI_SAMPLES[env_config.preset])


COMPONENT = EnvSpec(
    name="pendulum", config=PendulumConfig, make=make_pendulum,
    protocol=PendulumProtocolConfig, run=run_pendulum, headline="balance_steps",
    smoke=("agent.experiences=216", "protocol.eval_episodes=2", "protocol.eval_cap=50"),
    prepare=_prepare, terminates=True,
    agent={"alpha": 1.0, "gamma": 0.95},  # the thesis gives none (docs/decisions.md, runner)
    eval=LogFields(properties={
        "balance_steps": {**NUM, "description": "mean steps balanced"},
        "episodes_balanced": {**COUNT, "description": "episodes balanced to the cap"},
        "steps": {"type": "array", "items": COUNT, "description": "steps of each episode"},
    }, required=("balance_steps", "episodes_balanced", "steps")),
    figures=FigureSpec(
        "balance steps per evaluation episode (mean)", split_by=("env.preset",),
        reference=Reference("the evaluation's step cap", setting="protocol.eval_cap"),
        dims={"angle": "pole angle (rad)", "velocity": "angular velocity (rad/s)",
              "action": "force (push left, none, push right)"},
        value_label="Q: discounted reward (-1 at a fall)"))
"""``env=pendulum``: its registration (mpq_cli.registry)."""
