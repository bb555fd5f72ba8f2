"""The structured configs behind ``mpq run``: one schema per config-group option, registered
in Hydra's ConfigStore so that composition type-checks every value and rejects unknown keys,
and :func:`validate`, which turns a composed config into typed settings and range-checks them.

Each group file in ``conf/`` starts from its schema (``defaults: [/schema/<group>/<option>@_here_,
_self_]``),
so the YAML only states what differs from the dataclass defaults, and the dataclasses stay
the one place where a setting is defined and documented.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpq_cli.agent import AgentConfig
from mpq_cli.approx.batch_tree import BatchTreeConfig
from mpq_cli.approx.lspi import LSPIConfig
from mpq_cli.approx.moving import MovingConfig
from mpq_cli.approx.table import TableConfig
from mpq_cli.envs.gym_adapter import GymConfig
from mpq_cli.envs.pendulum import EXPERIMENTS, PendulumConfig
from mpq_cli.envs.worm import WormConfig
from mpq_cli.protocols.gridworld import GridWorldProtocolConfig
from mpq_cli.protocols.gym import GymProtocolConfig
from mpq_cli.protocols.pendulum import PendulumProtocolConfig
from mpq_cli.protocols.seller import SellerProtocolConfig
from mpq_cli.protocols.worm import WormProtocolConfig

__all__ = ["ConfigError", "LoggerConfig", "Settings", "register", "validate"]


class ConfigError(ValueError):
    """A config value the run cannot start with; the message is one line naming the key."""


# ------------------------------------------------------------------------------ env schemas
@dataclass
class SellerEnvSchema:
    """``env=seller``: the price war of thesis 4.1 (``mpq_cli.envs.seller.SellerEnv``)."""

    name: str = "seller"
    """The option's name (fixed)."""
    shoppers: int = 90
    """Buyers who always buy from the cheaper store."""
    random_buyers_count: int = 10
    """Buyers who pick a store at random."""
    cost: float = 0.0
    """The seller's unit cost ($)."""
    max_price: float = 100.0
    """The highest price ($); prices run from price_step to max_price."""
    price_step: float = 1.0
    """The price grid's step ($): 1 is the thesis's 101 x 101 grid."""
    random_buyers: str = "expected"
    """"expected": random buyers at their expectation (deterministic rewards, as the
    thesis's profit formula); "sampled": a binomial draw each step."""

    def __post_init__(self) -> None:
        if self.random_buyers not in ("expected", "sampled"):
            raise ValueError(f"random_buyers must be 'expected' or 'sampled', "
                             f"got {self.random_buyers!r}")
        if self.shoppers < 0 or self.random_buyers_count < 0:
            raise ValueError("shoppers and random_buyers_count must be >= 0")
        if not (self.price_step > 0 and self.max_price > self.price_step):
            raise ValueError("need price_step > 0 and max_price > price_step")


_P = PendulumConfig()


@dataclass
class PendulumEnvSchema:
    """``env=pendulum``: the inverted pendulum on a cart (thesis 4.2,
    ``mpq_cli.envs.pendulum.PendulumEnv``) and the learner's grid over it."""

    name: str = "pendulum"
    """The option's name (fixed)."""
    preset: str = "big"
    """The thesis experiment: "big", "medium" or "small" (angle and velocity ranges and the
    failure angle of thesis 4.2.3); the three fields below override it where not null."""
    angle_range: list[float] | None = None
    """[low, high] of the learner's angle grid (rad); null: the preset's."""
    velocity_range: list[float] | None = None
    """[low, high] of the learner's angular-velocity grid (rad/s); null: the preset's."""
    failure_angle: float | None = None
    """|angle| beyond which the pole has fallen (rad); null: the preset's."""
    angle_bins: int = 100
    """Grid steps over the angle range (resolution = range / bins)."""
    velocity_bins: int = 100
    """Grid steps over the velocity range."""
    noise: float = _P.noise
    """Half-width of the uniform force noise added to every action (N)."""
    dt: float = _P.dt
    """Control step (s)."""
    substeps: int = _P.substeps
    """RK4 sub-steps per control step."""
    gravity: float = _P.gravity
    """Gravitational acceleration (m/s^2)."""
    mass_pole: float = _P.mass_pole
    """Pole mass (kg)."""
    mass_cart: float = _P.mass_cart
    """Cart mass (kg)."""
    length: float = _P.length
    """Half the pole's length (m), as in Lagoudakis and Parr."""

    def __post_init__(self) -> None:
        if self.preset not in EXPERIMENTS:
            raise ValueError(f"preset must be one of {', '.join(EXPERIMENTS)}, "
                             f"got {self.preset!r}")
        if self.angle_bins < 1 or self.velocity_bins < 1:
            raise ValueError("angle_bins and velocity_bins must be >= 1")

    def physics(self) -> PendulumConfig:
        """The environment's constants: the preset, then the non-null overrides."""
        kw: dict[str, Any] = dict(EXPERIMENTS[self.preset])
        for name in ("angle_range", "velocity_range", "failure_angle"):
            v = getattr(self, name)
            if v is not None:
                kw[name] = tuple(v) if isinstance(v, list | tuple) else v
        for f in ("noise", "dt", "substeps", "gravity", "mass_pole", "mass_cart", "length"):
            kw[f] = getattr(self, f)
        return PendulumConfig(**kw)


