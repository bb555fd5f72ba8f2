"""What a run's ``run.mcap`` holds (README "Logs", docs/decisions.md D22 and D30): its topics,
their JSON Schemas and the names of its metadata records.

Every message is JSON (message encoding ``"json"``) on a channel with a JSON Schema (schema
encoding ``"jsonschema"``), so Foxglove and any MCAP reader decode it. Each schema
(:data:`SCHEMAS`) declares every field its topic's messages have, with its type, and allows
no other (Foxglove lists a topic's fields from it); a field that only some approximators or
environments write is optional, its description names them, and an ``anyOf`` says which
fields go together. The schemas are built, on first use, from what each registered
component declares it writes (``EnvSpec.eval``, ``ApproxSpec.snapshot`` and ``stats``,
:class:`mpq_cli.logfields.LogFields`) and from its config class. Topics:

``/experience``       one learning experience: index, episode, s, a, r, s_next, terminal,
                      delta, applied (thinned by ``every``; ``every=0`` turns it off)
``/approx/snapshot``  ``{"index": i, **approximator.snapshot()}`` (per ``approx``)
``/approx/stats``     ``{"index": i, **counters}`` (tuples; Moving Prototypes: prototypes,
                      leaves and the tree's counters, :data:`TREE_STATS`)
``/eval``             ``{"index": experiences, **results}`` (per environment)
``/approx/partition`` a tree learner's partition, drawn from each snapshot that has leaf
                      boxes, as Foxglove's ``foxglove.SceneUpdate``
                      (:mod:`~mpq_cli.log.partition`); its schema is the one Foxglove
                      publishes, vendored in ``foxglove_schemas/`` (:func:`foxglove_schema`)

Metadata records: :data:`LOG_METADATA` (``"mpq_log"``: how the file was written: time source,
thinning, chunking) and the resolved config as ``"config"`` (nested keys flattened to dotted
names; non-string values JSON-dumped).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import types
import typing
from collections.abc import Iterator, Mapping
from importlib import resources
from typing import Any

from mpq_cli.constraints import Options, declared
from mpq_cli.logfields import BOOL, COUNT, GRID, INT, NUM, STR, TREE_STATS, VEC, LogFields, obj

__all__ = ["FIRST_MESSAGE_CHANNELS", "LOG_METADATA", "PROFILE", "SCHEMAS", "TOPIC_EVAL",
           "TOPIC_EXPERIENCE", "TOPIC_PARTITION", "TOPIC_SNAPSHOT", "TOPIC_STATS", "TREE_STATS",
           "config_schema", "foxglove_schema", "merge_fields"]

PROFILE = ""  # no ROS profile: plain JSON messages
LOG_METADATA = "mpq_log"

TOPIC_EXPERIENCE = "/experience"
TOPIC_SNAPSHOT = "/approx/snapshot"
TOPIC_STATS = "/approx/stats"
TOPIC_EVAL = "/eval"
TOPIC_PARTITION = "/approx/partition"

FIRST_MESSAGE_CHANNELS = frozenset({TOPIC_PARTITION})
"""Topics whose schema and channel the writer registers with their first message, not when
it opens the file: Foxglove's SceneUpdate schema is 23 KB (written twice, in the data
and the summary), which a run without a tree (table, tiles, LSPI) would carry for nothing."""


@functools.cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's published JSON Schema ``foxglove.<name>``, as vendored in the package
    (``mpq_cli/log/foxglove_schemas/``, its NOTICE.md says from where)."""
    text = (resources.files("mpq_cli.log") / "foxglove_schemas" / f"{name}.json").read_text()
    return json.loads(text)  # type: ignore[no-any-return]

_INDEX = {"type": "integer", "minimum": 0, "description": "learning experiences so far"}
_DRAFT = "http://json-schema.org/draft-07/schema#"
_ANY = {"type": ["number", "string", "boolean", "array", "null"]}  # a config value


def _branch(field: str, value: str, required: tuple[str, ...],
            alternatives: tuple[tuple[str, ...], ...]) -> dict[str, Any]:
    """One case of an ``anyOf``: messages whose ``field`` is ``value`` have ``required``
    (and at least one of the ``alternatives``)."""
    out: dict[str, Any] = {"properties": {field: {"const": value}},
                           "required": [field, *required]}
    if alternatives:
        out["anyOf"] = [{"required": list(alt)} for alt in alternatives]
    return out


