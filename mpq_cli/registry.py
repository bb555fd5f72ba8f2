"""Every component ``mpq run`` can put together, each registered once.

An environment brings its config class, the factory that makes it and the learners' domain
over it, its protocol (config class and runner), the evaluation figure it is judged by and
what its evaluations log; an approximator brings its config class, its factory, how the
report names it and what its snapshots log. Each declares all of it in one
:class:`EnvSpec` or :class:`ApproxSpec`, next to its code. The config store
(``mpq_cli.config``), the runner, the log schemas and the report read these tables, so
adding a component is its module and its registration: no YAML file is needed, and a
``conf/<group>/<name>.yaml`` is only a preset over the registered defaults.

The tables are filled on first use, not at import: from :data:`BUILTIN`, then from every
installed package's entry points in the group ``mpq.components`` (:data:`ENTRY_POINTS`),
each naming one spec or a sequence of specs. So ``import mpq_cli.registry`` loads no
component, and a package that ships an entry point adds its components to ``mpq run``,
the report and the tests' loops over the registry.

Each entry's ``smoke`` overrides shrink a run to about a second; the tests run every
environment with every approximator through ``run(cfg)`` on them.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, is_dataclass, make_dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from mpq_cli.logfields import LogFields

if TYPE_CHECKING:
    from mpq_cli.approx.base import Approximator
    from mpq_cli.domain import Domain
    from mpq_cli.envs.seller import PriceGridQ
    from mpq_cli.protocols.base import ProtocolRunner

__all__ = ["APPROXES", "BUILTIN", "ENTRY_POINTS", "ENVS", "ApproxSpec", "ComponentError",
           "EnvSpec", "FigureSpec", "LogFields", "Reference", "UnknownComponent",
           "approx_spec", "env_spec", "schema"]

EnvFactory = Callable[[Any], "tuple[Any, Domain]"]
"""``make(config) -> (environment, domain)``."""
ApproxFactory = Callable[["Domain", Any, float, float], "Approximator"]
"""``make(domain, config, alpha, gamma) -> approximator``."""


class UnknownComponent(ValueError):
    """A name that is not registered; the message lists the registered ones."""


class ComponentError(RuntimeError):
    """A registration that cannot be read (an entry point that fails to load, a name taken
    twice); the message is one line naming the entry point."""


@dataclass(frozen=True)
class Reference:
    """A dotted line on an environment's learning curves: at ``value``, or where the runs'
    setting ``setting`` puts it (drawn only when every run drawn has the same value)."""

    caption: str
    """What the line is, in the figure's caption ("the best response (1)")."""
    value: float | None = None
    setting: str | None = None


@dataclass(frozen=True)
class FigureSpec:
    """What the report's figures know of one environment's runs."""

    headline_label: str = ""
    """The headline result in words with its unit, for an axis ("" : the result's key)."""
    split_by: tuple[str, ...] = ()
    """Settings whose every value is a problem of its own, with figures of its own (the
    pendulum's ``env.preset``, a gymnasium ``env.id``)."""
    panel_by: tuple[str, ...] = ()
    """Settings whose every value gets a panel of its own in the learning-curve and tuples
    figures, side by side on one y axis (the seller's ``protocol.sampling``)."""
    apart: tuple[tuple[str, str, str], ...] = ()
    """``(experiment, slug, title)``: experiments whose runs are drawn apart from the
    environment's others, all those sharing a slug together (the seller's Table 4.2
    batches)."""
    reference: Reference | None = None
    """The headline's dotted reference line, if it has one."""
    oracle_q: Callable[[Mapping[str, Any], float], PriceGridQ] | None = None
    """``oracle_q(env settings, gamma)``: the true Q on the problem's 2-D grid, drawn beside
    the learned one (the seller's Q* by value iteration on its known market)."""
    trajectories: bool = False
    """Whether the final evaluation logs the greedy policy's paths, drawn as a figure."""
    dims: Mapping[str, str] = field(default_factory=dict)
    """The Q maps' axis labels: each state or action dimension's name in words with its unit
    ("competitor_price": "competitor's price ($)"); a name it lacks is drawn as it is."""
    value_label: str = "Q"
    """What Q is in this problem, with its unit, for the Q maps' colour bar."""


