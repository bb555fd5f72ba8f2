"""The component registry: every registered component is reachable from the config, the
runner and the report, unknown names are refused with the known ones, and every setting is
documented."""

from __future__ import annotations

from dataclasses import fields, replace

import pytest
from omegaconf import OmegaConf

from mpq_cli import registry as R
from mpq_cli.app import CONF_DIR
from mpq_cli.config import APPROXES, ENVS, PROTOCOLS, ConfigError, field_docs, settings_help
from mpq_cli.report.figures import HEADLINE
from mpq_cli.report.kit import METHOD


def test_unknown_names_raise_with_the_known_ones():
    with pytest.raises(R.UnknownComponent, match="unknown env 'nope'; the known ones are "
                                                  "seller, pendulum, worm"):
        R.env_spec("nope")
    with pytest.raises(R.UnknownComponent, match="moving, table, batch, lspi"):
        R.approx_spec("nope")


@pytest.mark.parametrize("group, name", [("env", "nope"), ("approx", "nope")])
def test_an_unknown_option_in_a_config_is_a_config_error(compose_run, group, name):
    from omegaconf import open_dict

    from mpq_cli.config import validate

    cfg = compose_run()
    with open_dict(cfg):
        cfg[group].name = name
    with pytest.raises(ConfigError, match=rf"^{group}.name: unknown option 'nope'; choose "
                                          rf"one of .*\b(pendulum|moving)\b"):
        validate(cfg)


@pytest.mark.parametrize("name", list(R.ENVS))
def test_every_env_is_an_option_from_its_registration_alone(compose_run, name):
    spec = R.ENVS[name]
    assert issubclass(ENVS[name], spec.config) and issubclass(PROTOCOLS[name], spec.protocol)
    assert ENVS[name]().name == name == PROTOCOLS[name]().name
    assert "experiences" in {f.name for f in fields(spec.protocol)}  # the budget's default
    # env=, protocol= and agent= come from the registration: no YAML file is needed
    cfg = compose_run(f"env={name}")
    assert cfg.env.name == cfg.protocol.name == name
    for key, value in _leaves(dict(spec.agent)):
        assert OmegaConf.select(cfg.agent, key) == value, (name, key)
    assert HEADLINE[name] == spec.headline


