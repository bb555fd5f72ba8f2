"""The structured configs behind ``mpq run``: one schema per config-group option, registered
in Hydra's ConfigStore so that composition type-checks every value and rejects unknown keys,
and :func:`validate`, which turns a composed config into typed settings and range-checks them.

The ``env``, ``approx`` and ``protocol`` schemas are the registered components' own config
classes plus their name (``mpq_cli.registry``), and each is also the group's option of that
name (``agent=<env>`` is the agent's schema with the environment's ``EnvSpec.agent``
defaults), so a component needs no YAML file. A preset in ``conf/<group>/`` starts from its
schema (``defaults: [/schema/<group>/<option>@_here_, _self_]``) and states only what differs
from the dataclass defaults, so the dataclasses stay the one place where a setting is defined
and documented.
"""

from __future__ import annotations

import ast
import functools
import inspect
import re
import sys
import textwrap
import typing
import warnings
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any, ClassVar

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpq_cli import registry as R
from mpq_cli.agent import AgentConfig
from mpq_cli.constraints import Constraint, FieldError, Interval, Options, check
from mpq_cli.registry import schema

__all__ = ["MOVED", "ConfigError", "LoggerConfig", "Settings", "check_unread", "moved",
           "register", "unread", "validate"]


class ConfigError(ValueError):
    """A config value the run cannot start with; the message is one line naming the key."""


MOVED: dict[str, tuple[str, str]] = {
    "protocol.experiences": ("agent.experiences", "the budget"),
}
"""Keys that are gone, each with the key that took its place and what that key is."""


def moved(key: str, value: str | None = None) -> str | None:
    """The one line for a key that is gone (:data:`MOVED`), naming the key to use instead
    (with ``value``, as the override to give), or None for any other key."""
    if key not in MOVED:
        return None
    new, what = MOVED[key]
    use = f"give {new}={value}" if value is not None else f"give {new} instead"
    return f"{key}: no longer a key; {what} is {new}: {use}"


# --------------------------------------------------------------------------- logger, run
PROGRESS_MODES = ("auto", "on", "off")
"""``logger.progress`` (and ``mpq report``'s bar): "auto" draws on a terminal only."""


def shows_progress(mode: str) -> bool:
    """Whether a progress bar is drawn under ``mode`` (one of :data:`PROGRESS_MODES`)."""
    return mode == "on" or (mode == "auto" and sys.stderr.isatty())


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
    writer: str = "auto"
    """Who writes run.mcap: "process" (a helper process, so formatting and the mcap writer
    run beside the learning loop), "inline" (the run's own process), or "auto": a helper
    where the run has a core to spare for it (a run alone on a machine of 2 cores or more),
    else inline (a sweep's jobs filling the cores; the file is the same either way)."""
    live: bool = False
    """Serve the run's topics to Foxglove over its WebSocket protocol while it learns, at
    ws://live_host:live_port (needs pip install 'mpq[live]'; works with enabled=false too)."""
    live_host: str = "127.0.0.1"
    """Where the live view listens: this machine only by default; another address lets
    anyone on that network watch the run."""
    live_port: int = 8765
    """The live view's port (0: any free port; the run logs the address)."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "every": Interval(int, 0), "stats_every": Interval(int, 0),
        "snapshot_every": Interval(int, 0), "compression": Options(("zstd", "lz4", "none")),
        "chunk_size": Interval(int, 1), "flush_interval_s": Interval(float, 0, closed="neither"),
        "time_source": Options(("monotonic", "index")), "progress": Options(PROGRESS_MODES),
        "writer": Options(("auto", "process", "inline")), "live": Options((False, True)),
        "live_port": Interval(int, 0, 65535)}

    def __post_init__(self) -> None:
        check(self)


@dataclass
class ReproduceConfig:
    """What ``mpq reproduce`` does with an experiment file: its ``reproduce:`` section.
    ``mpq run`` reads none of it (and refuses it on the command line)."""

    include: bool = False
    """Whether ``mpq reproduce`` runs the experiment (``--only`` runs it either way)."""
    cost: float = 0.0
    """Its sweep's rough wall time in a full reproduce on 2 cores (s): the lanes take the
    costliest first, so that they end close together."""
    quick: list[str] = field(default_factory=list)
    """The overrides that make it small, for ``mpq reproduce --quick``."""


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
    reproduce: ReproduceConfig | None = None
    """An experiment file's ``reproduce:`` section (:class:`ReproduceConfig`), read by
    ``mpq reproduce`` only; None for a run of no experiment."""


ENVS: dict[str, type] = {name: schema(spec.config, name, __name__)
                         for name, spec in R.ENVS.items()}
"""``schema/env/<name>``: each registered environment's config plus its name."""
APPROXES: dict[str, type] = {name: schema(spec.config, name, __name__)
                             for name, spec in R.APPROXES.items()}