# keywords that constrain only values of one JSON type: two components' schemas of one field
# can differ in them where the other schema does not allow that type
_TYPED = {"items": {"array"}, "properties": {"object"}, "required": {"object"},
          "additionalProperties": {"object"}, "minimum": {"integer", "number"}}


def _types(schema: Mapping[str, Any]) -> set[str]:
    t = schema.get("type", [])
    return {t} if isinstance(t, str) else set(t)


def merge_fields(declared: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """One JSON Schema per field from the components that write it (``{component: {field:
    schema}}``). A field written by one component gets its schema, its description prefixed
    by the component's name; one written by several gets the union of their types, and each
    keyword they agree on, or that only one type uses (an array's ``items``, an object's
    ``properties``, a number's ``minimum``) where the others do not allow that type. A
    keyword they disagree on otherwise is left out, so the schema allows what each of them
    writes (components from different packages may well share a field name)."""
    out: dict[str, dict[str, Any]] = {}
    said: dict[str, list[tuple[str, str]]] = {}
    for component, props in declared.items():
        for name, schema in props.items():
            plain = {k: v for k, v in schema.items() if k != "description"}
            said.setdefault(name, []).append((component, str(schema.get("description", ""))))
            if name not in out:
                out[name] = plain
                continue
            out[name] = _union(out[name], plain)
    for name, schema in out.items():
        texts = said[name]
        if len({t for _, t in texts}) == 1:
            text = f"{', '.join(c for c, _ in texts)}: {texts[0][1]}" if texts[0][1] else \
                ", ".join(c for c, _ in texts)
        else:
            text = "; ".join(f"{c}: {t}" if t else c for c, t in texts)
        schema["description"] = text
    return out


def _union(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    if a == b:
        return a
    ta, tb = _types(a), _types(b)
    out: dict[str, Any] = {"type": sorted(ta | tb)}
    for key in (set(a) | set(b)) - {"type"}:
        if a.get(key) == b.get(key):
            out[key] = a[key]
            continue
        only_a, only_b = key in a and key not in b, key in b and key not in a
        uses = _TYPED.get(key, set())
        if (only_a and not uses & tb) or (only_b and not uses & ta):
            out[key] = a[key] if only_a else b[key]
    return out


def _hint_schema(hint: Any) -> dict[str, Any]:
    """The JSON Schema of a config field's type (what asdict() of the config logs)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        parts = [_hint_schema(a) for a in args if a is not type(None)]
        kinds = sorted({t for p in parts for t in _types(p)} | {"null"})
        merged: dict[str, Any] = {"type": kinds}
        for p in parts:
            merged.update({k: v for k, v in p.items() if k != "type"})
        return merged
    if hint is bool:
        return dict(BOOL)
    if hint is int:
        return dict(INT)
    if hint is float:
        return dict(NUM)
    if hint is str:
        return dict(STR)
    if origin in (list, tuple) or hint in (list, tuple):
        item = _hint_schema(args[0]) if args and args[0] is not Ellipsis else _ANY
        return {"type": "array", "items": item}
    return dict(_ANY)


def config_schema(config: type) -> dict[str, Any]:
    """The JSON Schema of each field of the dataclass ``config``, as ``asdict`` logs it: a
    field that declares what it allows (:func:`mpq_cli.constraints.setting`) as that (an
    option's values as an enum, an integer with its lower bound, any other number as a
    number or null), any other field from its type."""
    hints = typing.get_type_hints(config)
    out = {f.name: _hint_schema(hints.get(f.name, Any)) for f in dataclasses.fields(config)}
    for name, allows in declared(config).items():
        if isinstance(allows, Options):
            kinds = {type(v) for v in allows.values}
            kind = "string" if kinds == {str} else "boolean" if kinds == {bool} else None
            out[name] = {"type": kind, "enum": list(allows.values)} if kind else out[name]
        elif allows.kind is int:
            out[name] = dict(INT) if allows.low is None else {"type": "integer",
                                                               "minimum": allows.low}
        else:
            out[name] = dict(NUM)
    return out


def _gather(fields: Mapping[str, LogFields | None]) -> dict[str, Any]:
    return merge_fields({name: f.properties for name, f in fields.items() if f is not None})


def _build() -> dict[str, tuple[str, dict[str, Any]]]:
    from mpq_cli import registry as R  # the registry loads the components: on first use

    approxes, envs = dict(R.APPROXES), dict(R.ENVS)
    configs = merge_fields({name: config_schema(spec.config) for name, spec in approxes.items()})
    configs["name"] = dict(STR)
    config = obj({k: {kk: vv for kk, vv in v.items() if kk != "description"}
                  for k, v in configs.items()}, ["name"], "the approximator's settings "
                 "(approx.*)")
    snapshot = {
        "index": _INDEX,
        "approx": {"type": "string", "enum": list(approxes),
                   "description": "the approximator (approx=)"},
        "config": config,
        "tuples": {**COUNT, "description": "tuples held"},
        **_gather({name: spec.snapshot for name, spec in approxes.items()}),
    }
    stats_of = {name: spec.stats for name, spec in approxes.items() if spec.stats is not None}
    stats = {"index": _INDEX, "tuples": COUNT, **_gather(stats_of)}
    evals = {"index": _INDEX, **_gather({name: spec.eval for name, spec in envs.items()})}
    eval_cases = [{"required": [*spec.eval.required, *alt]}
                  for spec in envs.values()
                  for alt in (spec.eval.alternatives or ((),))]
    return {
        TOPIC_EXPERIENCE: ("mpq.Experience", {
            "$schema": _DRAFT,
            "title": "mpq.Experience",
            "description": "One learning experience (s, a, r, s', terminal) and what it did.",
            **obj({"index": _INDEX, "episode": COUNT, "s": VEC, "a": VEC, "r": NUM,
                   "s_next": VEC, "terminal": BOOL, "delta": NUM, "applied": BOOL},
                  ["index", "episode", "s", "a", "r", "s_next", "terminal", "delta",
                   "applied"]),
        }),
        TOPIC_SNAPSHOT: ("mpq.ApproxSnapshot", {
            "$schema": _DRAFT,
            "title": "mpq.ApproxSnapshot",
            "description": "The approximator's snapshot(); which fields it has depends on "
                           "`approx` (each field's description names the approximators).",
            "definitions": {"grid": GRID},
            **obj(snapshot, ["index", "approx", "config", "tuples"]),
            "anyOf": [_branch("approx", name, spec.snapshot.required,
                              spec.snapshot.alternatives) for name, spec in approxes.items()],
        }),
        TOPIC_STATS: ("mpq.ApproxStats", {
            "$schema": _DRAFT,
            "title": "mpq.ApproxStats",
            "description": "Approximator counters: tuples held, and each approximator's own "
                           "(Moving Prototypes: the tree's size and counters).",
            **obj(stats, ["index", "tuples"]),
            "dependencies": {f.required[0]: list(f.required[1:])
                             for f in stats_of.values() if f.required},
        }),
        TOPIC_EVAL: ("mpq.Eval", {
            "$schema": _DRAFT,
            "title": "mpq.Eval",
            "description": "Evaluation results after `index` learning experiences; which "
                           "fields depends on the environment (each field's description "
                           "names them).",
            **obj(evals, ["index"]),
            "anyOf": eval_cases,
        }),
        # Foxglove's own schema, unchanged: its 3D panel knows the topic by this name
        TOPIC_PARTITION: ("foxglove.SceneUpdate", foxglove_schema("SceneUpdate")),
    }


class _Schemas(Mapping[str, tuple[str, dict[str, Any]]]):
    """Each topic's ``(schema name, JSON Schema)``, built on first use."""

    @functools.cached_property
    def _built(self) -> dict[str, tuple[str, dict[str, Any]]]:
        return _build()

    def __getitem__(self, topic: str) -> tuple[str, dict[str, Any]]:
        return self._built[topic]

    def __iter__(self) -> Iterator[str]:
        return iter(self._built)

    def __len__(self) -> int:
        return len(self._built)


SCHEMAS: Mapping[str, tuple[str, dict[str, Any]]] = _Schemas()
"""Each topic's schema name and JSON Schema (built from the registry on first use)."""
