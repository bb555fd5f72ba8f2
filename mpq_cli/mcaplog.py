"""The run's MCAP log (README "Logs", docs/decisions.md D22 and D30): one ``run.mcap`` per
run, and ``mpq inspect``.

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

Metadata records: ``"mpq_log"`` (how the file was written: time source, thinning, chunking)
and, through :meth:`RunLog.metadata` / :meth:`RunLog.config`, the resolved config as
``"config"`` (nested keys flattened to dotted names; non-string values JSON-dumped).

Log times: ``time_source="monotonic"`` (default) stamps each message with a monotonic clock in
nanoseconds, anchored at the wall-clock time the log was opened (so it never runs backwards and
Foxglove shows real dates); ``time_source="index"`` stamps it with the experience index instead
(reproducible files; the time span is then in experiences).

Chunks are compressed (``zstd`` default, ``lz4`` or ``none``), small (``chunk_size`` bytes of
uncompressed records, 128 KiB default), written to the OS as soon as they close, and closed at
least every ``flush_interval_s`` seconds and after every ``/eval``, so a killed run loses at
most its last chunk. :func:`summarise` reads such an unfinished file record by record
(:class:`RecordScan`), and ``mpq recover`` (:mod:`mpq_cli.mcaprecover`) writes it as a
complete file, which mcap's standard reader needs.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import numpy as np
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from mpq_cli.runlock import INCOMPLETE, KILLED, LOCK, RUNNING, live_status

MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # no ROS profile: plain JSON messages
LOG_METADATA = "mpq_log"
UNFINISHED_NOTE = "no summary (unfinished file)"
RECOVERED = "run.recovered.mcap"
"""The complete copy of a killed run's log that ``mpq recover RUN`` writes beside it."""