def _worm_schema() -> type:
    """``WormConfig``'s fields as a mutable schema (``WormConfig`` itself is frozen, which
    Hydra cannot override), plus the option's name."""
    return _mutable_copy(WormConfig, "WormEnvSchema", "env=worm: the swimming worm of thesis "
                         "4.3 (``mpq_cli.envs.worm.WormEnv``); every field is a WormConfig "
                         "field.", name="worm")


def _mutable_copy(cls: type, new_name: str, doc: str, **extra: Any) -> type:
    from dataclasses import make_dataclass

    defaults = cls()
    spec: list[tuple[str, Any, Any]] = [(k, type(v), field(default=v)) for k, v in extra.items()]
    for f in fields(cls):
        spec.append((f.name, f.type, field(default=getattr(defaults, f.name))))
    made = make_dataclass(new_name, spec, namespace={"__doc__": doc})
    made.__module__ = __name__
    return made


WormEnvSchema = _worm_schema()


@dataclass
class GridWorldEnvSchema:
    """``env=gridworld``: the bridge grid of thesis 2.2 (no settings beyond its name)."""

    name: str = "gridworld"
    """The option's name (fixed)."""


@dataclass
class GymEnvSchema(GymConfig):
    """``env=gym``: any gymnasium environment with a 1-D Box observation and Discrete
    actions (``env.id=CartPole-v1 env.bounds=...``)."""

    name: str = "gym"
    """The option's name (fixed)."""
    # OmegaConf rejects an int inside a typed nested list (``[[-3, 3]]`` as
    # list[list[float]]), so the schema takes any list and the adapter checks the numbers
    bounds: list[Any] | None = None
    """``[low, high]`` per observation dimension (null entries keep the Box's)."""

    def __post_init__(self) -> None:
        for i, b in enumerate(self.bounds or []):
            if b is None:
                continue
            try:
                low, high = (float(x) for x in b)
            except (TypeError, ValueError):
                raise ValueError(f"bounds[{i}] must be [low, high] numbers or null, "
                                 f"got {b!r}") from None
            if not low < high:
                raise ValueError(f"bounds[{i}] needs low < high, got {b!r}")


# --------------------------------------------------------------------------- approx schemas
@dataclass
class MovingSchema(MovingConfig):
    name: str = "moving"
    """The option's name (fixed)."""


@dataclass
class TableSchema(TableConfig):
    name: str = "table"
    """The option's name (fixed)."""


@dataclass
class BatchSchema(BatchTreeConfig):
    name: str = "batch"
    """The option's name (fixed)."""


@dataclass
class LSPISchema(LSPIConfig):
    name: str = "lspi"
    """The option's name (fixed)."""
    rbf_centres: list[Any] | None = None  # any list: see GymEnvSchema.bounds
    """"rbf": the centres along each state dimension; null spreads ``rbf_per_dim`` evenly."""


# ------------------------------------------------------------------------- protocol schemas
@dataclass
class SellerProtocolSchema(SellerProtocolConfig):
    name: str = "seller"
    """The option's name (fixed)."""
    eval_every: int = 0
    """Evaluate the greedy policy every this many experiences as well as at the end (0:
    only at the end)."""


