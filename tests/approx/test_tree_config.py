"""Each tree setting is one declaration in MovingConfig: its constraint, the kernels' slot and
option codes, what allocate writes and the log schema all come from it."""

from __future__ import annotations

import inspect
from dataclasses import fields, replace

import pytest

from mpq_cli.approx import moving
from mpq_cli.approx._tree import layout
from mpq_cli.approx.moving import MovingPrototypes
from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
from mpq_cli.approx.tree_config import KERNEL, MovingConfig, kernel_value
from mpq_cli.constraints import FieldError, Options
from mpq_cli.domain import Dim, Domain
from mpq_cli.log.schemas import SCHEMAS, TOPIC_SNAPSHOT

DOMAIN = Domain([Dim("s", 0, 6, 1)], [Dim("a", 0, 3, 1)])


def test_every_setting_declares_what_it_allows():
    assert set(MovingConfig.constraints) == {f.name for f in fields(MovingConfig)}


def test_the_slots_are_distinct_and_fill_the_arrays():
    ints = [KERNEL.slot(n) for n in (*KERNEL.fixed, *KERNEL.ints)]
    assert sorted(ints) == list(range(layout.SETTINGS_SIZE))
    floats = [KERNEL.slot(n) for n in KERNEL.floats]
    assert sorted(floats) == list(range(layout.FP_BTH))


def test_allocate_writes_each_setting_where_the_kernels_read_it():
    cfg = MovingConfig(capacity=40, fallback="counts", rupture="halve", make_room="global",
                       breaking_threshold=0.2, merging_threshold=0.07, rupture_evidence=3)
    t = PrototypeTree(DOMAIN, cfg)._arrays
    for name in KERNEL.ints:
        assert t.settings[KERNEL.slot(name)] == kernel_value(cfg, name), name
    for name in KERNEL.floats:
        assert t.fp[KERNEL.slot(name)] == getattr(cfg, name), name
    # the names the kernels use are those slots and codes
    assert t.settings[layout.SET_FALLBACK] == layout.FALLBACK_COUNTS
    assert t.settings[layout.SET_RUPTURE] == layout.RUPTURE_HALVE
    assert t.settings[layout.SET_ROOM] == layout.ROOM_GLOBAL
    assert t.settings[layout.SET_EVIDENCE] == 3
    assert t.fp[layout.FP_M0] == 0.07
    assert t.settings[layout.SET_NSTATE] == 1


def test_every_option_has_its_code():
    for name, values in KERNEL.options.items():
        assert [KERNEL.code(name, v) for v in values] == list(range(len(values)))
        assert isinstance(MovingConfig.constraints[name], Options)


def test_the_tree_and_the_learner_take_one_config_with_one_set_of_defaults():
    assert PrototypeTree(DOMAIN).config == MovingConfig()
    assert MovingPrototypes(DOMAIN).tree.config == MovingConfig()
    tree = PrototypeTree(DOMAIN, THESIS_RULES, capacity=64)
    assert tree.config == replace(THESIS_RULES, capacity=64)
    with pytest.raises(TypeError, match="capcity"):
        PrototypeTree(DOMAIN, capcity=64)
    with pytest.raises(FieldError, match="fallback"):
        PrototypeTree(DOMAIN, fallback="nearest")
    with pytest.raises(FieldError, match="capacity"):  # below one leaf's 2**d corners
        PrototypeTree(DOMAIN, capacity=3)


def test_the_log_schema_of_a_snapshots_config_comes_from_the_declarations():
    config = SCHEMAS[TOPIC_SNAPSHOT][1]["properties"]["config"]["properties"]
    for name, allows in MovingConfig.constraints.items():
        if isinstance(allows, Options):
            assert config[name]["enum"] == list(allows.values), name
    assert config["capacity"] == {"type": "integer", "minimum": 0}


def test_the_learner_updates_through_the_trees_public_methods():
    agent = MovingPrototypes(DOMAIN, MovingConfig(capacity=40), alpha=1.0, gamma=0.5)
    up = agent.learn([2], [1], 4.0, [3], False)
    assert up.delta == 4.0 and up.applied
    assert agent.value([2], [1]) == pytest.approx(4.0)
    # the learner reaches the tree through its public methods only
    assert "_arrays" not in inspect.getsource(moving)
