"""How both run-log writers (:class:`~mpq_cli.log.writer.RunLog` in the run's process,
:class:`~mpq_cli.log.process_writer.ProcessRunLog` through a helper) turn what a run logs
into MCAP message data: the rows of ``/experience`` (copied into plain Python values with
:func:`floats` / :func:`experience_rows`, formatted from templates by
:func:`experience_data` / :func:`experience_block_data`), the other topics' messages
(:func:`indexed`, :func:`jsonable`) and metadata (:func:`flatten`).

An experience row is the tuple ``(index, episode, s, a, r, s_next, terminal, delta,
applied, log_time)``, the vectors as lists of floats.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np

__all__ = ["BATCH", "ExperienceBlock", "LogClock", "LogTimes", "block_data", "experience_block",
           "experience_block_data", "experience_data", "experience_rows", "flatten", "floats",
           "indexed", "jsonable", "message_bytes", "to_container"]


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


BATCH = 512
"""Experiences buffered before they are formatted and written together (``RunLog``) or
sent to the helper together (``ProcessRunLog``)."""


def floats(v: Any) -> list[float]:
    """A vector's coordinates as Python floats."""
    if type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1:
        return v.tolist()  # type: ignore[no-any-return]  # the common case, no copy
    return [float(x) for x in np.asarray(v, dtype=np.float64).ravel().tolist()]


LogTimes = Callable[[np.ndarray], np.ndarray]
"""The log times (ns, int64) of rows logged together, from their indices
(:meth:`LogClock.times`)."""


class LogClock:
    """Log times as ``run.mcap`` stamps them: the experience index (``time_source="index"``),
    else a monotonic clock in ns anchored at the wall clock when the clock was made."""

    def __init__(self, time_source: str) -> None:
        self.by_index = time_source == "index"
        self.wall0 = time.time_ns()
        self._mono0 = time.monotonic_ns()

    def __call__(self, index: int) -> int:
        """The log time of something logged now at experience ``index``."""
        if self.by_index:
            return int(index)
        return self.wall0 + (time.monotonic_ns() - self._mono0)

    def times(self, indices: np.ndarray) -> np.ndarray:
        """The log times of rows logged together: their indices, or one clock reading for
        all of them (one reading a row was a tenth of the log's cost in the run's process)."""
        if self.by_index:
            return np.array(indices, dtype=np.int64)
        return np.full(len(indices), self(0), dtype=np.int64)


def experience_rows(start: int, every: int, episode: Any, s: Any, a: Any, r: Any,
                    s_next: Any, terminal: Any, delta: Any, applied: Any,
                    log_times: LogTimes) -> list[tuple[Any, ...]]:
    """The pending entries ``experience`` would make for rows ``start, start + 1, ...``:
    those whose index ``every`` selects, with the same Python values. ``episode`` is every
    row's episode, or an array of each row's."""
    block = experience_block(start, every, episode, s, a, r, s_next, terminal, delta, applied,
                             log_times)
    return [] if block is None else block.rows()


def _selection(start: int, every: int, n: int,
               episode: Any) -> tuple[slice, range, list[int]]:
    """Which of rows ``start .. start + n - 1`` ``every`` selects: the rows, their indices
    and their episodes (``episode``: every row's, or an array of each row's)."""
    sel = slice((-start) % every, n, every)
    indices = range(start + sel.start, start + n, every)
    episodes = ([int(episode)] * len(indices) if np.ndim(episode) == 0
                else np.asarray(episode, dtype=np.int64).reshape(n)[sel].tolist())
    return sel, indices, episodes