@dataclass
class PendulumProtocolSchema(PendulumProtocolConfig):
    name: str = "pendulum"
    """The option's name (fixed)."""
    thesis_samples: bool = False
    """LSPI mode with the thesis's sample count for ``env.preset`` (1,902,621 / 183,618 /
    648, thesis 4.2.3) instead of ``samples``; ``conf/tuning/pendulum_lspi.yaml`` sets it."""


@dataclass
class WormProtocolSchema(WormProtocolConfig):
    name: str = "worm"
    """The option's name (fixed)."""


@dataclass
class GridWorldProtocolSchema(GridWorldProtocolConfig):
    name: str = "gridworld"
    """The option's name (fixed)."""


@dataclass
class GymProtocolSchema(GymProtocolConfig):
    name: str = "gym"
    """The option's name (fixed)."""


# --------------------------------------------------------------------------- logger, run
@dataclass
class LoggerConfig:
    """What the run writes to ``run.mcap`` and shows on the terminal (``logger.*``)."""

    enabled: bool = True
    """Write ``run.mcap`` at all (``summary.json`` and the config are always written)."""
    every: int = 1
    """Log every k-th experience on /experience (0: none)."""
    stats_every: int = 100
    """Log the approximator's counters on /approx/stats every this many experiences (0: only
    at evaluations and at the end)."""
    snapshot_every: int = 0
    """Log a full /approx/snapshot every this many experiences (0: only at evaluations and
    at the end)."""
    compression: str = "zstd"
    """Chunk compression: "zstd", "lz4" or "none"."""
    chunk_size: int = 131072
    """Chunk size before compression (bytes)."""
    flush_interval_s: float = 1.0
    """Close the open chunk at least this often (s), so a killed run loses at most this much."""
    time_source: str = "monotonic"
    """Message log times: "monotonic" (wall-clock anchored) or "index" (the experience
    index: byte-identical files for the same seed)."""
    progress: str = "auto"
    """The progress bar: "auto" (only on a terminal), "on" or "off"."""
    writer: str = "process"
    """Who writes run.mcap: "process" (a helper process, so formatting and the mcap writer
    run beside the learning loop) or "inline" (the run's own process)."""

    def __post_init__(self) -> None:
        for name in ("every", "stats_every", "snapshot_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', "
                             f"got {self.compression!r}")
        if self.chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size}")
        if not (self.flush_interval_s > 0 and math.isfinite(self.flush_interval_s)):
            raise ValueError(f"flush_interval_s must be positive, got {self.flush_interval_s}")
        if self.time_source not in ("monotonic", "index"):
            raise ValueError(f"time_source must be 'monotonic' or 'index', "
                             f"got {self.time_source!r}")
        if self.progress not in ("auto", "on", "off"):
            raise ValueError(f"progress must be 'auto', 'on' or 'off', got {self.progress!r}")
        if self.writer not in ("process", "inline"):
            raise ValueError(f"writer must be 'process' or 'inline', got {self.writer!r}")


@dataclass
class RunSchema:
    """The top level of ``conf/config.yaml``."""

    seed: int = 0
    """Seeds every random stream of the run (numpy Generator); same seed, same run."""
    env: Any = None
    approx: Any = None
    protocol: Any = None
    agent: AgentConfig = field(default_factory=AgentConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


ENVS: dict[str, type] = {
    "seller": SellerEnvSchema, "pendulum": PendulumEnvSchema, "worm": WormEnvSchema,
    "gridworld": GridWorldEnvSchema, "gym": GymEnvSchema,
}
APPROXES: dict[str, type] = {
    "moving": MovingSchema, "table": TableSchema, "batch": BatchSchema, "lspi": LSPISchema,
}
PROTOCOLS: dict[str, type] = {
    "seller": SellerProtocolSchema, "pendulum": PendulumProtocolSchema,
    "worm": WormProtocolSchema, "gridworld": GridWorldProtocolSchema, "gym": GymProtocolSchema,
}
GROUPS: dict[str, dict[str, type]] = {"env": ENVS, "approx": APPROXES, "protocol": PROTOCOLS}


def register() -> None:
    """Store every schema in Hydra's ConfigStore (``schema/<group>/<option>``, and
    ``schema/config`` for the top level), for the YAML files in ``conf/`` to start from."""
    cs = ConfigStore.instance()
    cs.store(group="schema", name="config", node=RunSchema)
    for group, options in GROUPS.items():
        for option, schema in options.items():
            cs.store(group=f"schema/{group}", name=option, node=schema)
    cs.store(group="schema/agent", name="agent", node=AgentConfig)
    cs.store(group="schema/logger", name="logger", node=LoggerConfig)


# ------------------------------------------------------------------------------ validation
@dataclass
class Settings:
    """A validated run configuration: every group as its typed dataclass."""

    seed: int
    env: Any
    approx: Any
    protocol: Any
    agent: AgentConfig
    logger: LoggerConfig

    @property
    def env_name(self) -> str:
        return str(self.env.name)

    @property
    def approx_name(self) -> str:
        return str(self.approx.name)


def one_line(exc: BaseException) -> str:
    """An exception's message on one line: OmegaConf's ``full_key`` becomes the prefix and
    its object-type trailer is dropped."""
    text = str(exc)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    key = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("full_key:")), "")
    body = [ln for ln in lines if not ln.startswith(("full_key:", "object_type=",
                                                     "reference_type="))]
    msg = "; ".join(body) if body else type(exc).__name__
    return f"{key}: {msg}" if key else msg


