"""Every component ``mpq run`` can put together, each registered once.

An environment brings its config class, the factory that makes it and the learners' domain
over it, its protocol (config class and runner) and the evaluation figure it is judged by;
an approximator brings its config class, its factory and how the report names it. The
config store (``mpq_cli.config``), the runner, the report and the tests read these tables,
so adding a component is its module, one entry here and one YAML file in ``conf/``.

Each entry's ``smoke`` overrides shrink a run to about a second; the tests run every
environment with every approximator through ``run(cfg)`` on them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, is_dataclass, make_dataclass, replace
from typing import Any

from mpq_cli.approx.base import Approximator, check_memory
from mpq_cli.approx.batch_tree import BatchTreeConfig, BatchTreeLearner
from mpq_cli.approx.lspi import LSPIConfig, make_lspi
from mpq_cli.approx.moving import MovingConfig, MovingPrototypes
from mpq_cli.approx.table import QTable, TableConfig
from mpq_cli.approx.tiles import TileCoding, TilesConfig
from mpq_cli.constraints import FieldError
from mpq_cli.domain import Domain
from mpq_cli.envs.gridworld import GridWorldConfig, make_gridworld
from mpq_cli.envs.gym_adapter import GymConfig, make_gym
from mpq_cli.envs.pendulum import PendulumConfig, make_pendulum
from mpq_cli.envs.seller import PriceGridQ, SellerConfig, check_price, make_seller, oracle_q
from mpq_cli.envs.worm import WormConfig, make_worm
from mpq_cli.protocols.base import ProtocolConfig, ProtocolRunner
from mpq_cli.protocols.gridworld import GridWorldProtocolConfig, run_gridworld
from mpq_cli.protocols.gym import GymProtocolConfig, run_gym
from mpq_cli.protocols.pendulum import (
    THESIS_LSPI_SAMPLES,
    PendulumProtocolConfig,
    run_pendulum,
)
from mpq_cli.protocols.seller import (
    GRID_SAMPLINGS,
    SellerProtocolConfig,
    check_grid,
    grid_step_for,
    run_seller,
)
from mpq_cli.protocols.worm import WormProtocolConfig, run_worm

log = logging.getLogger(__name__)

__all__ = ["APPROXES", "ENVS", "ApproxSpec", "EnvSpec", "FigureSpec", "Reference",
           "UnknownComponent", "approx_spec", "env_spec", "schema"]

EnvFactory = Callable[[Any], tuple[Any, Domain]]
"""``make(config) -> (environment, domain)``."""
ApproxFactory = Callable[[Domain, Any, float, float], Approximator]
"""``make(domain, config, alpha, gamma) -> approximator``."""


class UnknownComponent(ValueError):
    """A name that is not registered; the message lists the registered ones."""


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
    """The protocol's settings, a dataclass with an ``experiences`` budget: ``protocol.*``."""
    run: ProtocolRunner
    headline: str
    """The evaluation result a run is judged by first (progress bar, log, learning curves)."""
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
    smoke: tuple[str, ...] = ()
    """Overrides that shrink a run to about a second."""
    prepare: Callable[[Any, Approximator, str | None], Any] | None = None
    """``prepare(protocol, approx, given) -> protocol``: what the learner needs of the
    protocol (``given``: the key that gives the budget, ``agent.experiences`` or
    ``protocol.experiences``, or None where the protocol's own default stands); raises
    ValueError, its message starting with the key it names."""
    tree_snapshot: bool = False
    """Whether its /approx/snapshot is a prototype tree, which the report draws as a Q map."""


# ------------------------------------------------------------------ protocol preparation
def _seller_grid(proto: SellerProtocolConfig, env_config: SellerConfig, env: Any,
                 approx: Approximator) -> SellerProtocolConfig:
    """The evaluation's start checked against the price grid, and the "grid" samplings'
    step: given, or one whole batch of a batch learner."""
    check_price("eval_start", proto.eval_start, env_config)
    if proto.sampling not in GRID_SAMPLINGS:
        return proto
    step = proto.grid_step
    if step is None:  # a batch learner's batch is one whole grid
        step = grid_step_for(len(env.prices), approx.batch_size)
    check_grid(len(env.prices), step)  # "grid_step must divide ...": the runner adds the group
    return replace(proto, grid_step=step)


