"""How a component declares what it writes to a run's log: the fields it adds to the
messages of ``/approx/snapshot``, ``/approx/stats`` (an approximator) or ``/eval`` (an
environment's protocol), each as a JSON Schema, gathered in a :class:`LogFields`.

:mod:`mpq_cli.log.schemas` builds each topic's closed schema from the registered
components' declarations, so a new component's messages validate (and Foxglove lists their
fields) without a line of the log package changing. This module is the small vocabulary
those declarations are written in; it imports nothing of the package, so a component can
import it at no cost.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["BOOL", "COUNT", "GRID", "INT", "NUM", "PROTOTYPE_TREE", "STR", "TREE_PARTS",
           "TREE_STATS", "VEC", "LogFields", "obj"]

Schema = Mapping[str, Any]

NUM: Schema = {"type": ["number", "null"]}
"""A number; non-finite floats are logged as null."""
VEC: Schema = {"type": "array", "items": NUM}
"""A list of numbers (a point, a weight vector)."""
INT: Schema = {"type": "integer"}
COUNT: Schema = {"type": "integer", "minimum": 0}
STR: Schema = {"type": "string"}
BOOL: Schema = {"type": "boolean"}
GRID: Schema = {"type": ["number", "null", "array"], "items": {"$ref": "#/definitions/grid"}}
"""Values over a grid, nested by dimension (``"#/definitions/grid"`` is this schema)."""


def obj(properties: Mapping[str, Any], required: Sequence[str] = (),
        description: str | None = None) -> dict[str, Any]:
    """A JSON object with exactly these properties (Foxglove lists its fields from them)."""
    out: dict[str, Any] = {"type": "object", "properties": dict(properties),
                           "required": list(required), "additionalProperties": False}
    if description:
        out["description"] = description
    return out


@dataclass(frozen=True, kw_only=True)
class LogFields:
    """The fields one component adds to one topic's messages."""

    properties: Mapping[str, Schema]
    """Each field's JSON Schema; its ``description`` says what the field is."""
    required: tuple[str, ...] = ()
    """Fields every such message has."""
    alternatives: tuple[tuple[str, ...], ...] = ()
    """Further sets of fields, of which each message has at least one set (the batch
    learner's two kinds of tree, the worm's periodic and final evaluations)."""

    def __post_init__(self) -> None:
        named = {*self.required, *(f for alt in self.alternatives for f in alt)}
        if named - set(self.properties):
            raise ValueError(f"LogFields: {sorted(named - set(self.properties))} required "
                             f"but not declared")


# ------------------------------------------------- the prototype tree's snapshot (two users)
TREE_STATS = ("ruptures", "merges", "sibling_merges", "nonsibling_merges", "rebuild_failures",
              "fallback_spreads", "clipped_points", "updates_applied",
              "updates_below_threshold", "merge_attempts", "max_prototypes", "corner_updates",
              "room_merges", "small_adjusts", "evidence_waits", "placed_cuts",
              "statistics_evictions", "statistics_max", "guard_cuts")
"""The prototype tree's counters (``PrototypeTree.stats``, from the kernels' STAT_NAMES;
tests/test_mcaplog.py checks the two lists agree)."""

_DIM = obj({"name": STR, "low": NUM, "high": NUM, "resolution": NUM,
            "kind": {"type": "string", "enum": ["state", "action"]}},
           ["name", "low", "high", "resolution", "kind"])
TREE_PARTS: dict[str, Schema] = {
    "dims": {"type": "array", "items": {**_DIM, "type": ["object", "string"]}},
    "leaves": {"type": "array",
               "items": obj({"low": VEC, "high": VEC, "value": NUM}, ["low", "high"])},
    "prototypes": {"type": "array", "items": obj({"point": VEC, "value": NUM},
                                                 ["point", "value"])},
    "counts": obj({"prototypes": COUNT, "leaves": COUNT, "nodes": COUNT, "capacity": COUNT,
                   "depth": COUNT}, ["leaves", "nodes"]),
    "thresholds": obj({"breaking": NUM, "merging": NUM, "schedule": STR},
                      ["breaking", "merging", "schedule"]),
    "stats": obj({name: COUNT for name in TREE_STATS}, TREE_STATS, "the tree's counters"),
}
"""The parts of ``PrototypeTree.snapshot()``, each a JSON Schema without a description."""
PROTOTYPE_TREE = obj(TREE_PARTS, list(TREE_PARTS),
                     "PrototypeTree.snapshot(): the batch learner's interpolated leaves")
