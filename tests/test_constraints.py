"""Validation by declared constraints: every config class states what each field allows,
one function checks it, and the error names the field by its own attribute, so the key a
user sees never depends on the wording of a message."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from mpq_cli import registry as R
from mpq_cli.agent import AgentConfig, ExplorationConfig
from mpq_cli.config import ConfigError, LoggerConfig, keyed
from mpq_cli.constraints import FieldError, Interval, Options, check_value

CONFIGS = sorted({*(s.config for s in R.ENVS.values()), *(s.protocol for s in R.ENVS.values()),
                  *(s.config for s in R.APPROXES.values()), AgentConfig, ExplorationConfig,
                  LoggerConfig}, key=lambda c: c.__name__)


@pytest.mark.parametrize("constraint, good, bad, text", [
    (Interval(int, 1), [1, 7, np.int64(3)], [0, -1, 2.0, True, None, "1"], "an integer >= 1"),
    (Interval(float, 0, 1, closed="right"), [1, 0.5, 1e-9], [0, 1.5, math.nan, True],
     "a number in (0, 1]"),
    (Interval(float, 0, closed="neither"), [1e-9, 3], [0, -1, math.inf], "a finite number > 0"),
    (Interval(float), [-1e300, 0, np.float32(2)], [math.nan, -math.inf, "0"], "a finite number"),
    (Interval(int, 1, none=True), [None, 1], [0], "an integer >= 1 or null"),
    (Options(("a", "b")), ["a", "b"], ["c", None, 1], "one of 'a', 'b'"),
])
def test_each_constraint_allows_what_it_says(constraint, good, bad, text):
    assert str(constraint) == text
    assert all(constraint.allows(v) for v in good)
    assert not any(constraint.allows(v) for v in bad)
    with pytest.raises(FieldError) as info:
        check_value("knob", bad[0], constraint)
    assert info.value.key == "knob" and str(info.value) == f"knob: must be {text}, got {bad[0]!r}"


def _outside(constraint: Interval | Options) -> object:
    if isinstance(constraint, Options):
        return "no-such-option"
    if constraint.low is not None:
        return constraint.low - 1
    if constraint.high is not None:
        return constraint.high + 1
    return math.nan if constraint.kind is float else "x"


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.__name__)
def test_every_declared_constraint_is_checked_and_names_its_field(config):
    own = {f.name for f in fields(config)}
    declared = getattr(config, "constraints", {})
    assert declared or not own, f"{config.__name__} has settings but declares no constraints"
    assert set(declared) <= own, "a constraint on a field the class does not have"
    config()  # the defaults are allowed
    for name, constraint in declared.items():
        with pytest.raises(FieldError) as info:
            config(**{name: _outside(constraint)})
        assert info.value.key == name and info.value.group is None


def test_the_key_comes_from_the_error_never_from_its_text():
    # a message that starts with another field's name still blames the field it names
    err = keyed("approx", FieldError("memory", "tilings (8) is more than it"))
    assert isinstance(err, ConfigError) and str(err) == "approx.memory: tilings (8) is more than it"
    # a nested field gets its path; an index stays on it; another group's key stands alone
    assert str(keyed("agent", FieldError("epsilon", "must be ..."), AgentConfig)) == \
        "agent.exploration.epsilon: must be ..."
    assert str(keyed("env", FieldError("bounds[1]", "needs low < high"))) == \
        "env.bounds[1]: needs low < high"
    assert str(keyed("protocol", FieldError("batch_size", "is no grid", group="approx"))) == \
        "approx.batch_size: is no grid"
    # a plain ValueError names only its group, whatever its first word
    assert str(keyed("approx", ValueError("capacity is fine, the domain is not"))) == \
        "approx: capacity is fine, the domain is not"