"""``schema/approx/<name>``: each registered approximator's config plus its name."""
PROTOCOLS: dict[str, type] = {name: schema(spec.protocol, name, __name__)
                              for name, spec in R.ENVS.items()}
"""``schema/protocol/<name>``: each environment's protocol config plus its name."""
for _options in (ENVS, APPROXES, PROTOCOLS):  # importable by name, for sweep workers
    globals().update({cls.__name__: cls for cls in _options.values()})
GROUPS: dict[str, dict[str, type]] = {"env": ENVS, "approx": APPROXES, "protocol": PROTOCOLS}


NAME_DOC = "The option's name (fixed)."


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's documentation: the string literal under it in the class body, from
    ``cls`` and the dataclasses it derives from (a schema's ``name``: :data:`NAME_DOC`)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # made at run time (a schema): no source of its own
            continue
        body = tree.body[0].body if isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, body[1:], strict=False):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                docs[node.target.id] = inspect.cleandoc(after.value.value)
    if any(f.name == "name" for f in fields(cls)) and "name" not in docs:
        docs["name"] = NAME_DOC
    return docs


def _settings_help(prefix: str, cls: type, out: list[str],
                   unread_here: dict[str, str]) -> None:
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        key = f"{prefix}.{f.name}"
        sub = hints.get(f.name)
        if isinstance(sub, type) and is_dataclass(sub):
            _settings_help(key, sub, out, unread_here)
            continue
        text = " ".join(docs.get(f.name, "(undocumented)").split())
        why = next((w for k, w in unread_here.items() if key == k or key.startswith(k + ".")),
                   None)
        if why is not None:
            text += f" [Not read with the defaults above: {why}.]"
        out.append(textwrap.fill(text, width=92, initial_indent=f"  {key}: ",
                                 subsequent_indent="      "))


def settings_help(env: str, approx: str) -> str:
    """Every setting of the chosen ``env`` and ``approx`` options, their protocol, the agent
    and the logger, each with its documentation (the end of ``mpq run --help``)."""
    out: list[str] = []
    try:  # what the options' defaults leave unread, said beside each such setting
        here = unread(Settings(0, ENVS[env](), APPROXES[approx](), PROTOCOLS[env](),
                               AgentConfig(), LoggerConfig()))
    except (KeyError, ValueError, TypeError):
        here = {}
    for title, group, cls in (
            (f"env={env}", "env", ENVS.get(env)), (f"approx={approx}", "approx",
                                                   APPROXES.get(approx)),
            (f"protocol={env}", "protocol", PROTOCOLS.get(env)),
            ("agent", "agent", AgentConfig), ("logger", "logger", LoggerConfig)):
        if cls is None:
            continue
        out.append(f"{title}:")
        _settings_help(group, cls, out, here)
    return "\n".join(out)