def _keyed(group: str, exc: BaseException, schema: type) -> ConfigError:
    """``group.field: what is wrong`` from a dataclass's "field must ..." ValueError."""
    msg = one_line(exc)
    m = re.match(r"(\w+)(\[\d+\])?:? (.*)", msg)
    path = _field_path(schema, m.group(1)) if m else None
    if m and path:
        return ConfigError(f"{group}.{path}{m.group(2) or ''}: {m.group(3)}")
    return ConfigError(f"{group}: {msg}")


def _field_path(schema: type, name: str) -> str | None:
    """The dotted path of field ``name`` in ``schema`` or its nested dataclasses."""
    import typing

    if name in {f.name for f in fields(schema)}:
        return name
    hints = typing.get_type_hints(schema)
    for f in fields(schema):
        t = hints.get(f.name)
        if isinstance(t, type) and is_dataclass(t):
            sub = _field_path(t, name)
            if sub:
                return f"{f.name}.{sub}"
    return None


def _typed(group: str, node: Any, table: dict[str, type]) -> Any:
    if not isinstance(node, DictConfig) or "name" not in node:
        raise ConfigError(f"{group}: missing; choose {group}= one of {', '.join(table)}")
    name = str(node.name)
    if name not in table:
        raise ConfigError(f"{group}.name: unknown option {name!r}; choose one of "
                          f"{', '.join(table)}")
    return _section(group, node, table[name])


def validate(cfg: DictConfig) -> Settings:
    """The typed, range-checked settings of a composed ``mpq run`` config; a bad value is a
    :class:`ConfigError` whose message names the key and what is allowed."""
    known = {f.name for f in fields(RunSchema)}
    unknown = sorted(str(k) for k in cfg.keys() if str(k) not in known | {"hydra"})
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key; the top level has "
                          f"{', '.join(sorted(known))}")
    try:
        seed = int(cfg.seed)
    except (TypeError, ValueError, OmegaConfBaseException):
        raise ConfigError(f"seed: must be an integer >= 0, got {cfg.get('seed')!r}") from None
    if seed < 0 or seed != cfg.seed:
        raise ConfigError(f"seed: must be an integer >= 0, got {cfg.seed!r}")
    env = _typed("env", cfg.get("env"), ENVS)
    approx = _typed("approx", cfg.get("approx"), APPROXES)
    protocol = _typed("protocol", cfg.get("protocol"), PROTOCOLS)
    if protocol.name != env.name:
        raise ConfigError(f"protocol: {protocol.name!r} does not fit env={env.name}; use "
                          f"protocol={env.name} (the default)")
    agent = _section("agent", cfg.get("agent"), AgentConfig)
    logger = _section("logger", cfg.get("logger"), LoggerConfig)
    return Settings(seed=seed, env=env, approx=approx, protocol=protocol, agent=agent,
                    logger=logger)


def _section(name: str, node: Any, schema: type) -> Any:
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), node or {})
        return OmegaConf.to_object(merged)
    except (OmegaConfBaseException, ValueError, TypeError) as exc:
        raise _keyed(name, exc, schema) from None