@dataclass(frozen=True, kw_only=True)  # rows say which field each value is
class EnvSpec:
    """One environment (``env=<name>``) and the protocol that runs it
    (``protocol=<name>``)."""

    name: str
    config: type
    """Its settings, a dataclass: the ``env.*`` keys."""
    make: EnvFactory
    protocol: type
    """The protocol's settings, a dataclass (``protocol.*``) deriving from
    :class:`~mpq_cli.protocols.base.ProtocolConfig`, whose ``experiences`` default is the
    protocol's own budget."""
    run: ProtocolRunner
    headline: str
    """The evaluation result a run is judged by first (progress bar, log, learning curves)."""
    eval: LogFields
    """The fields of its ``/eval`` messages (the log's closed schema is built from these)."""
    agent: Mapping[str, Any] = field(default_factory=dict)
    """The ``agent.*`` defaults of ``agent=<name>`` (the option ``env=<name>`` chooses), as
    a nested mapping: ``{"gamma": 0.9, "exploration": {"epsilon": 0.2}}``."""
    smoke: tuple[str, ...] = ()
    """Overrides that shrink a run to about a second (the tests' end-to-end runs)."""
    prepare: Callable[[Any, Any, Any, Approximator], Any] | None = None
    """``prepare(protocol, env_config, env, approx) -> protocol``: settings the protocol
    can only take once the environment and the learner exist; raises ValueError."""
    terminates: bool | None = None
    """Whether the problem has terminal states: True where episodes end in one (a goal, a
    fall), False for a continuing task, where ``agent.gamma`` must be below 1 (its
    undiscounted returns are unbounded), None where it depends (a gymnasium id)."""
    figures: FigureSpec = FigureSpec()
    """What the report's figures know of its runs."""


@dataclass(frozen=True, kw_only=True)
class ApproxSpec:
    """One Q-function approximator (``approx=<name>``)."""

    name: str
    config: type
    """Its settings, a dataclass: the ``approx.*`` keys."""
    make: ApproxFactory
    label: str
    """What the report calls it."""
    colour: str
    """Its colour in the report's figures (a matplotlib colour)."""
    snapshot: LogFields
    """The fields its ``snapshot()`` adds to ``/approx/snapshot`` (beside ``index``,
    ``approx``, ``config`` and ``tuples``, which every snapshot has)."""
    stats: LogFields | None = None
    """The counters its ``stats()`` adds to ``/approx/stats`` beside ``tuples``, if any."""
    smoke: tuple[str, ...] = ()
    """Overrides that shrink a run to about a second."""
    prepare: Callable[[Any, Approximator, str | None], Any] | None = None
    """``prepare(protocol, approx, given) -> protocol``: what the learner needs of the
    protocol (``given``: ``"agent.experiences"`` where the config gives the budget, None
    where the protocol's own default stands); raises ValueError, its message starting with
    the key it names."""
    tree_snapshot: bool = False
    """Whether its /approx/snapshot is a prototype tree, which the report draws as a Q map."""


# ------------------------------------------------------------------------ the registry
BUILTIN = (
    "mpq_cli.protocols.seller:COMPONENT", "mpq_cli.protocols.pendulum:COMPONENT",
    "mpq_cli.protocols.worm:COMPONENT", "mpq_cli.protocols.gridworld:COMPONENT",
    "mpq_cli.protocols.gym:COMPONENT",
    "mpq_cli.approx.moving:COMPONENT", "mpq_cli.approx.table:COMPONENT",
    "mpq_cli.approx.batch_tree:COMPONENT", "mpq_cli.approx.lspi:COMPONENT",
    "mpq_cli.approx.tiles:COMPONENT",
)
"""The package's own components, as ``module:attribute`` (the form of an entry point), in
the order the report lists them."""

ENTRY_POINTS = "mpq.components"
"""The entry-point group other packages register components in: each entry point names an
:class:`EnvSpec`, an :class:`ApproxSpec` or a sequence of them, e.g. in pyproject.toml::

    [project.entry-points."mpq.components"]
    mywalk = "my_package.walk:COMPONENT"
"""


def _specs(value: Any, where: str) -> list[EnvSpec | ApproxSpec]:
    items = value if isinstance(value, (list, tuple)) else [value]
    for item in items:
        if not isinstance(item, (EnvSpec, ApproxSpec)):
            raise ComponentError(f"{where}: names {type(item).__name__}, not an EnvSpec or "
                                 f"ApproxSpec (mpq_cli.registry)")
    return list(items)