def register() -> None:
    """Store every schema in Hydra's ConfigStore (``schema/<group>/<option>``, and
    ``schema/config`` for the top level), for the YAML files in ``conf/`` to start from,
    and the ``mpq_settings_help`` resolver that ``mpq run --help`` prints."""
    # Hydra fills its help template with string.Template: a literal "$" is written "$$"
    OmegaConf.register_new_resolver(
        "mpq_settings_help", lambda env, approx: settings_help(env, approx).replace("$", "$$"),
        replace=True)
    cs = ConfigStore.instance()
    cs.store(group="schema", name="config", node=RunSchema)
    for group, options in GROUPS.items():
        for option, node in options.items():
            cs.store(group=f"schema/{group}", name=option, node=node)
    cs.store(group="schema/agent", name="agent", node=AgentConfig)
    cs.store(group="schema/logger", name="logger", node=LoggerConfig)
    # every registered component is an option of its group with no YAML file: env=<name>,
    # protocol=<name> and agent=<name> (its agent defaults) for an environment,
    # approx=<name> for an approximator; a conf/<group>/<name>.yaml, where there is one, is
    # found first (Hydra searches the config directory before the ConfigStore)
    for group, options in GROUPS.items():
        for option, node in options.items():
            cs.store(group=group, name=option, node=node)
    # such a preset starts from its schema (defaults: /schema/<group>/<name>), so Hydra's
    # deprecated "automatic schema matching" of a file and a stored node of the same name
    # merges what the file merges already: its warning would only alarm
    warnings.filterwarnings("ignore", message=r"\s*'(env|approx|protocol|agent)/[^']+' is "
                            r"validated against ConfigStore schema with the same name")
    for name, spec in R.ENVS.items():
        cs.store(group="agent", name=name,
                 node=OmegaConf.merge(OmegaConf.structured(AgentConfig), dict(spec.agent)))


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


# OmegaConf's trailer lines (its own wording of where, not what) and its conversion message
_TRAILER = ("full_key:", "reference_type=", "object_type=")
_CONVERSION = re.compile(r"Value '(.*)' of type '\w+' could not be converted to (\w+)")
_KINDS = {"Integer": "an integer", "Float": "a number", "Boolean": "true or false"}


def one_line(exc: BaseException) -> str:
    """An exception's message on one line; an OmegaConf error's key (``full_key``) in front
    of its message, without the trailer its text adds, and a value of the wrong type as
    ``must be an integer, got 'abc'``."""
    omega = exc if isinstance(exc, OmegaConfBaseException) else None
    text = str(omega.msg) if omega is not None and omega.msg else str(exc)
    lines = [ln.strip() for ln in text.splitlines()
             if ln.strip() and not ln.strip().startswith(_TRAILER)]
    msg = "; ".join(lines)
    m = _CONVERSION.fullmatch(msg)
    if m and m.group(2) in _KINDS:
        msg = f"must be {_KINDS[m.group(2)]}, got {m.group(1)!r}"
    if omega is not None and omega.full_key:
        return f"{omega.full_key}: {msg}"
    return msg or type(exc).__name__


def keyed(group: str, exc: BaseException, schema: type | None = None) -> ConfigError:
    """The ConfigError for ``exc``, raised while the ``group`` section was read or used:
    ``group.field: problem`` for a FieldError (its field found among ``schema``'s nested
    settings: ``agent.exploration.epsilon``), the key it names for one that blames another
    group's setting, the OmegaConf key for OmegaConf's own errors, else ``group: message``."""
    if isinstance(exc, FieldError):
        if exc.group is not None:
            return ConfigError(f"{exc.where}: {exc.problem}")
        name, bracket, index = exc.key.partition("[")
        path = _field_path(schema, name) if schema is not None else None
        return ConfigError(f"{group}.{path or name}{bracket}{index}: {exc.problem}")
    if isinstance(exc, OmegaConfBaseException) and exc.msg and exc.full_key:
        return ConfigError(f"{group}.{one_line(exc)}")
    return ConfigError(f"{group}: {one_line(exc)}")


def _field_path(schema: type, name: str) -> str | None:
    """The dotted path of field ``name`` in ``schema`` or its nested dataclasses."""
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