def _pendulum_thesis(proto: PendulumProtocolConfig, env_config: PendulumConfig, env: Any,
                     approx: Approximator) -> PendulumProtocolConfig:
    if not proto.thesis_experiences:
        return proto
    return replace(proto, experiences=THESIS_LSPI_SAMPLES[env_config.preset])


def _whole_batches(proto: ProtocolConfig, approx: Approximator,
                   given: str | None) -> ProtocolConfig:
    """A batch learner's budget is whole batches (thesis A.4): a partial last batch would
    replace the model with a tree fitted on the remainder alone. So where the config gives
    no budget, the protocol feeds ``batch_size * (1 + extra_iterations)`` experiences; a
    budget given (by the key ``given``) is fed as it is, and ``extra_iterations`` set
    beside it must agree with it. Evaluations fall on batch boundaries: one mid-batch would
    fit the partial batch (D28) and so change what the learner does. A protocol that fits
    after every round of its own (``own_rounds``) is left alone. A budget in whole batches
    that differs from the protocol's, and a partial last batch, are each one line of the
    run's log."""
    assert isinstance(approx, BatchTreeLearner)  # its prepare: registered with it below
    if proto.own_rounds:
        return proto
    size, extra = int(approx.config.batch_size), int(approx.config.extra_iterations)
    whole = int(approx.total_experiences)
    if given is None:
        if proto.experiences != whole:
            log.info("approx=batch: budget %s experiences, %s (approx.batch_size x (1 + "
                     "approx.extra_iterations)), instead of protocol.experiences=%s; "
                     "agent.experiences sets it exactly", f"{whole:,}",
                     _batches(1 + extra, size), f"{proto.experiences:,}")
        proto = proto.with_experiences(whole)
    elif extra > 0 and proto.experiences != whole:
        raise FieldError("extra_iterations", f"{extra} makes the budget {whole:,} experiences "
                         f"({_batches(1 + extra, size)}), which conflicts with "
                         f"{given}={proto.experiences}; give one of them")
    elif proto.experiences % size:
        full, part = divmod(int(proto.experiences), size)
        split = (f"{_batches(full, size)} and a partial one of {part:,}, whose tree, "
                 f"fitted on those alone at the end, replaces the model" if full else
                 f"less than one batch of {size:,} (approx.batch_size): its one tree is "
                 f"fitted at the end")
        log.warning("approx=batch: the budget of %s experiences (%s) is %s",
                    f"{proto.experiences:,}", given, split)
    rows = min(size, int(proto.experiences))  # the most experiences stored at once
    check_memory("batch_size", f"{size:,} stores {rows:,} experiences at once, which",
                 approx.held_bytes(rows), "choose a smaller approx.batch_size", group="approx")
    return proto.at_batch_ends(size)


def _batches(n: int, size: int) -> str:
    return f"{n:,} whole batch{'' if n == 1 else 'es'} of {size:,}"


# ------------------------------------------------------------------------ the registry
_WORM_SMOKE = ("agent.experiences=30", "protocol.eval_every=15", "protocol.eval_steps=5",
               "protocol.eval_headings=1", "env.substeps_per_cycle=10",
               "protocol.reference_cycles=1")

_SELLER_FIGURES = FigureSpec(
    headline_label="fraction of the best response's profit (300 greedy steps)",
    panel_by=("protocol.sampling",),
    apart=(("table4_2", "seller_table4_2", "seller, Table 4.2 batches"),
           ("table4_2_grid", "seller_table4_2", "seller, Table 4.2 batches")),
    reference=Reference("the best response (1)", value=1.0), oracle_q=oracle_q,
    dims={"competitor_price": "competitor's price ($)", "price": "own price ($)"},
    value_label="Q: discounted profit ($)")