@functools.cache
def _tables() -> dict[type, dict[str, Any]]:
    """Every registered component by kind and name: the package's, then the entry
    points' (sorted by name, so the order does not depend on the install order)."""
    found: list[tuple[str, Any]] = []
    for ref in BUILTIN:
        module, _, attr = ref.partition(":")
        found.append((ref, getattr(importlib.import_module(module), attr)))
    for ep in sorted(entry_points(group=ENTRY_POINTS), key=lambda e: (e.name, e.value)):
        where = f"entry point {ep.name} = {ep.value!r} ({ENTRY_POINTS}, package {_dist(ep)})"
        try:
            found.append((where, ep.load()))
        except Exception as exc:  # a broken plugin: one line naming it, not a traceback
            raise ComponentError(f"{where}: cannot be loaded: {type(exc).__name__}: "
                                 f"{exc}") from exc
    tables: dict[type, dict[str, Any]] = {EnvSpec: {}, ApproxSpec: {}}
    owner: dict[tuple[type, str], str] = {}
    for where, value in found:
        for spec in _specs(value, where):
            kind = type(spec)
            if spec.name in tables[kind]:
                group = "env" if kind is EnvSpec else "approx"
                raise ComponentError(f"{where}: {group}={spec.name} is registered already, by "
                                     f"{owner[kind, spec.name]}")
            tables[kind][spec.name] = spec
            owner[kind, spec.name] = where
    return tables


def _dist(ep: Any) -> str:
    dist = getattr(ep, "dist", None)
    return str(getattr(dist, "name", None) or "?")


T = TypeVar("T")


class _Registered(Mapping[str, T]):
    """A read-only view of one kind of component, filled on first use."""

    def __init__(self, kind: type) -> None:
        self._kind = kind

    def _table(self) -> dict[str, T]:
        return _tables()[self._kind]

    def __getitem__(self, name: str) -> T:
        return self._table()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._table())

    def __len__(self) -> int:
        return len(self._table())

    def __repr__(self) -> str:
        return f"{{{', '.join(self._table())}}}"


ENVS: Mapping[str, EnvSpec] = _Registered(EnvSpec)
"""The environments, by ``env=`` name."""

APPROXES: Mapping[str, ApproxSpec] = _Registered(ApproxSpec)
"""The approximators, by ``approx=`` name, in the order the report lists them."""


def _lookup(table: Mapping[str, Any], kind: str, name: str) -> Any:
    try:
        return table[name]
    except KeyError:
        raise UnknownComponent(f"unknown {kind} {name!r}; the known ones are "
                               f"{', '.join(table)}") from None


def env_spec(name: str) -> EnvSpec:
    """The environment registered as ``name``; UnknownComponent lists the known ones."""
    return _lookup(ENVS, "env", name)


def approx_spec(name: str) -> ApproxSpec:
    """The approximator registered as ``name``; UnknownComponent lists the known ones."""
    return _lookup(APPROXES, "approx", name)


# ---------------------------------------------------------------------------- schemas
def schema(config: type, name: str, module: str) -> type:
    """The Hydra schema of one option: ``config`` itself plus its ``name`` (the option's
    name, fixed), as a subclass, so every field keeps its one definition and its docs.
    ``module`` must hold the class under its ``__name__`` (sweep workers unpickle it).
    The fields ``config.runtime_fields`` names are left out: the runner sets them."""
    params = getattr(config, "__dataclass_params__", None)
    if not is_dataclass(config) or params is None or params.frozen:
        # Hydra cannot override the fields of a frozen dataclass
        raise TypeError(f"{config!r} is not a mutable dataclass")
    # a field the runner fills in (ProtocolConfig.runtime_fields: the budget) is a class
    # variable of the schema, which hides it from Hydra, --help and the config's keys
    hidden = [(f, ClassVar[Any], getattr(config, f, None))
              for f in getattr(config, "runtime_fields", ())]
    made = make_dataclass(f"{config.__name__}Option",
                          [("name", str, field(default=name)), *hidden],
                          bases=(config,),
                          namespace={"__doc__": f"``{name}``: {config.__doc__ or ''}"})
    made.__module__ = module
    return made