def _leaves(tree, prefix=""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


@pytest.mark.parametrize("name", list(R.APPROXES))
def test_every_approximator_is_an_option_with_a_report_label(compose_run, name):
    spec = R.APPROXES[name]
    assert issubclass(APPROXES[name], spec.config) and APPROXES[name]().name == name
    assert compose_run(f"approx={name}").approx.name == name
    assert METHOD[name] == spec.label


def test_the_package_needs_no_yaml_for_its_components():
    """conf/ holds presets only: no component of the package has a YAML of its own, so the
    registration is the one place that makes it an option."""
    for group in ("env", "protocol", "agent", "approx"):
        assert not (CONF_DIR / group).exists(), group


@pytest.mark.parametrize("schema", [*ENVS.values(), *APPROXES.values(), *PROTOCOLS.values()],
                         ids=lambda s: s.__name__)
def test_every_setting_is_documented(schema):
    docs = field_docs(schema)
    missing = [f.name for f in fields(schema) if not docs.get(f.name)]
    assert not missing, f"{schema.__name__}: undocumented {missing}"


def test_the_help_lists_every_setting_of_the_chosen_options():
    text = settings_help("seller", "table")
    for line in ("env.price_step:", "approx.initial_value:", "protocol.eval_steps:",
                 "agent.exploration.epsilon:", "logger.every:"):
        assert line in text
    assert "(undocumented)" not in text


def test_the_schema_of_a_frozen_dataclass_is_refused():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Frozen:
        x: int = 1

    with pytest.raises(TypeError, match="not a mutable dataclass"):
        R.schema(Frozen, "frozen", __name__)


# ------------------------------------------------------------------- declared capabilities
@pytest.mark.parametrize("name", list(R.APPROXES))
def test_every_approximator_declares_what_the_runner_asks(name):
    """Batches, the tuples high-water mark and the logged counters come from the interface,
    so the runner needs no field of a concrete class."""
    from mpq_cli.envs.seller import SellerConfig, make_seller

    _, domain = make_seller(SellerConfig(max_price=10.0, start_price=None))
    spec = R.approx_spec(name)
    config = spec.config(**{"batch": {"batch_size": 36}, "lspi": {"basis": "tabular"}}.get(
        name, {}))
    approx = spec.make(domain, config, 0.5, 0.7)
    assert approx.batch_size == (36 if name == "batch" else None)
    assert approx.tuples_peak >= approx.tuples
    stats = approx.stats()
    assert stats["tuples"] == approx.tuples
    assert ({"prototypes", "leaves", "ruptures"} <= stats.keys()) == spec.tree_snapshot
    assert (approx.snapshot().get("approx") == name) or not spec.tree_snapshot


@pytest.mark.parametrize("name", list(R.ENVS))
def test_every_protocol_declares_how_batches_meet_it(name):
    from mpq_cli.protocols.base import EvaluatesEvery, ProtocolConfig

    proto = R.env_spec(name).protocol()
    assert isinstance(proto, ProtocolConfig)
    assert proto.with_experiences(7).experiences == 7
    assert proto.own_rounds == (name == "pendulum")  # it fits after rounds of its own
    if isinstance(proto, EvaluatesEvery):
        every = replace(proto, eval_every=250)
        assert every.at_batch_ends(100).eval_every == 300
        assert every.at_batch_ends(50) is every
        assert replace(proto, eval_every=0).at_batch_ends(100).eval_every == 0
    else:
        assert proto.at_batch_ends(100) is proto


def test_the_figures_split_and_mark_problems_as_the_registry_says():
    seller, pendulum = R.env_spec("seller").figures, R.env_spec("pendulum").figures
    assert seller.reference is not None and seller.reference.value == 1.0
    assert seller.oracle_q is not None and pendulum.oracle_q is None
    assert pendulum.split_by == ("env.preset",) and pendulum.reference is not None
    assert R.env_spec("worm").figures.trajectories
    assert not any(R.env_spec(n).figures.trajectories for n in R.ENVS if n != "worm")
    assert all(spec.figures.headline_label for spec in R.ENVS.values())  # axes in words
    q = seller.oracle_q({"max_price": 10.0, "name": "seller"}, 0.7)
    assert q.values.shape == (11, 11) and (q.low, q.step) == (0.0, 1.0)


# ------------------------------------------------------------ lazy tables, entry points
def test_reading_the_registry_module_loads_no_component():
    import subprocess
    import sys

    probe = ("import sys, mpq_cli.registry, mpq_cli.logfields; print(sorted(m for m in "
             "('numba', 'pymunk', 'mpq_cli.approx.moving', 'mpq_cli.protocols.seller') "
             "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


class _EntryPoint:
    """What importlib.metadata gives for one entry point, with a load() of our choosing."""

    def __init__(self, name, value, load):
        self.name, self.value, self._load, self.dist = name, value, load, None

    def load(self):
        return self._load()


def _with_entry_points(monkeypatch, *eps):
    monkeypatch.setattr(R, "entry_points", lambda group: list(eps) if group ==
                        R.ENTRY_POINTS else [])
    R._tables.cache_clear()


@pytest.fixture
def fresh_tables():
    yield
    R._tables.cache_clear()  # the next test reads the package's own tables again


def test_an_entry_point_adds_its_components(monkeypatch, fresh_tables):
    extra = replace(R.APPROXES["table"], name="table2", label="another table")
    _with_entry_points(monkeypatch, _EntryPoint("table2", "pkg.mod:SPEC", lambda: [extra]))
    assert list(R.APPROXES)[-1] == "table2" and R.approx_spec("table2") is extra
    assert "table2" in R.APPROXES and len(R.APPROXES) == len(R.BUILTIN) - len(R.ENVS) + 1


@pytest.mark.parametrize("load, message", [
    (lambda: 1 / 0, r"^entry point bad = 'pkg.mod:SPEC' \(mpq.components, package \?\): "
                    r"cannot be loaded: ZeroDivisionError: division by zero$"),
    (lambda: "spec", r"^entry point bad = 'pkg.mod:SPEC' \(.*\): names str, not an EnvSpec "
                     r"or ApproxSpec"),
    (lambda: R.APPROXES["table"], r"^entry point bad = .*: approx=table is registered "
                                  r"already, by mpq_cli.approx.table:COMPONENT$"),
])
def test_a_broken_entry_point_is_one_line_naming_it(monkeypatch, fresh_tables, load, message):
    R._tables.cache_clear()
    spec = R.APPROXES["table"] if "registered already" in message else None
    _with_entry_points(monkeypatch, _EntryPoint("bad", "pkg.mod:SPEC",
                                                (lambda: spec) if spec else load))
    with pytest.raises(R.ComponentError, match=message):
        list(R.ENVS)


@pytest.mark.filterwarnings("error")  # and Hydra's schema-matching warning is not shown
def test_a_yaml_in_conf_is_a_preset_over_the_registered_option(tmp_path):
    """conf/<group>/<name>.yaml, where there is one, is found before the option the
    registration gives, and starts from its schema: a preset, not a requirement."""
    import shutil

    from hydra import compose, initialize_config_dir

    from mpq_cli.config import register

    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf, symlinks=False)
    (conf / "env").mkdir()
    (conf / "env" / "seller.yaml").write_text(
        "defaults:\n  - /schema/env/seller@_here_\n  - _self_\nprice_step: 0.5\n")
    (conf / "agent").mkdir()
    (conf / "agent" / "worm.yaml").write_text(
        "defaults:\n  - /schema/agent/agent@_here_\n  - _self_\ngamma: 0.6\n")
    register()
    with initialize_config_dir(config_dir=str(conf), version_base="1.3", job_name="test"):
        seller = compose("config", overrides=["env=seller"])
        worm = compose("config", overrides=["env=worm"])
    assert seller.env.price_step == 0.5 and seller.env.max_price == 100.0  # over the schema
    # the preset replaces the registered agent defaults: alpha is the schema's own 0.5
    assert worm.agent.gamma == 0.6 and worm.agent.alpha == 0.5