def experience_data(pending: list[tuple[Any, ...]],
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


def experience_block_data(start: int, every: int, episode: Any, s: Any, a: Any, r: Any,
                          s_next: Any, terminal: Any, delta: Any, applied: Any,
                          log_times: LogTimes,
                          templates: dict[tuple[int, int, int], str]) -> list[tuple[int, bytes]]:
    """``experience_data(experience_rows(...))`` in one pass over columns: the same
    messages, formatted without making each row's entry first."""
    block = experience_block(start, every, episode, s, a, r, s_next, terminal, delta, applied,
                             log_times)
    return [] if block is None else block_data(block, templates)


def experience_block(start: int, every: int, episode: Any, s: Any, a: Any, r: Any,
                     s_next: Any, terminal: Any, delta: Any, applied: Any,
                     log_times: LogTimes) -> ExperienceBlock | None:
    """The rows ``start, start + 1, ...`` that ``every`` selects, as an
    :class:`ExperienceBlock` of copies (None if there are none), stamped by
    ``log_times``."""
    n = len(r)
    if n == 0:
        return None
    sel, indices, episodes = _selection(start, every, n, episode)
    if not indices:
        return None

    def col(v: Any, dtype: Any, width: bool = True) -> np.ndarray:
        shaped = np.asarray(v, dtype=dtype).reshape((n, -1) if width else n)
        return np.array(shaped[sel], dtype=dtype)  # a copy: the caller's arrays move on

    idx = np.arange(indices.start, indices.stop, indices.step, dtype=np.int64)
    times = np.array(log_times(idx), dtype=np.int64).reshape(len(idx))
    return ExperienceBlock(
        idx, np.asarray(episodes, dtype=np.int64),
        col(s, np.float64), col(a, np.float64), col(r, np.float64, False),
        col(s_next, np.float64), col(terminal, np.bool_, False), col(delta, np.float64, False),
        col(applied, np.bool_, False), times)


class ExperienceBlock(NamedTuple):
    """Experience rows as columns (the vectors as ``(n, k)`` float arrays, the times in
    nanoseconds): what :class:`~mpq_cli.log.process_writer.ProcessRunLog` sends its helper,
    which a pipe carries for a fraction of what as many row tuples cost."""

    indices: np.ndarray
    episode: np.ndarray
    s: np.ndarray
    a: np.ndarray
    r: np.ndarray
    s_next: np.ndarray
    terminal: np.ndarray
    delta: np.ndarray
    applied: np.ndarray
    log_time: np.ndarray

    @staticmethod
    def of_rows(rows: list[tuple[Any, ...]]) -> ExperienceBlock | None:
        """The rows :func:`floats`-copied as ``experience`` makes them, as columns; None if
        their vectors differ in length (they then go as rows)."""
        cols = list(zip(*rows, strict=True))
        try:
            vectors = [np.array(cols[k], dtype=np.float64) for k in (2, 3, 5)]
        except ValueError:  # ragged: vectors of different lengths
            return None
        if any(v.ndim != 2 for v in vectors):
            return None
        return ExperienceBlock(
            np.array(cols[0], dtype=np.int64), np.array(cols[1], dtype=np.int64), vectors[0],
            vectors[1], np.array(cols[4], dtype=np.float64), vectors[2],
            np.array(cols[6], dtype=np.bool_), np.array(cols[7], dtype=np.float64),
            np.array(cols[8], dtype=np.bool_), np.array(cols[9], dtype=np.int64))

    def rows(self) -> list[tuple[Any, ...]]:
        """The block as :func:`experience_rows` entries."""
        return list(zip(self.indices.tolist(), self.episode.tolist(), self.s.tolist(),
                        self.a.tolist(), self.r.tolist(), self.s_next.tolist(),
                        self.terminal.tolist(), self.delta.tolist(), self.applied.tolist(),
                        self.log_time.tolist(), strict=True))


def block_data(block: ExperienceBlock,
               templates: dict[tuple[int, int, int], str]) -> list[tuple[int, bytes]]:
    """``experience_data(block.rows())``: the same messages, formatted column by column."""
    b = block
    if not all(np.isfinite(v).all() for v in (b.s, b.a, b.s_next, b.r, b.delta)):
        return experience_data(b.rows(), templates)  # nan and inf: JSON null, the slow way
    shape = (b.s.shape[1], b.a.shape[1], b.s_next.shape[1])
    template = templates.get(shape)
    if template is None:
        template = templates[shape] = _experience_template(*shape)
    words = ("false", "true")
    terms = [words[t] for t in b.terminal.tolist()]
    done = [words[t] for t in b.applied.tolist()]
    sv, av, s2v = (c.T.tolist() for c in (b.s, b.a, b.s_next))
    rows = zip(b.indices.tolist(), b.episode.tolist(), *sv, *av, b.r.tolist(), *s2v, terms,
               b.delta.tolist(), done, strict=True)
    return [(t, (template % row).encode())
            for t, row in zip(b.log_time.tolist(), rows, strict=True)]


def _experience_template(ns: int, na: int, ns2: int) -> str:
    """A %-format for an /experience message with vectors of these lengths."""
    def vec(n: int) -> str:
        return "[" + ",".join(["%r"] * n) + "]"

    return ('{"index":%d,"episode":%d,"s":' + vec(ns) + ',"a":' + vec(na) + ',"r":%r,'
            '"s_next":' + vec(ns2) + ',"terminal":%s,"delta":%r,"applied":%s}')


def to_container(cfg: Any) -> Any:
    """An OmegaConf config as plain dicts/lists (resolved); anything else unchanged."""
    if type(cfg).__name__ in ("DictConfig", "ListConfig"):
        from omegaconf import OmegaConf  # only present with Hydra

        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested mapping to ``{"a.b.c": "value"}``: strings kept, everything else JSON-dumped."""
    out: dict[str, str] = {}
    for key, value in to_container(data).items():
        name = f"{prefix}{key}"
        value = to_container(value)
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, name + "."))
        elif isinstance(value, str):
            out[name] = value
        else:
            out[name] = json.dumps(jsonable(value), sort_keys=True)
    return out



def message_bytes(message: Mapping[str, Any]) -> bytes:
    """A message as compact JSON (numpy values, tuples as keys, nan and inf made plain)."""
    try:  # plain data (the usual case) needs no conversion
        text = json.dumps(message, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        text = json.dumps(jsonable(message), separators=(",", ":"), allow_nan=False)
    return text.encode()


def indexed(topic: str, index: int, data: Mapping[str, Any]) -> dict[str, Any]:
    """``{**data, "index": index}`` as plain data; a different ``index`` in ``data`` is an
    error."""
    data = to_container(data)
    if "index" in data and data["index"] != index:
        raise ValueError(f"{topic}: the message's 'index' ({data['index']}) "
                         f"differs from index={index}")
    return {**data, "index": int(index)}

