"""mpq: on-line Q-learning with the Moving Prototypes tree approximator.

The import name is ``mpq_cli`` (the distribution is ``mpq``). The public names below load
on first use, so ``import mpq_cli`` compiles nothing and imports neither numba nor pymunk:

    from mpq_cli import Dim, Domain, MovingConfig, MovingPrototypes

    domain = Domain(state=[Dim("competitor_price", 0, 100, 1)],
                    action=[Dim("price", 0, 100, 1)])
    agent = MovingPrototypes(domain, MovingConfig(capacity=400), alpha=0.5, gamma=0.7)
    agent.learn([100], [99], 9900.0, [98], False)
    agent.greedy([100])    # ((action coordinates...), value)

Actions: every approximator's ``learn``, ``value`` and ``greedy`` take and give an action
as its coordinates on the domain's action grid (the price 99, the gymnasium action 2);
``greedy_index`` gives the same action as its flat index on that grid (``Domain.
action_index`` / ``Domain.action_point`` convert), which is what a protocol hands to
``env.step`` when the environment's actions start at 0. See ``Approximator``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# each public name and the module that defines it, read on first use (PEP 562)
_PUBLIC: dict[str, str] = {
    "Dim": "mpq_cli.domain", "Domain": "mpq_cli.domain",
    "Approximator": "mpq_cli.approx.base", "Update": "mpq_cli.approx.base",
    "Block": "mpq_cli.approx.base",
    "MovingConfig": "mpq_cli.approx.tree_config",
    "MovingPrototypes": "mpq_cli.approx.moving",
    "PrototypeTree": "mpq_cli.approx.prototype_tree",
    "THESIS_RULES": "mpq_cli.approx.prototype_tree",
    "QTable": "mpq_cli.approx.table", "TableConfig": "mpq_cli.approx.table",
    "BatchTreeLearner": "mpq_cli.approx.batch_tree",
    "BatchTreeConfig": "mpq_cli.approx.batch_tree",
    "LSPIApproximator": "mpq_cli.approx.lspi", "LSPIConfig": "mpq_cli.approx.lspi",
    "TileCoding": "mpq_cli.approx.tiles", "TilesConfig": "mpq_cli.approx.tiles",
    "AgentConfig": "mpq_cli.agent", "ExplorationConfig": "mpq_cli.agent",
    "Explorer": "mpq_cli.agent",
    "SellerEnv": "mpq_cli.envs.seller", "SellerConfig": "mpq_cli.envs.seller",
    "PendulumEnv": "mpq_cli.envs.pendulum", "PendulumConfig": "mpq_cli.envs.pendulum",
    "WormEnv": "mpq_cli.envs.worm", "WormConfig": "mpq_cli.envs.worm",
    "GridWorldEnv": "mpq_cli.envs.gridworld", "GridWorldConfig": "mpq_cli.envs.gridworld",
    "GymConfig": "mpq_cli.envs.gym_adapter", "gym_domain": "mpq_cli.envs.gym_adapter",
    "learn_gym": "mpq_cli.loop",
    # writing a component of your own (docs/design.md, "Adding a component")
    "EnvSpec": "mpq_cli.registry", "ApproxSpec": "mpq_cli.registry",
    "FigureSpec": "mpq_cli.registry", "Reference": "mpq_cli.registry",
    "LogFields": "mpq_cli.logfields",
    "ProtocolConfig": "mpq_cli.protocols.base", "EvaluatesEvery": "mpq_cli.protocols.base",
    "Outcome": "mpq_cli.protocols.base", "Recorder": "mpq_cli.protocols.base",
    "run_online": "mpq_cli.protocols.online",
    "Interval": "mpq_cli.constraints", "Options": "mpq_cli.constraints",
    "FieldError": "mpq_cli.constraints", "check": "mpq_cli.constraints",
}

__all__ = [
    "__version__",
    "Dim", "Domain", "Approximator", "Update", "Block", "MovingConfig", "MovingPrototypes",
    "PrototypeTree", "THESIS_RULES", "QTable", "TableConfig", "BatchTreeLearner",
    "BatchTreeConfig", "LSPIApproximator", "LSPIConfig", "TileCoding", "TilesConfig",
    "AgentConfig", "ExplorationConfig", "Explorer", "SellerEnv", "SellerConfig", "PendulumEnv",
    "PendulumConfig", "WormEnv", "WormConfig", "GridWorldEnv", "GridWorldConfig", "GymConfig",
    "gym_domain", "learn_gym",
    "EnvSpec", "ApproxSpec", "FigureSpec", "Reference", "LogFields", "ProtocolConfig",
    "EvaluatesEvery", "Outcome", "Recorder", "run_online", "Interval", "Options", "FieldError",
    "check",
]
# (a literal list, for linters and type checkers; tests/test_package.py checks it is _PUBLIC)


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'mpq_cli' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # read once: the next look-up is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))


if TYPE_CHECKING:  # what type checkers and editors see; never run
    from mpq_cli.agent import AgentConfig, ExplorationConfig, Explorer
    from mpq_cli.approx.base import Approximator, Block, Update
    from mpq_cli.approx.batch_tree import BatchTreeConfig, BatchTreeLearner
    from mpq_cli.approx.lspi import LSPIApproximator, LSPIConfig
    from mpq_cli.approx.moving import MovingPrototypes
    from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
    from mpq_cli.approx.table import QTable, TableConfig
    from mpq_cli.approx.tiles import TileCoding, TilesConfig
    from mpq_cli.approx.tree_config import MovingConfig
    from mpq_cli.constraints import FieldError, Interval, Options, check
    from mpq_cli.domain import Dim, Domain
    from mpq_cli.envs.gridworld import GridWorldConfig, GridWorldEnv
    from mpq_cli.envs.gym_adapter import GymConfig, gym_domain
    from mpq_cli.envs.pendulum import PendulumConfig, PendulumEnv
    from mpq_cli.envs.seller import SellerConfig, SellerEnv
    from mpq_cli.envs.worm import WormConfig, WormEnv
    from mpq_cli.logfields import LogFields
    from mpq_cli.loop import learn_gym
    from mpq_cli.protocols.base import EvaluatesEvery, Outcome, ProtocolConfig, Recorder
    from mpq_cli.protocols.online import run_online
    from mpq_cli.registry import ApproxSpec, EnvSpec, FigureSpec, Reference