TOPIC_EXPERIENCE = "/experience"
TOPIC_SNAPSHOT = "/approx/snapshot"
TOPIC_STATS = "/approx/stats"
TOPIC_EVAL = "/eval"

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}
_TIME_SOURCES = ("monotonic", "index")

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
              "room_merges", "small_adjusts", "evidence_waits")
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
_CONFIG = _object({
    "name": _STR,
    # moving (MovingConfig)
    "capacity": _COUNT, "breaking_threshold": _NUM, "merging_threshold": _NUM,
    "schedule": _STR, "schedule_gain": _NUM, "merge_budget": _COUNT, "threshold_scale": _STR,
    "make_room": _STR, "fallback": _STR, "small_updates": _STR, "criterion": _STR,
    "rupture": _STR, "rupture_evidence": _COUNT,
    # moving, table, tiles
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
}


# ------------------------------------------------------------------------------ JSON helpers
def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays, tuples and non-string keys made JSON-able.

    Non-finite floats become ``None`` (JSON has no NaN/inf); unknown objects become ``str``.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    return str(obj)


_BATCH = 512
"""Experiences buffered before they are formatted and written together."""


def _floats(v: Any) -> list[float]:
    """A vector's coordinates as Python floats."""
    if type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1:
        return v.tolist()  # type: ignore[no-any-return]  # the common case, no copy
    return [float(x) for x in np.asarray(v, dtype=np.float64).ravel().tolist()]


def _experience_rows(start: int, every: int, episode: Any, s: Any, a: Any, r: Any,
                     s_next: Any, terminal: Any, delta: Any, applied: Any,
                     log_time: Callable[[int], int]) -> list[tuple[Any, ...]]:
    """The pending entries ``experience`` would make for rows ``start, start + 1, ...``:
    those whose index ``every`` selects, with the same Python values. ``episode`` is every
    row's episode, or an array of each row's."""
    n = len(r)
    if n == 0:
        return []
    sel, indices, episodes = _selection(start, every, n, episode)

    def rows(v: Any) -> list[Any]:
        return np.asarray(v, dtype=np.float64).reshape(n, -1)[sel].tolist()  # type: ignore[no-any-return]

    def flat(v: Any, dtype: Any) -> list[Any]:
        return np.asarray(v, dtype=dtype).reshape(n)[sel].tolist()  # type: ignore[no-any-return]

    return list(zip(indices, episodes, rows(s), rows(a),
                    flat(r, np.float64), rows(s_next), flat(terminal, np.bool_),
                    flat(delta, np.float64), flat(applied, np.bool_),
                    [log_time(i) for i in indices], strict=True))


def _selection(start: int, every: int, n: int,
               episode: Any) -> tuple[slice, range, list[int]]:
    """Which of rows ``start .. start + n - 1`` ``every`` selects: the rows, their indices
    and their episodes (``episode``: every row's, or an array of each row's)."""
    sel = slice((-start) % every, n, every)
    indices = range(start + sel.start, start + n, every)
    episodes = ([int(episode)] * len(indices) if np.ndim(episode) == 0
                else np.asarray(episode, dtype=np.int64).reshape(n)[sel].tolist())
    return sel, indices, episodes


def _experience_data(pending: list[tuple[Any, ...]],
                     templates: dict[tuple[int, int, int], str]) -> list[tuple[int, bytes]]:
    """Each pending entry's log time and /experience message, formatted from a template
    made for its vector lengths (``%r`` of a float is its shortest round-trip form; kept
    in ``templates``); nan and inf go the slow way, as JSON null."""
    out = []
    for (index, episode, sv, av, r, s2v, terminal, delta, applied, t) in pending:
        if not math.isfinite(sum(sv) + sum(av) + sum(s2v) + r + delta):
            data = json.dumps(jsonable({
                "index": index, "episode": episode, "s": sv, "a": av, "r": r,
                "s_next": s2v, "terminal": terminal, "delta": delta, "applied": applied}),
                separators=(",", ":"), allow_nan=False).encode()
        else:
            shape = (len(sv), len(av), len(s2v))
            template = templates.get(shape)
            if template is None:
                template = templates[shape] = _experience_template(*shape)
            data = (template % (index, episode, *sv, *av, r, *s2v,
                                "true" if terminal else "false", delta,
                                "true" if applied else "false")).encode()
        out.append((t, data))
    return out


def _experience_block_data(start: int, every: int, episode: Any, s: Any, a: Any, r: Any,
                           s_next: Any, terminal: Any, delta: Any, applied: Any,
                           log_time: Callable[[int], int],
                           templates: dict[tuple[int, int, int], str]) -> list[tuple[int, bytes]]:
    """``_experience_data(_experience_rows(...))`` in one pass over columns: the same
    messages, formatted without making each row's entry first."""
    n = len(r)
    if n == 0:
        return []
    sel, indices, episodes = _selection(start, every, n, episode)
    cols = [np.asarray(v, dtype=np.float64).reshape(n, -1)[sel] for v in (s, a, s_next)]
    r_, d_ = (np.asarray(v, dtype=np.float64).reshape(n)[sel] for v in (r, delta))
    if not all(np.isfinite(v).all() for v in (*cols, r_, d_)):
        return _experience_data(_experience_rows(start, every, episode, s, a, r, s_next,
                                                 terminal, delta, applied, log_time), templates)
    shape = (cols[0].shape[1], cols[1].shape[1], cols[2].shape[1])
    template = templates.get(shape)
    if template is None:
        template = templates[shape] = _experience_template(*shape)
    words = ("false", "true")
    terms = [words[t] for t in np.asarray(terminal, dtype=np.bool_).reshape(n)[sel].tolist()]
    done = [words[t] for t in np.asarray(applied, dtype=np.bool_).reshape(n)[sel].tolist()]
    sv, av, s2v = (c.T.tolist() for c in cols)
    rows = zip(indices, episodes, *sv, *av, r_.tolist(), *s2v, terms, d_.tolist(), done,
               strict=True)
    return [(log_time(i), (template % row).encode())
            for i, row in zip(indices, rows, strict=True)]


def _experience_template(ns: int, na: int, ns2: int) -> str:
    """A %-format for an /experience message with vectors of these lengths."""
    def vec(n: int) -> str:
        return "[" + ",".join(["%r"] * n) + "]"

    return ('{"index":%d,"episode":%d,"s":' + vec(ns) + ',"a":' + vec(na) + ',"r":%r,'
            '"s_next":' + vec(ns2) + ',"terminal":%s,"delta":%r,"applied":%s}')


def _to_container(cfg: Any) -> Any:
    """An OmegaConf config as plain dicts/lists (resolved); anything else unchanged."""
    if type(cfg).__name__ in ("DictConfig", "ListConfig"):
        from omegaconf import OmegaConf  # only present with Hydra

        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested mapping to ``{"a.b.c": "value"}``: strings kept, everything else JSON-dumped."""
    out: dict[str, str] = {}
    for key, value in _to_container(data).items():
        name = f"{prefix}{key}"
        value = _to_container(value)
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, name + "."))
        elif isinstance(value, str):
            out[name] = value
        else:
            out[name] = json.dumps(jsonable(value), sort_keys=True)
    return out


# ------------------------------------------------------------------------------------ writer
class RunLogWriter(Protocol):
    """What a run writes its log through: :class:`RunLog` (in this process) and
    ``mpq_cli.mcaplog_process.ProcessRunLog`` (a helper process) both are one."""

    def experience(self, index: int, episode: int, s: Any, a: Any, r: float, s_next: Any,
                   terminal: bool, delta: float = 0.0, applied: bool = False) -> bool: ...

    def experiences(self, start: int, episode: Any, s: Any, a: Any, r: Any, s_next: Any,
                    terminal: Any, delta: Any, applied: Any) -> int: ...

    def snapshot(self, index: int, snapshot: Mapping[str, Any]) -> None: ...

    def stats(self, index: int, counters: Mapping[str, Any]) -> None: ...

    def eval(self, index: int, results: Mapping[str, Any]) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


class RunLog:
    """Writes one run's MCAP file; use as a context manager (closing writes the summary).

    ``path`` is the file, or a directory to write ``run.mcap`` in. ``every``: log every k-th
    experience (``index % every == 0``); 0 turns ``/experience`` off. See the module docstring
    for ``time_source``, ``compression``, ``chunk_size`` and ``flush_interval_s``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        every: int = 1,
        compression: str = "zstd",
        chunk_size: int = 128 * 1024,
        time_source: str = "monotonic",
        flush_interval_s: float | None = 5.0,
        config: Mapping[str, Any] | None = None,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, "
                             f"got {compression!r}")
        if time_source not in _TIME_SOURCES:
            raise ValueError(f"time_source must be one of {_TIME_SOURCES}, got {time_source!r}")
        if int(every) < 0:
            raise ValueError(f"every must be >= 0, got {every}")
        if int(chunk_size) <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        p = Path(path)
        self.path = p / "run.mcap" if p.is_dir() else p
        self.every = int(every)
        self.time_source = time_source
        self.flush_interval_s = flush_interval_s
        self._wall0 = time.time_ns()
        self._mono0 = time.monotonic_ns()
        self._last_flush = time.monotonic()
        self._fh: io.BufferedWriter | None = open(self.path, "wb")
        self._writer = Writer(self._fh, chunk_size=int(chunk_size),
                              compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=f"mpq mcaplog / {self._library()}")
        self._channels: dict[str, int] = {}
        self._templates: dict[tuple[int, int, int], str] = {}
        self._pending: list[tuple[Any, ...]] = []
        self._sequence: dict[str, int] = {}
        for topic, (name, schema) in SCHEMAS.items():
            schema_id = self._writer.register_schema(
                name=name, encoding="jsonschema",
                data=json.dumps(schema, sort_keys=True).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id)
            self._sequence[topic] = 0
        self.metadata(LOG_METADATA, {
            "time_source": "index" if time_source == "index" else "monotonic_ns",
            "wall_start_ns": self._wall0, "every": self.every, "compression": compression,
            "chunk_size": int(chunk_size)})
        if config is not None:
            self.config(config)
        self._fh.flush()  # the header is on disk even if the run dies at once

    @staticmethod
    def _library() -> str:
        from mcap.writer import LIBRARY_IDENTIFIER

        return LIBRARY_IDENTIFIER

    # -- context manager
    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._fh is None

    def close(self) -> None:
        """Write the last chunk and the summary section, and close the file (idempotent)."""
        if self._fh is None:
            return
        try:
            if self._pending:
                self._drain()
            self._writer.finish()
        finally:
            self._fh.close()
            self._fh = None

    # -- messages
    def _log_time(self, index: int) -> int:
        if self.time_source == "index":
            return int(index)
        return self._wall0 + (time.monotonic_ns() - self._mono0)

    def _write(self, topic: str, index: int, message: Mapping[str, Any],
               t: int | None = None) -> None:
        try:  # plain data (the usual case) needs no conversion
            text = json.dumps(message, separators=(",", ":"), allow_nan=False)
        except (TypeError, ValueError):  # numpy values, tuples as keys, nan or inf
            text = json.dumps(jsonable(message), separators=(",", ":"), allow_nan=False)
        self._write_bytes(topic, index, text.encode(), t)

    def _write_bytes(self, topic: str, index: int, data: bytes, t: int | None = None) -> None:
        """Add one message; ``t`` is its log time (default: now, or the index)."""
        if self._fh is None:
            raise ValueError(f"{self.path}: the log is closed")
        if self._pending:
            self._drain()  # keep the file in the order things happened
        if t is None:
            t = self._log_time(index)
        seq = self._sequence[topic]
        self._sequence[topic] = seq + 1
        self._writer.add_message(channel_id=self._channels[topic], log_time=t, data=data,
                                 publish_time=t, sequence=seq)
        if (self.flush_interval_s is not None
                and time.monotonic() - self._last_flush >= self.flush_interval_s):
            self.flush()
        else:
            self._fh.flush()  # a chunk that just closed goes to the OS now

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (no fsync)."""
        if self._fh is None:
            return
        if self._pending:
            self._drain()
        self._writer.flush()
        self._fh.flush()
        self._last_flush = time.monotonic()

    def experience(
        self,
        index: int,
        episode: int,
        s: Any,
        a: Any,
        r: float,
        s_next: Any,
        terminal: bool,
        delta: float = 0.0,
        applied: bool = False,
    ) -> bool:
        """Log one experience on ``/experience`` if ``every`` selects it; True if logged.

        ``delta, applied`` are an :class:`~mpq_cli.approx.base.Update`'s fields, so
        ``log.experience(i, ep, s, a, r, s2, term, *update)`` works.
        """
        if self.every == 0 or int(index) % self.every != 0:
            return False
        if self._fh is None:
            raise ValueError(f"{self.path}: the log is closed")
        # the hot path: copy the values now, format and write in batches (see _drain), and
        # never hold them longer than flush_interval_s
        self._pending.append((int(index), int(episode), _floats(s), _floats(a), float(r),
                              _floats(s_next), bool(terminal), float(delta), bool(applied),
                              self._log_time(index)))
        if len(self._pending) >= _BATCH or (
                self.flush_interval_s is not None
                and time.monotonic() - self._last_flush >= self.flush_interval_s):
            self._drain()
        return True

    def experiences(self, start: int, episode: Any, s: Any, a: Any, r: Any, s_next: Any,
                    terminal: Any, delta: Any, applied: Any) -> int:
        """``experience`` for rows ``start, start + 1, ...`` (arrays of ``n`` rows, the
        vectors as ``(n, k)``): the same messages, made in one pass; how many were logged."""
        if self.every == 0:
            return 0
        if self._fh is None:
            raise ValueError(f"{self.path}: the log is closed")
        new = _experience_block_data(start, self.every, episode, s, a, r, s_next, terminal,
                                     delta, applied, self._log_time, self._templates)
        if new:
            self._drain()  # what came one by one before it goes first
            self._write_experiences(new)
        return len(new)

    def _drain(self) -> None:
        """Write the buffered experiences, each as its own /experience message
        (:func:`_experience_data`)."""
        pending, self._pending = self._pending, []
        if pending:
            self._write_experiences(_experience_data(pending, self._templates))

    def _write_experiences(self, messages: list[tuple[int, bytes]]) -> None:
        """Write formatted /experience messages ``(log time, data)``, in order."""
        writer, channel = self._writer, self._channels[TOPIC_EXPERIENCE]
        seq = self._sequence[TOPIC_EXPERIENCE]
        for t, data in messages:
            writer.add_message(channel, t, data, t, seq)
            seq += 1
        self._sequence[TOPIC_EXPERIENCE] = seq
        if (self.flush_interval_s is not None
                and time.monotonic() - self._last_flush >= self.flush_interval_s):
            self.flush()
        else:
            self._fh.flush()  # type: ignore[union-attr]  # a chunk that just closed goes out

    def _indexed(self, topic: str, index: int, data: Mapping[str, Any]) -> None:
        self._write(topic, index, indexed(topic, index, data))

    def snapshot(self, index: int, snapshot: Mapping[str, Any]) -> None:
        """Log ``approximator.snapshot()`` on ``/approx/snapshot``."""
        self._indexed(TOPIC_SNAPSHOT, index, snapshot)

    def stats(self, index: int, counters: Mapping[str, Any]) -> None:
        """Log counters (tuples, leaves, splits, merges, ...) on ``/approx/stats``."""
        self._indexed(TOPIC_STATS, index, counters)

    def eval(self, index: int, results: Mapping[str, Any]) -> None:
        """Log evaluation results after ``index`` learning experiences on ``/eval``; flushes."""
        self._indexed(TOPIC_EVAL, index, results)
        self.flush()

    def metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write an MCAP metadata record (nested values flattened, see :func:`flatten`)."""
        if self._fh is None:
            raise ValueError(f"{self.path}: the log is closed")
        self._writer.add_metadata(name, flatten(data))
        self._fh.flush()

    def config(self, cfg: Mapping[str, Any]) -> None:
        """The resolved config as metadata ``"config"`` (a dict or an OmegaConf config)."""
        self.metadata("config", cfg)