ENVS: dict[str, EnvSpec] = {spec.name: spec for spec in (
    EnvSpec(name="seller", config=SellerConfig, make=make_seller,
            protocol=SellerProtocolConfig, run=run_seller, headline="fraction_of_best",
            smoke=("agent.experiences=300",), prepare=_seller_grid, terminates=False,
            figures=_SELLER_FIGURES),
    EnvSpec(name="pendulum", config=PendulumConfig, make=make_pendulum,
            protocol=PendulumProtocolConfig, run=run_pendulum, headline="balance_steps",
            smoke=("agent.experiences=216", "protocol.eval_episodes=2",
                   "protocol.eval_cap=50"),
            prepare=_pendulum_thesis, terminates=True,
            figures=FigureSpec("balance steps per evaluation episode (mean)",
                               split_by=("env.preset",), reference=Reference(
                "the evaluation's step cap", setting="protocol.eval_cap"),
                dims={"angle": "pole angle (rad)", "velocity": "angular velocity (rad/s)",
                      "action": "force (push left, none, push right)"},
                value_label="Q: discounted reward (-1 at a fall)")),
    EnvSpec(name="worm", config=WormConfig, make=make_worm, protocol=WormProtocolConfig,
            run=run_worm, headline="speed", smoke=_WORM_SMOKE, terminates=False,
            figures=FigureSpec(
                "speed: mean reward per step (m)", trajectories=True,
                dims={"heading_bin": "heading (bin of 10)", "gait": "gait (index of 75)"},
                value_label="Q: discounted progress (m)")),
    EnvSpec(name="gridworld", config=GridWorldConfig, make=make_gridworld,
            protocol=GridWorldProtocolConfig, run=run_gridworld, headline="return",
            smoke=("agent.experiences=200",), terminates=True,
            figures=FigureSpec("return per evaluation episode")),
    EnvSpec(name="gym", config=GymConfig, make=make_gym, protocol=GymProtocolConfig,
            run=run_gym, headline="return",
            smoke=("agent.experiences=300", "protocol.eval_every=150",
                   "protocol.eval_episodes=1", "protocol.max_episode_steps=50"),
            figures=FigureSpec("return per evaluation episode", split_by=("env.id",))),
)}
"""The environments, by ``env=`` name."""

APPROXES: dict[str, ApproxSpec] = {spec.name: spec for spec in (
    ApproxSpec(name="moving", config=MovingConfig, make=MovingPrototypes,
               label="Moving Prototypes", colour="tab:blue", tree_snapshot=True),
    ApproxSpec(name="table", config=TableConfig, make=QTable, label="explicit table",
               colour="tab:orange"),
    ApproxSpec(name="batch", config=BatchTreeConfig, make=BatchTreeLearner,
               label="batch (regression tree)", colour="tab:green",
               smoke=("approx.batch_size=50", "approx.sweeps=2"), prepare=_whole_batches),
    ApproxSpec(name="lspi", config=LSPIConfig, make=make_lspi, label="LSPI", colour="tab:red"),
    ApproxSpec(name="tiles", config=TilesConfig, make=TileCoding, label="tile coding (CMAC)",
               colour="tab:purple"),
)}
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
    ``module`` must hold the class under its ``__name__`` (sweep workers unpickle it)."""
    params = getattr(config, "__dataclass_params__", None)
    if not is_dataclass(config) or params is None or params.frozen:
        # Hydra cannot override the fields of a frozen dataclass
        raise TypeError(f"{config!r} is not a mutable dataclass")
    made = make_dataclass(f"{config.__name__}Option", [("name", str, field(default=name))],
                          bases=(config,),
                          namespace={"__doc__": f"``{name}``: {config.__doc__ or ''}"})
    made.__module__ = module
    return made