def _unknown_key(prefix: str, node: Any, schema: type) -> tuple[str, type] | None:
    """The first key of ``node`` that ``schema`` (or a dataclass nested in it) does not
    declare, as a dotted path under ``prefix``, with the class that would declare it. Hydra
    lets ``+key=value`` and ``++key=value`` add a key to a structured node, and OmegaConf's
    merge into the same type keeps it, so without this walk such a typo would be recorded in
    config.yaml and never read."""
    if not isinstance(node, DictConfig):
        return None
    hints = typing.get_type_hints(schema)
    declared = {f.name for f in fields(schema)}
    for key in node.keys():
        key = str(key)
        if key not in declared:
            return f"{prefix}.{key}", schema
        t = hints.get(key)
        if isinstance(t, type) and is_dataclass(t):
            deeper = _unknown_key(f"{prefix}.{key}", node._get_node(key), t)
            if deeper:
                return deeper
    return None


def unread(settings: Settings) -> dict[str, str]:
    """The run's settings that its components leave unread (dotted keys; a section stands for
    every field under it), each with the line saying what reads it: what each env, approx
    and protocol config declares with an ``unread()`` method."""
    out: dict[str, str] = {}
    # the protocol's first: where it never explores, its line is the one a change meets
    for part in (settings.protocol, settings.env, settings.approx, settings.agent.exploration):
        declared = getattr(part, "unread", None)
        if declared is not None:
            out.update(declared())
    return out


def check_unread(cfg: DictConfig, preset: DictConfig, settings: Settings) -> None:
    """ConfigError naming the first setting of ``cfg`` that the run leaves unread
    (:func:`unread`) and that differs from ``preset``, the same choices of env, approx,
    protocol and agent with no value set: so a setting the user gives is either used or
    refused, while a preset's default that this protocol ignores stays silent. A value set
    back to its schema's own default is no setting either: ``decay_experiences: 0`` beside
    ``epsilon_end: null`` says "no schedule" twice, and reads nothing."""
    for key, why in unread(settings).items():
        for leaf in _changes(key, OmegaConf.select(cfg, key), OmegaConf.select(preset, key)):
            if not _is_default(settings, leaf):
                raise ConfigError(f"{leaf}: not read by this run; {why}")


def _changes(key: str, got: Any, base: Any) -> list[str]:
    """The dotted keys of the leaves where ``got`` differs from ``base``, in order."""
    if isinstance(got, DictConfig):
        got = OmegaConf.to_container(got, resolve=True)
    if isinstance(base, DictConfig):
        base = OmegaConf.to_container(base, resolve=True)
    if isinstance(got, dict) and isinstance(base, dict):
        return [leaf for k in got for leaf in _changes(f"{key}.{k}", got[k], base.get(k))]
    return [] if got == base else [key]


def _is_default(settings: Settings, key: str) -> bool:
    """Whether the setting ``key`` holds its config class's own default."""
    obj: Any = settings
    *path, name = key.split(".")
    for part in path:
        obj = getattr(obj, part, None)
    if obj is None or not is_dataclass(obj):
        return False
    f = next((f for f in fields(obj) if f.name == name), None)
    if f is None:
        return False
    if f.default is not MISSING:
        default = f.default
    elif f.default_factory is not MISSING:
        default = f.default_factory()
    else:
        return False
    return bool(getattr(obj, name) == default)


def _value(value: Any) -> str | None:
    return None if value is None or isinstance(value, DictConfig) else str(value)


@functools.cache
def _structured(schema: type) -> DictConfig:
    """``schema``'s ``OmegaConf.structured`` config, made once a process: ``OmegaConf.merge``
    copies the config it merges into, so the one made here is never changed."""
    return OmegaConf.structured(schema)


def _section(name: str, node: Any, schema: type) -> Any:
    bad = _unknown_key(name, node, schema)
    if bad is not None:
        key, owner = bad
        gone = moved(key, _value(OmegaConf.select(node, key.partition(".")[2])))
        if gone is not None:
            raise ConfigError(gone)
        allowed = ", ".join(f.name for f in fields(owner))
        raise ConfigError(f"{key}: unknown key; allowed here: {allowed}")
    try:
        merged = OmegaConf.merge(_structured(schema), node or {})
        return OmegaConf.to_object(merged)
    except (OmegaConfBaseException, ValueError, TypeError) as exc:
        raise keyed(name, exc, schema) from None
