"""What a run's ``run.mcap`` holds (README "Logs", docs/decisions.md D22 and D30): its topics,
their JSON Schemas and the names of its metadata records.

Every message is JSON (message encoding ``"json"``) on a channel with a JSON Schema (schema
encoding ``"jsonschema"``), so Foxglove and any MCAP reader decode it. Each schema
(:data:`SCHEMAS`) declares every field its topic's messages have, with its type, and allows
no other (Foxglove lists a topic's fields from it); a field that only some approximators or
environments write is optional, its description names them, and an ``anyOf`` says which
fields go together. Topics:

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

import functools
import json
from collections.abc import Sequence
from importlib import resources
from typing import Any

from mpq_cli.approx.tree_config import MovingConfig
from mpq_cli.constraints import Options, declared

__all__ = ["FIRST_MESSAGE_CHANNELS", "LOG_METADATA", "PROFILE", "SCHEMAS", "TOPIC_EVAL",
           "TOPIC_EXPERIENCE", "TOPIC_PARTITION", "TOPIC_SNAPSHOT", "TOPIC_STATS", "TREE_STATS",
           "foxglove_schema"]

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

_NUM = {"type": ["number", "null"]}  # non-finite floats are logged as null
_VEC = {"type": "array", "items": _NUM}
_INDEX = {"type": "integer", "minimum": 0, "description": "learning experiences so far"}


_INT = {"type": "integer"}
_COUNT = {"type": "integer", "minimum": 0}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_DRAFT = "http://json-schema.org/draft-07/schema#"


def _object(properties: dict[str, Any], required: Sequence[str] = (),
            description: str | None = None) -> dict[str, Any]:
    """A JSON object with exactly these properties (Foxglove lists its fields from them)."""
    out: dict[str, Any] = {"type": "object", "properties": properties,
                           "required": list(required), "additionalProperties": False}
    if description:
        out["description"] = description
    return out


def _only(description: str, schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` with a description of the messages that have the field."""
    return {**schema, "description": description}


def _branch(field: str, value: str, required: Sequence[str], **more: Any) -> dict[str, Any]:
    """One case of an ``anyOf``: messages whose ``field`` is ``value`` have ``required``."""
    return {"properties": {field: {"const": value}}, "required": [field, *required], **more}


# /approx/stats: the prototype tree's counters (PrototypeTree.stats, from the kernels'
# STAT_NAMES; tests/test_mcaplog.py checks the two lists agree)
TREE_STATS = ("ruptures", "merges", "sibling_merges", "nonsibling_merges", "rebuild_failures",
              "fallback_spreads", "clipped_points", "updates_applied",
              "updates_below_threshold", "merge_attempts", "max_prototypes", "corner_updates",
              "room_merges", "small_adjusts", "evidence_waits", "placed_cuts",
              "statistics_evictions", "statistics_max", "guard_cuts")
_TREE_COUNTERS = {name: _COUNT for name in TREE_STATS}

# /approx/snapshot: the parts of a snapshot (each approximator's snapshot())
_DIM = _object({"name": _STR, "low": _NUM, "high": _NUM, "resolution": _NUM,
                "kind": {"type": "string", "enum": ["state", "action"]}},
               ["name", "low", "high", "resolution", "kind"])
_DIMS = {"type": "array", "items": {**_DIM, "type": ["object", "string"]}}
_LEAVES = {"type": "array",
           "items": _object({"low": _VEC, "high": _VEC, "value": _NUM}, ["low", "high"])}
_PROTOTYPES = {"type": "array", "items": _object({"point": _VEC, "value": _NUM},
                                                 ["point", "value"])}
_TREE_COUNTS = _object({"prototypes": _COUNT, "leaves": _COUNT, "nodes": _COUNT,
                        "capacity": _COUNT, "depth": _COUNT}, ["leaves", "nodes"])
_THRESHOLDS = _object({"breaking": _NUM, "merging": _NUM, "schedule": _STR},
                      ["breaking", "merging", "schedule"])
_TREE_PARTS = {"dims": _DIMS, "leaves": _LEAVES, "prototypes": _PROTOTYPES,
               "counts": _TREE_COUNTS, "thresholds": _THRESHOLDS,
               "stats": _object(_TREE_COUNTERS, TREE_STATS, "the tree's counters")}
_PROTOTYPE_TREE = _object(_TREE_PARTS, list(_TREE_PARTS),
                          "PrototypeTree.snapshot(): the batch learner's interpolated leaves")
# every approximator's config (asdict of its config dataclass, with the option's name; the
# tests check these against the registry's config classes)
def _declared(config: type) -> dict[str, Any]:
    """The JSON Schema of each field of ``config`` that declares what it allows
    (:func:`mpq_cli.constraints.setting`): an option's values as an enum, an integer with
    its lower bound, any other number as a number or null."""
    out: dict[str, Any] = {}
    for name, allows in declared(config).items():
        if isinstance(allows, Options):
            kinds = {type(v) for v in allows.values}
            kind = "string" if kinds == {str} else "boolean" if kinds == {bool} else None
            out[name] = {"type": kind, "enum": list(allows.values)} if kind else {}
        elif allows.kind is int:
            out[name] = _INT if allows.low is None else {"type": "integer",
                                                          "minimum": allows.low}
        else:
            out[name] = _NUM
    return out