# ------------------------------------------------------------------------------------ reader
def indexed(topic: str, index: int, data: Mapping[str, Any]) -> dict[str, Any]:
    """``{**data, "index": index}`` as plain data; a different ``index`` in ``data`` is an
    error."""
    data = _to_container(data)
    if "index" in data and data["index"] != index:
        raise ValueError(f"{topic}: the message's 'index' ({data['index']}) "
                         f"differs from index={index}")
    return {**data, "index": int(index)}


def _not_mcap(path: Any, why: str) -> ValueError:
    return ValueError(f"{path}: not an MCAP file ({why})")


def summarise(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What a ``run.mcap`` holds, as a dict:

    ``path``, ``finished`` (False for a run killed before closing), ``note`` (why the summary
    section was not used, else None), ``topics`` (``{topic: {"count", "schema",
    "message_encoding"}}``), ``messages``, ``chunks``, ``compression`` (set as a sorted list),
    ``start_time``/``end_time`` (log times, ns or experience index, None without messages),
    ``time_source`` (``"monotonic_ns"``, ``"index"`` or None if unknown), ``metadata`` (names,
    in file order) and ``library``.

    Raises :class:`FileNotFoundError` for a missing file and ``ValueError("PATH: not an MCAP
    file (...)")`` for anything that is not MCAP.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
        if len(head) == 0:
            raise _not_mcap(path, "empty file")
        if head != MAGIC:
            raise _not_mcap(path, "bad magic bytes")
        fh.seek(-len(MAGIC), io.SEEK_END)
        tail_ok = fh.tell() > len(MAGIC) and fh.read(len(MAGIC)) == MAGIC
        fh.seek(0)
        result: dict[str, Any] | None = None
        note = None
        if tail_ok:
            try:
                result = _from_summary(fh)
                if result is None:
                    note = "no summary section"
            except Exception as exc:  # a damaged summary: read the records instead
                note = f"summary unreadable ({type(exc).__name__})"
        else:
            note = UNFINISHED_NOTE
        if result is None:
            fh.seek(0)
            result = _from_records(fh, path)
            if result["finished"] and note == UNFINISHED_NOTE:
                note = "no summary section"
        result["note"] = note
    result["path"] = str(path)
    return result


def _from_summary(fh: io.BufferedReader) -> dict[str, Any] | None:
    reader = make_reader(fh)
    header = reader.get_header()
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        return None
    st = summary.statistics
    topics = {}
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        topics[ch.topic] = {"count": int(st.channel_message_counts.get(cid, 0)),
                            "schema": schema.name if schema else None,
                            "message_encoding": ch.message_encoding}
    names = [m.name for m in summary.metadata_indexes]
    time_source = None
    if LOG_METADATA in names:
        for m in reader.iter_metadata():
            if m.name == LOG_METADATA:
                time_source = m.metadata.get("time_source")
                break
    has = st.message_count > 0
    return {"finished": True, "topics": topics, "messages": int(st.message_count),
            "chunks": int(st.chunk_count),
            "compression": sorted({c.compression or "none" for c in summary.chunk_indexes}),
            "start_time": int(st.message_start_time) if has else None,
            "end_time": int(st.message_end_time) if has else None,
            "time_source": time_source, "metadata": names, "library": header.library}


class RecordScan:
    """An MCAP file's records front to back, as far as they can be read, with ``mcap``'s
    stream reader. Iterating yields each record outside chunks as ``(record, [record])``
    and each chunk as ``(chunk, the records inside it)``, CRC-checked: all of them, or for
    a damaged chunk none. It stops quietly at a truncated or damaged tail (a killed run's
    half-written chunk); ``stopped`` then says what stopped it, and ``end`` is the offset
    just past the last record read. A file that does not start with an MCAP header is a
    ``ValueError("PATH: not an MCAP file (...)")``."""

    def __init__(self, fh: BinaryIO, path: Path) -> None:
        self._fh = fh
        self._path = path
        self.library: str | None = None
        self.end = 0
        self.stopped: str | None = None

    def __iter__(self) -> Iterator[tuple[McapRecord, list[McapRecord]]]:
        try:
            for record in StreamReader(self._fh, emit_chunks=True).records:
                if isinstance(record, Header):
                    self.library = record.library
                elif self.library is None:
                    raise _not_mcap(self._path, "no header record")
                inner = (breakup_chunk(record, validate_crc=True)
                         if isinstance(record, Chunk) else [record])
                self.end = self._fh.tell()
                yield record, inner
            self.end = self._fh.tell()  # the closing magic bytes
        except Exception as exc:  # a truncated or damaged tail: what came before stands
            if self.library is None:
                if isinstance(exc, ValueError):
                    raise
                raise _not_mcap(self._path,
                                f"unreadable header: {type(exc).__name__}") from None
            self.stopped = f"{type(exc).__name__}: {' '.join(str(exc).split())}".rstrip(": ")


def _from_records(fh: io.BufferedReader, path: Path) -> dict[str, Any]:
    """Stream the records, stopping quietly at a truncated or damaged tail."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    names: list[str] = []
    compression: set[str] = set()
    chunks = 0
    start = end = None
    time_source = None
    finished = False
    scan = RecordScan(fh, path)
    for record, inner in scan:
        if isinstance(record, Chunk):
            chunks += 1
            compression.add(record.compression or "none")
        for rec in inner:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif isinstance(rec, Metadata):
                names.append(rec.name)
                if rec.name == LOG_METADATA:
                    time_source = rec.metadata.get("time_source")
            elif isinstance(rec, Footer):
                finished = True
    topics = {}
    for cid, ch in sorted(channels.items()):
        schema = schemas.get(ch.schema_id)
        topics[ch.topic] = {"count": counts.get(cid, 0),
                            "schema": schema.name if schema else None,
                            "message_encoding": ch.message_encoding}
    return {"finished": finished, "topics": topics, "messages": sum(counts.values()),
            "chunks": chunks, "compression": sorted(compression), "start_time": start,
            "end_time": end, "time_source": time_source, "metadata": names,
            "library": scan.library}


# ------------------------------------------------------------------------------- mpq inspect
def format_summary(s: dict[str, Any]) -> str:
    """The human-readable table ``mpq inspect`` prints."""
    state = "finished" if s["finished"] else "UNFINISHED"
    if s["note"]:
        state += f"; {s['note']}"
    comp = ", ".join(s["compression"]) or "-"
    lines = [f"{s['path']}  ({state}; {s['chunks']} chunks, compression {comp})"]
    t0, t1 = s["start_time"], s["end_time"]
    if t0 is None:
        lines.append("time span: no messages")
    elif s["time_source"] == "index":
        lines.append(f"time span: experience {t0} .. {t1} (log time = experience index)")
    else:
        lines.append(f"time span: {(t1 - t0) / 1e9:.3f} s")
    width = max([len("topic")] + [len(t) for t in s["topics"]])
    lines.append(f"{'topic':<{width}}  {'messages':>8}  schema")
    for topic, info in s["topics"].items():
        lines.append(f"{topic:<{width}}  {info['count']:>8}  {info['schema'] or '-'}")
    lines.append(f"{'total':<{width}}  {s['messages']:>8}")
    lines.append("metadata: " + (", ".join(s["metadata"]) or "-"))
    status = s.get("run_status")
    if status is not None:
        note = _RUN_NOTES.get(status, status)
        if s.get("recovered"):
            note = note.split("; `mpq recover")[0] + f"; its complete copy: {s['recovered']}"
        elif s["finished"] and note.startswith(KILLED):  # the log helper outlived the run
            note = note.split("; `mpq recover")[0] + "; its log helper finished the log"
        lines.append("run: " + note.replace("RUN", str(Path(s["path"]).parent)))
    return "\n".join(lines)


_RUN_NOTES = {
    KILLED: (f"killed (summary.json says running, but no process holds its {LOCK}); "
             f"`mpq recover RUN` writes its log as a complete MCAP file"),
    RUNNING: f"running (its process holds {LOCK})",
    INCOMPLETE: (f"incomplete (summary.json says running, and there is no {LOCK} to tell "
                 f"whether its process is still there: a run of an mpq before run locks)"),
}


def _missing_log(path: Path) -> str:
    """Why ``path``, a log that is not there, is missing, as far as its run directory
    says: a run made with ``logger=off`` has config.yaml and summary.json but no run.mcap."""
    config = path.parent / "config.yaml"
    if path.name == "run.mcap" and config.is_file():
        import yaml  # with Hydra; only needed here

        try:
            logger = (yaml.safe_load(config.read_text()) or {}).get("logger")
        except (OSError, UnicodeDecodeError, AttributeError, yaml.YAMLError):
            logger = None
        if isinstance(logger, dict) and logger.get("enabled") is False:
            return (f"{path.parent}: no run.mcap: the run was made with logger=off "
                    f"(its config.yaml has logger.enabled: false); summary.json holds its "
                    f"results")
    return f"{path}: no such file"


def inspect_main(argv: Sequence[str] | None = None) -> int:
    """``mpq inspect FILE [--json]``: summarise an MCAP log. 0 on success, 2 on a bad file."""
    parser = argparse.ArgumentParser(prog="mpq inspect",
                                     description="Summarise a run's MCAP log.")
    parser.add_argument("file", help="a run.mcap (or the run directory holding it)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    path = Path(args.file)
    if path.is_dir():
        path = path / "run.mcap"
    try:
        s = summarise(path)
        # the run's status, where the log is in a run directory (mpq_cli.runlock)
        in_run = path.name == "run.mcap" and (path.parent / "summary.json").is_file()
        s["run_status"] = live_status(path.parent) if in_run else None
        copy = path.parent / RECOVERED
        s["recovered"] = str(copy) if in_run and copy.is_file() else None
    except FileNotFoundError:
        print(f"mpq inspect: {_missing_log(path)}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"mpq inspect: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0
