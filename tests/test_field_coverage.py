"""Every setting a run composes is used, or the run refuses it: each config field of every
component (env, protocol, approx, agent), under every problem's protocol, changed from its
preset, either changes the run (its summary, else its log: every experience, snapshot and
evaluation) or is refused with one line (a field the run declares unread, or a value that
cannot be built there)."""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from omegaconf import DictConfig, OmegaConf

from mpq_cli import registry as R
from mpq_cli.agent import AgentConfig
from mpq_cli.config import APPROXES, ENVS, PROTOCOLS, ConfigError, check_unread, validate
from mpq_cli.constraints import Interval, Options
from mpq_cli.log.schemas import TOPIC_SNAPSHOT
from mpq_cli.runner import build, run

# A short run of each problem: long enough that each setting can show, short enough that
# the whole walk takes seconds. These are values of read settings, so no unread check fires.
BASE: dict[str, list[str]] = {
    "seller": ["agent.experiences=600"],
    "pendulum": ["agent.experiences=216", "protocol.eval_episodes=2", "protocol.eval_cap=60"],
    "worm": ["agent.experiences=300", "protocol.eval_every=150", "protocol.eval_steps=20",
             "protocol.eval_headings=2"],
    "gridworld": ["agent.experiences=400"],
    # CartPole: a short run's greedy policy already moves its return (MountainCar's stays at
    # the step cap)
    "gym": ["env.id=CartPole-v1", "env.bounds=[[-2.4,2.4],[-3,3],[-0.21,0.21],[-3.5,3.5]]",
            "env.bins=6", "agent.experiences=400", "protocol.eval_every=200",
            "protocol.eval_episodes=1", "protocol.max_episode_steps=100"],
}

# Per approximator, a memory small enough that making room, and batches that are fitted,
# happen within the short run.
BASE_APPROX: dict[str, list[str]] = {"moving": ["approx.capacity=48"],
                                     # no variance stop: min_samples then shapes the trees
                                     "batch": ["approx.batch_size=100",
                                               "approx.variance_fraction=0.0"],
                                     "lspi": ["approx.basis=polynomial"],
                                     "gridworld:moving": ["approx.capacity=16"],
                                     # 5-D leaves have 32 corners: room for a few cuts
                                     "gym:moving": ["approx.capacity=200",
                                                    "approx.merging_threshold=0.1"]}

# Read, but no change of it was seen to change a run of this problem, short or of 2,000
# experiences; each says why. (A field a run cannot read is declared unread instead.)
NO_EFFECT_SEEN: dict[str, str] = {
    # we think every update there comes within |delta| of its state's max (the worm's Q is
    # flat over its gaits early on), so the policy gain is the value gain
    "worm:approx.gain_criterion": "no run of up to 2,000 experiences differed",
}

# The value a field is changed to where the automatic rule (another option, a doubled or
# halved number within its constraint) cannot choose one or would not show in a short run.
CHANGE: dict[str, Any] = {
    "agent.experiences": 17,
    "agent.exploration.epsilon_end": 0.5,
    "agent.exploration.decay_experiences": 50,
    "approx.capacity": 12,
    "env.cost": 1.0,  # the grid moves up by one price: the default starts stay on it
    "approx.initial_value": 1e7,  # above every problem's values: the greedy moves
    "protocol.grid_step": 5,
    "approx.epsilon": 1e6,  # LSPI stops after one iteration
    "approx.max_iterations": 1,
    "approx.merging_threshold": 0.5,  # merges most of what it makes
    "approx.sweeps": 1,
    "approx.min_samples": 50,
    "approx.variance_fraction": 0.5,
    "approx.memory": 64,  # tiles share weights from the first steps on
    "approx.tiles": 2,
    "protocol.eval_cap": 5,  # shorter than the first failure: the balance steps move
    "protocol.max_episode_steps": 5,
    "protocol.variants": ["circle"],
    "env.substeps": 1,
    "env.angle_range": [-0.3, 0.3],
    "env.velocity_range": [-1.0, 1.0],
    "env.failure_angle": 0.2,
    "env.muscle_max_torque": 1.0,
    "env.id": ("MountainCar-v0", {"env.bounds": None}),  # its Box is bounded
    "env.bounds": [[-2.0, 2.0], [-2.0, 2.0], [-0.3, 0.3], [-3.0, 3.0]],
    "approx.extra_iterations": 1,  # a budget of 2 batches, against the 4 agent.experiences
    # gives: refused, naming it
    "pendulum:approx.initial_value": -1e7,  # Q <= 0 there: below it, not above, moves it
    "env.kwargs": {"max_episode_steps": 7},
    "approx.rbf_centres": [[-1.2, 0.6], [-0.07, 0.07]],
}