_CONFIG = _object({
    "name": _STR,
    # moving: from MovingConfig's declarations
    **_declared(MovingConfig),
    # table, tiles (and moving)
    "initial_value": _NUM,
    # batch (BatchTreeConfig)
    "batch_size": _COUNT, "sweeps": _COUNT, "extra_iterations": _COUNT, "min_samples": _COUNT,
    "variance_fraction": _NUM, "leaf": _STR, "hybrid_capacity": _COUNT,
    "hybrid_merging_threshold": _NUM,
    # lspi (LSPIConfig)
    "basis": _STR, "rbf_centres": {"type": ["array", "null"], "items": _VEC},
    "rbf_per_dim": _COUNT, "rbf_sigma": _NUM, "degree": _COUNT, "epsilon": _NUM,
    "max_iterations": _COUNT, "max_samples": _COUNT,
    # tiles (TilesConfig)
    "tilings": _COUNT, "tiles": _COUNT, "memory": _COUNT,
}, ["name"], "the approximator's settings (approx.*)")
_BASIS = _object({"kind": {"type": "string", "enum": ["rbf", "polynomial", "tabular"]},
                  "k": _COUNT, "sigma": _NUM, "centres": {"type": "array", "items": _VEC},
                  "degree": _COUNT, "n_dims": _COUNT, "low": _NUM, "resolution": _NUM},
                 ["kind", "k"], "LSPI's basis: sigma and centres (rbf), degree and n_dims "
                 "(polynomial), low and resolution (tabular on a grid)")
_GRID = {"type": ["number", "null", "array"], "items": {"$ref": "#/definitions/grid"}}
_APPROXES = ["moving", "table", "batch", "lspi", "tiles"]

_SNAPSHOT_PROPERTIES: dict[str, Any] = {
    "index": _INDEX,
    "approx": {"type": "string", "enum": _APPROXES, "description": "the approximator (approx=)"},
    "config": _CONFIG,
    "tuples": _only("tuples held", _COUNT),
    # moving (PrototypeTree.snapshot()); batch's regression tree; the table's dimensions
    "dims": _only("moving, batch: the grid's dimensions, states first, then actions; "
                  "table: their names", _DIMS),
    "leaves": _only("moving, batch: the leaves' boxes (batch: with the leaf's value)",
                    _LEAVES),
    "prototypes": _only("moving: the prototypes", _PROTOTYPES),
    "counts": _only("moving: prototypes, leaves, nodes, capacity; batch: leaves, nodes, depth",
                    _TREE_COUNTS),
    "thresholds": _only("moving: b_th and m_th as they are now", _THRESHOLDS),
    "stats": _only("moving: the tree's counters", _TREE_PARTS["stats"]),
    # table
    "shape": _only("table: the Q array's shape (the grid's sizes)",
                   {"type": "array", "items": _COUNT}),
    "values": _only("table: Q over the grid, nested by dimension; batch: the leaves' least "
                    "and greatest value", {
                        "type": ["array", "object"], "items": {"$ref": "#/definitions/grid"},
                        "properties": {"min": _NUM, "max": _NUM},
                        "required": ["min", "max"], "additionalProperties": False}),
    "clipped_points": _only("table, tiles: points outside the grid, clipped to it", _COUNT),
    # batch
    "alpha": _only("batch: the step size", _NUM),
    "gamma": _only("batch: the discount", _NUM),
    "batches": _only("batch: batches fitted", _COUNT),
    "stored": _only("batch: experiences stored for the next batch", _COUNT),
    "tuples_max": _only("batch: most tuples held", _COUNT),
    "clips": _only("batch: points clipped to the grid", _COUNT),
    "leaves_truncated": _only("batch: whether leaves lists only the first leaves", _BOOL),
    "tree": _only("batch with approx.leaf=interpolated: its prototype tree", _PROTOTYPE_TREE),
    # lspi
    "basis": _only("lspi", _BASIS),
    "weights": _only("lspi, tiles: the weights", _VEC),
    "iterations": _only("lspi: policy iterations of the last fit", _COUNT),
    "converged": _only("lspi: whether the last fit converged", _BOOL),
    "n_samples": _only("lspi: samples stored", _COUNT),
    # tiles
    "tiles_in_use": _only("tiles: tiles with a weight", _COUNT),
    "collisions": _only("tiles: hash collisions", _COUNT),
}

# /eval: each environment's evaluation results (the protocols' evaluate_*)
_PATH = {"type": "array", "items": {"type": "array", "items": _NUM}, "description": "[x, y] "
         "of the worm's centre of mass at the start and after each step"}
