"""The worm protocol (thesis 4.3; README "Protocols", docs/decisions.md D23): on-line
Q-learning over heading bin x gait with the explorer choosing every gait, the greedy
policy's speed measured on a separate worm every ``eval_every`` steps, and at the end the
same greedy policy also judged on the thesis's other two tasks: swimming towards -x (an
offset of 180 in the input signal, so the worm must turn round first) and swimming in a
circle (the offset slowly increasing)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from mpq_cli.agent import Explorer
from mpq_cli.approx.base import Approximator
from mpq_cli.constraints import Constraint, FieldError, Interval, check
from mpq_cli.envs.worm import WormConfig, WormEnv, best_fixed_gaits, make_worm
from mpq_cli.logfields import BOOL, COUNT, NUM, VEC, LogFields, obj
from mpq_cli.protocols.base import (
    EvaluatesEvery,
    NullRecorder,
    Outcome,
    Recorder,
    evaluate_and_record,
)
from mpq_cli.registry import EnvSpec, FigureSpec

__all__ = ["VARIANTS", "WormProtocolConfig", "evaluate_worm", "run_worm", "task_config",
           "trajectory"]

VARIANTS = ("minus_x", "circle")
"""The evaluation variants of the trained agent (thesis 4.3.2), besides the +x task."""


@dataclass
class WormProtocolConfig(EvaluatesEvery):
    """Settings of the worm protocol (``protocol.*`` for ``env=worm``)."""

    experiences: int = 25_000
    """On-line learning steps, one experience each (the thesis: 25,000)."""
    eval_every: int = 2_500
    """Learning steps between evaluations of the greedy policy (0: only at the end)."""
    eval_steps: int = 100
    """Steps the greedy policy swims from each evaluation heading (and on each recorded
    trajectory)."""
    eval_headings: int = 5
    """Random start headings per evaluation (uniform in [-180, 180) about the target)."""
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    """Tasks the final greedy policy is also judged on, besides +x (thesis 4.3.2):
    "minus_x" (the target turned by 180 degrees: the worm must turn round first) and
    "circle" (the target turning by ``circle_rate`` degrees after every step), each as one
    ``eval_steps`` episode from world heading ``trajectory_heading``."""
    circle_rate: float = 3.6
    """Degrees the target direction turns (counter-clockwise) after each step of the circle
    task. The thesis only says it "slowly increas[ed] the offset on the input signal" and
    the worm "moved in a practically perfect circle". 3.6 = 360 / 100 closes one full circle
    in the default 100 evaluation steps, moves the target across one 36-degree heading bin
    every 10 steps, and is about a quarter of the fastest turn our worm makes with a fixed
    gait (15-18 degrees per step), so a policy that keeps to the target can follow it; at
    about 0.37 m per step the circle's radius is about 6 m, 1.5 worm lengths."""
    trajectory_heading: float = 0.0
    """World-frame heading (degrees, counter-clockwise from +x) the worm starts each recorded
    trajectory with. 0 is the thesis's start for the -x task, "its head pointed in the
    positive x direction" (figure 4.11), so -x begins with the turn round, +x swims straight
    on and the circle starts on target."""

    reference: bool = True
    """Also judge, at the end, the best fixed gait per heading bin (exhaustive search,
    ``mpq_cli.envs.worm.best_fixed_gaits``) from the same start headings: the reference a
    learned policy is held to (``reference_speed``; docs/decisions.md D23). Costs about 3,000 extra
    worm steps."""
    reference_cycles: int = 4
    """Steps each gait swims per heading in the exhaustive search."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "experiences": Interval(int, 0), "eval_every": Interval(int, 0),
        "eval_steps": Interval(int, 1), "eval_headings": Interval(int, 1),
        "circle_rate": Interval(float), "trajectory_heading": Interval(float),
        "reference_cycles": Interval(int, 1)}

    def __post_init__(self) -> None:
        check(self)
        self.variants = list(self.variants)  # a Hydra ListConfig becomes a plain list
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown:
            raise FieldError("variants", f"must be among {', '.join(VARIANTS)}, got {unknown}")
        if len(set(self.variants)) != len(self.variants):
            raise FieldError("variants", f"must not repeat, got {self.variants}")
        if self.circle_rate == 0:
            raise FieldError("circle_rate", "must be a non-zero number of degrees, got 0")


def task_config(base: WormConfig, task: str, cfg: WormProtocolConfig) -> WormConfig:
    """The worm config of a task relative to the training worm ``base``: "x" is ``base``
    itself, "minus_x" turns its target by 180 degrees, "circle" turns the target by
    ``cfg.circle_rate`` degrees after every step."""
    if task == "x":
        return base
    if task == "minus_x":
        return replace(base, offset=base.offset + 180.0, offset_rate=0.0)
    if task == "circle":
        return replace(base, offset_rate=cfg.circle_rate)
    raise ValueError(f"unknown worm task {task!r}")


def _greedy_gait(approx: Approximator, heading_bin: int) -> int:
    return approx.greedy_index([float(heading_bin)])


def evaluate_worm(approx: Approximator, env: WormEnv, cfg: WormProtocolConfig,
                  rng: np.random.Generator,
                  headings: np.ndarray | None = None) -> dict[str, Any]:
    """Mean reward per step of the greedy policy over ``eval_steps`` steps from each of
    ``eval_headings`` random headings about the target (``env`` should not be the learning
    worm); ``headings`` (degrees relative to the target) replaces the random ones."""
    if headings is None:
        headings = rng.uniform(-180.0, 180.0, size=cfg.eval_headings)
    return evaluate_policy(lambda b: _greedy_gait(approx, b), env, cfg, headings)


def evaluate_policy(policy: Callable[[int], int], env: WormEnv, cfg: WormProtocolConfig,
                    headings: np.ndarray) -> dict[str, Any]:
    """Mean reward per step of ``policy`` (heading bin -> gait) over ``eval_steps`` steps
    from each of ``headings`` (degrees relative to the target)."""
    speeds: list[float] = []
    for h in headings:
        obs, _ = env.reset(options={"heading": env.config.offset + float(h)})
        total = 0.0
        for _ in range(cfg.eval_steps):
            obs, r, _, _, _ = env.step(policy(obs))
            total += float(r)
        speeds.append(total / cfg.eval_steps)
    return {"speed": float(np.mean(speeds)), "speeds": speeds}


def trajectory(approx: Approximator, env: WormEnv, heading: float,
               steps: int) -> list[list[float]]:
    """The centre of mass ``[x, y]`` of the greedy policy's worm at the start (world-frame
    ``heading``) and after each of ``steps`` steps: ``steps + 1`` points."""
    return episode(approx, env, heading, steps)[0]


def episode(approx: Approximator, env: WormEnv, heading: float,
            steps: int) -> tuple[list[list[float]], float]:
    """One greedy episode from world-frame ``heading``: the centre-of-mass path (``steps +
    1`` points) and the mean reward per step (the speed on ``env``'s task)."""
    obs, info = env.reset(options={"heading": float(heading)})
    path = [[float(info["x"]), float(info["y"])]]
    total = 0.0
    for _ in range(steps):
        obs, r, _, _, info = env.step(_greedy_gait(approx, obs))
        total += float(r)
        path.append([float(info["x"]), float(info["y"])])
    return path, total / steps


def run_worm(approx: Approximator, env: WormEnv, cfg: WormProtocolConfig,
             rng: np.random.Generator, explorer: Explorer,
             recorder: Recorder | None = None) -> Outcome:
    """On-line Q-learning on ``env`` for ``cfg.experiences`` steps with ``explorer`` choosing every
    gait, evaluating on a separate worm of the same config every ``eval_every`` steps and at
    the end. The final evaluation also judges the greedy policy on ``cfg.variants``
    (``speed_minus_x``, ``speed_circle``, each from the same relative start headings as
    ``speed``) and records one trajectory per task from ``cfg.trajectory_heading``
    (``Outcome.trajectories``: "x" and each variant)."""
    rec: Recorder = recorder if recorder is not None else NullRecorder()
    judge = WormEnv(config=env.config)
    history: list[dict[str, Any]] = []
    trajectories: dict[str, list[list[float]]] = {}

    def results_of(final: bool) -> dict[str, Any]:
        headings = rng.uniform(-180.0, 180.0, size=cfg.eval_headings)
        results = evaluate_worm(approx, judge, cfg, rng, headings)
        if final:
            # the variants start as the thesis's -x run did, head at world heading
            # trajectory_heading (+x): from the same relative headings as +x they would be
            # the same task turned round (the water has no preferred direction)
            for task in cfg.variants:
                variant = WormEnv(config=task_config(env.config, task, cfg))
                path, speed = episode(approx, variant, cfg.trajectory_heading, cfg.eval_steps)
                results[f"speed_{task}"] = speed
                results[f"speeds_{task}"] = [speed]
                trajectories[task] = path
            if cfg.reference:
                best = best_fixed_gaits(asdict(env.config), cycles=cfg.reference_cycles)
                table = {b: gait for b, (gait, _) in best.items()}
                ref = evaluate_policy(lambda b: table[b], judge, cfg, headings)
                results["reference_speed"] = ref["speed"]
                results["reference_gaits"] = [table[b] for b in sorted(table)]
            trajectories["x"] = trajectory(approx, WormEnv(config=env.config),
                                           cfg.trajectory_heading, cfg.eval_steps)
        return results

    def evaluate(index: int, final: bool) -> dict[str, Any]:
        return evaluate_and_record(approx, rec, history, index,
                                   lambda: results_of(final))

    s, _ = env.reset(seed=int(rng.integers(2**31)))
    gait_dim = approx.domain.action[0]
    for i in range(cfg.experiences):
        a = explorer.choose(approx, [float(s)], i)
        s_next, r, _, _, _ = env.step(a)
        gait = gait_dim.coord(a)
        update = approx.learn([float(s)], [gait], float(r), [float(s_next)], False)
        rec.experience(i, 0, np.array([float(s)]), np.array([gait]), float(r),
                       np.array([float(s_next)]), False, update)
        s = s_next
        done = i + 1
        if cfg.eval_every > 0 and done % cfg.eval_every == 0 and done < cfg.experiences:
            evaluate(done, final=False)

    final = evaluate(cfg.experiences, final=True)
    keys = ["speed", "speeds"] + [f"{k}_{t}" for t in cfg.variants for k in ("speed", "speeds")]
    keys += ["reference_speed", "reference_gaits"] if cfg.reference else []
    return Outcome(experiences=cfg.experiences, eval={k: final[k] for k in keys}, history=history,
                   trajectories=trajectories)


# ------------------------------------------------------------------------- registration
_PATH = {"type": "array", "items": {"type": "array", "items": NUM}, "description": "[x, y] "
         "of the worm's centre of mass at the start and after each step"}

COMPONENT = EnvSpec(
    name="worm", config=WormConfig, make=make_worm, protocol=WormProtocolConfig,
    run=run_worm, headline="speed", terminates=False,
    smoke=("agent.experiences=30", "protocol.eval_every=15", "protocol.eval_steps=5",
           "protocol.eval_headings=1", "env.substeps_per_cycle=10",
           "protocol.reference_cycles=1"),
    # on-line epsilon-greedy with epsilon = 0.1 throughout (thesis 4.3)
    agent={"alpha": 0.5, "gamma": 0.7,
           "exploration": {"kind": "epsilon_greedy", "epsilon": 0.1}},
    eval=LogFields(properties={
        "speed": {**NUM, "description": "mean reward per step on +x"},
        "speeds": {**VEC, "description": "each start heading's"},
        "speed_minus_x": {**NUM, "description": "final: on -x"},
        "speeds_minus_x": {**VEC, "description": "final"},
        "speed_circle": {**NUM, "description": "final: on the circle"},
        "speeds_circle": {**VEC, "description": "final"},
        "reference_speed": {**NUM, "description": "final: the best fixed gait per heading "
                                                  "bin's"},
        "reference_gaits": {"type": "array", "items": COUNT,
                            "description": "final: that gait per heading bin"},
        "final": {**BOOL, "const": True,
                  "description": "the message with the final policy's trajectories"},
        "trajectories": obj({"x": _PATH, "minus_x": _PATH, "circle": _PATH}, ["x"],
                            "the final greedy policy's path on each task"),
    }, alternatives=(("speed", "speeds"), ("final", "trajectories"))),
    figures=FigureSpec(
        "speed: mean reward per step (m)", trajectories=True,
        dims={"heading_bin": "heading (bin of 10)", "gait": "gait (index of 75)"},
        value_label="Q: discounted progress (m)"))
"""``env=worm``: its registration (mpq_cli.registry)."""