def _fields(prefix: str, cls: type) -> Iterator[tuple[str, dataclasses.Field[Any], type]]:
    """``(dotted key, field, owner)`` of every field under ``prefix``, nested ones too."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name == "name":  # the option's name: a choice of component, not a setting
            continue
        t = hints.get(f.name)
        if isinstance(t, type) and dataclasses.is_dataclass(t):
            yield from _fields(f"{prefix}.{f.name}", t)
        else:
            yield f"{prefix}.{f.name}", f, cls


def _changed(env: str, key: str, value: Any, f: dataclasses.Field[Any], owner: type) -> Any:
    """A value that moves ``key`` off ``value`` (its preset), or None if there is none to
    choose automatically."""
    for k in (f"{env}:{key}", key):
        if k in CHANGE:
            return CHANGE[k]
    c = getattr(owner, "constraints", {}).get(f.name)
    if isinstance(c, Options):
        other = [o for o in c.values if o != value]
        return other[0] if other else None
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        new = value * 2 if value else 3
        if isinstance(c, Interval) and c.high is not None and new > c.high:
            new = value // 2
        return new
    if isinstance(value, float):
        up = value * 2 if value else 0.25
        return up if isinstance(c, Interval) and c.high is not None and up <= c.high \
            else (value / 2 if value else 0.25)
    return None


# what a snapshot says of the settings themselves, not of what they did
_SETTINGS_IN_SNAPSHOT = ("config", "thresholds")


def _messages(path: Path) -> list[tuple[str, Any]]:
    """Every message of a run's log, without what restates the settings (the metadata, a
    snapshot's config and thresholds): each experience's numbers, each snapshot of the
    learner, each evaluation."""
    from mcap.reader import make_reader

    out: list[tuple[str, Any]] = []
    with (path / "run.mcap").open("rb") as f:
        for _, c, m in make_reader(f).iter_messages():
            data: Any = m.data
            if c.topic == TOPIC_SNAPSHOT:
                data = {k: v for k, v in json.loads(data).items()
                        if k not in _SETTINGS_IN_SNAPSHOT}
            out.append((c.topic, data))
    return out


def _logged(cfg: DictConfig) -> DictConfig:
    """``cfg`` with its log on, in experience-index time: the same run gives the same bytes."""
    out = cfg.copy()
    for k, v in (("logger.enabled", True), ("logger.time_source", "index"),
                 ("logger.writer", "inline")):
        OmegaConf.update(out, k, v, merge=False)
    return out


def _summary(path: Path) -> dict[str, Any]:
    s = json.loads((path / "summary.json").read_text())
    return {k: s.get(k) for k in ("experiences", "tuples_max", "tuples_final", "eval",
                                  "history", "stats", "trajectories", "status", "error")}


# one case a problem and approximator, so that the test session's workers share them out
@pytest.mark.parametrize("approx", list(R.APPROXES))
@pytest.mark.parametrize("env", list(R.ENVS))
def test_every_setting_changes_the_run_or_is_refused(env, approx, tmp_path):
    from hydra import compose, initialize_config_dir

    from mpq_cli.app import CONF_DIR
    from mpq_cli.config import register

    register()
    silent: list[str] = []
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="t"):
        base = compose("config", overrides=[f"env={env}", f"approx={approx}", "logger=off",
                                            *BASE[env], *BASE_APPROX.get(approx, []),
                                            *BASE_APPROX.get(f"{env}:{approx}", [])])
        preset = compose("config", overrides=[f"env={env}", f"approx={approx}"])

        def runs(cfg: DictConfig, where: Path, preset: DictConfig = preset
                 ) -> dict[str, Any] | str:
            try:
                s = validate(cfg)
                check_unread(cfg, preset, s)
                build(s)
            except ConfigError as exc:
                return str(exc)
            run(cfg, where)
            return _summary(where)

        first = runs(base, tmp_path / f"{approx}_base")
        if isinstance(first, str):  # this approx cannot run this problem at all
            pytest.skip(f"approx={approx} does not run env={env}: {first}")
        rows = [(k, f, o) for k, f, o in _fields("approx", APPROXES[approx])]
        if approx == "moving":
            for prefix, cls in (("env", ENVS[env]), ("protocol", PROTOCOLS[env]),
                                ("agent", AgentConfig)):
                rows += list(_fields(prefix, cls))
        logged: list[tuple[str, Any]] | None = None  # the base run's log, if needed
        for n, (key, f, owner) in enumerate(rows):
            value = OmegaConf.select(base, key)
            new = _changed(env, key, value, f, owner)
            if new is None:
                silent.append(f"{approx}: {key}: no value to change it to; add one")
                continue
            if f"{env}:{key}" in NO_EFFECT_SEEN:
                continue
            cfg = base.copy()
            also: dict[str, Any] = {}
            if isinstance(new, tuple):  # a value that needs another setting with it
                new, also = new
            for k, v in {key: new, **also}.items():
                OmegaConf.update(cfg, k, v, merge=False)
            got = runs(cfg, tmp_path / f"{approx}_{n}")
            if isinstance(got, str):
                # the line names the key the change set (first, or as what a grid
                # is made of)
                assert key in got, f"{key}={new!r}: refused without naming it: {got}"
                continue
            if got == first:  # the same results: do the experiences or values differ?
                if logged is None:
                    run(_logged(base), tmp_path / f"{approx}_base_log")
                    logged = _messages(tmp_path / f"{approx}_base_log")
                run(_logged(cfg), tmp_path / f"{approx}_{n}_log")
                if _messages(tmp_path / f"{approx}_{n}_log") == logged:
                    silent.append(f"{approx}: {key}={new!r}")
    assert not silent, f"env={env}: accepted and did not change the run: {silent}"