_EVAL_PROPERTIES: dict[str, Any] = {
    "index": _INDEX,
    # seller
    "profit": _only("seller: the greedy policy's profit", _NUM),
    "fraction_of_best": _only("seller: profit / best_profit (null if the best is 0)", _NUM),
    "best_profit": _only("seller: the dynamic-programming best", _NUM),
    # pendulum
    "balance_steps": _only("pendulum: mean steps balanced", _NUM),
    "episodes_balanced": _only("pendulum: episodes balanced to the cap", _COUNT),
    "steps": _only("pendulum: steps of each episode; gridworld: moves made; gym: mean "
                   "episode length", {"type": ["number", "array"], "items": _COUNT}),
    # worm
    "speed": _only("worm: mean reward per step on +x", _NUM),
    "speeds": _only("worm: each start heading's", _VEC),
    "speed_minus_x": _only("worm, final: on -x", _NUM),
    "speeds_minus_x": _only("worm, final", _VEC),
    "speed_circle": _only("worm, final: on the circle", _NUM),
    "speeds_circle": _only("worm, final", _VEC),
    "reference_speed": _only("worm, final: the best fixed gait per heading bin's", _NUM),
    "reference_gaits": _only("worm, final: that gait per heading bin",
                             {"type": "array", "items": _COUNT}),
    "final": _only("worm: the message with the final policy's trajectories",
                   {"type": "boolean", "const": True}),
    "trajectories": _only("worm: the final greedy policy's path on each task", _object(
        {"x": _PATH, "minus_x": _PATH, "circle": _PATH}, ["x"])),
    # gridworld, gym
    "return": _only("gridworld, gym: the greedy return (gym: mean over episodes)", _NUM),
    "reached_bridge": _only("gridworld", _BOOL),
    "returns": _only("gym: each episode's return", _VEC),
}

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    TOPIC_EXPERIENCE: ("mpq.Experience", {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": "mpq.Experience",
        "description": "One learning experience (s, a, r, s', terminal) and what it did.",
        "type": "object",
        "properties": {
            "index": _INDEX,
            "episode": {"type": "integer", "minimum": 0},
            "s": _VEC,
            "a": _VEC,
            "r": _NUM,
            "s_next": _VEC,
            "terminal": {"type": "boolean"},
            "delta": _NUM,
            "applied": {"type": "boolean"},
        },
        "required": ["index", "episode", "s", "a", "r", "s_next", "terminal", "delta",
                     "applied"],
        "additionalProperties": False,
    }),
    TOPIC_SNAPSHOT: ("mpq.ApproxSnapshot", {
        "$schema": _DRAFT,
        "title": "mpq.ApproxSnapshot",
        "description": "The approximator's snapshot(); which fields it has depends on "
                       "`approx` (each field's description names the approximators).",
        "definitions": {"grid": _GRID},
        **_object(_SNAPSHOT_PROPERTIES, ["index", "approx", "config", "tuples"]),
        "anyOf": [
            _branch("approx", "moving", list(_TREE_PARTS)),
            _branch("approx", "table", ["shape", "dims", "values", "clipped_points"]),
            _branch("approx", "batch", ["alpha", "gamma", "batches", "stored", "tuples_max",
                                        "clips", "dims"],
                    anyOf=[{"required": ["counts", "leaves", "leaves_truncated", "values"]},
                           {"required": ["tree"]}]),
            _branch("approx", "lspi", ["basis", "weights", "iterations", "converged",
                                       "n_samples"]),
            _branch("approx", "tiles", ["tiles_in_use", "clipped_points", "collisions",
                                        "weights"]),
        ],
    }),
    TOPIC_STATS: ("mpq.ApproxStats", {
        "$schema": _DRAFT,
        "title": "mpq.ApproxStats",
        "description": "Approximator counters: tuples held, and for Moving Prototypes the "
                       "tree's size and counters.",
        **_object({"index": _INDEX, "tuples": _COUNT,
                   **{k: _only("Moving Prototypes", v) for k, v in {
                       "prototypes": _COUNT, "leaves": _COUNT, **_TREE_COUNTERS}.items()}},
                  ["index", "tuples"]),
        "dependencies": {"prototypes": ["leaves", *TREE_STATS]},
    }),
    TOPIC_EVAL: ("mpq.Eval", {
        "$schema": _DRAFT,
        "title": "mpq.Eval",
        "description": "Evaluation results after `index` learning experiences; which fields "
                       "depends on the environment (each field's description names them).",
        **_object(_EVAL_PROPERTIES, ["index"]),
        "anyOf": [
            {"required": ["profit", "fraction_of_best", "best_profit"]},  # seller
            {"required": ["balance_steps", "episodes_balanced", "steps"]},  # pendulum
            {"required": ["speed", "speeds"]},  # worm
            {"required": ["return", "steps", "reached_bridge"]},  # gridworld
            {"required": ["return", "returns", "steps"]},  # gym
            {"required": ["final", "trajectories"]},  # worm, at the end
        ],
    }),
    # Foxglove's own schema, unchanged: its 3D panel knows the topic by this name
    TOPIC_PARTITION: ("foxglove.SceneUpdate", foxglove_schema("SceneUpdate")),
}
