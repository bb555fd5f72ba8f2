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
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = ["BATCH", "experience_block_data", "experience_data", "experience_rows", "flatten",
           "floats", "indexed", "jsonable", "message_bytes", "to_container"]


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


def experience_rows(start: int, every: int, episode: Any, s: Any, a: Any, r: Any,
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
                          log_time: Callable[[int], int],
                          templates: dict[tuple[int, int, int], str]) -> list[tuple[int, bytes]]:
    """``experience_data(experience_rows(...))`` in one pass over columns: the same
    messages, formatted without making each row's entry first."""
    n = len(r)
    if n == 0:
        return []
    sel, indices, episodes = _selection(start, every, n, episode)
    cols = [np.asarray(v, dtype=np.float64).reshape(n, -1)[sel] for v in (s, a, s_next)]
    r_, d_ = (np.asarray(v, dtype=np.float64).reshape(n)[sel] for v in (r, delta))
    if not all(np.isfinite(v).all() for v in (*cols, r_, d_)):
        return experience_data(experience_rows(start, every, episode, s, a, r, s_next,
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

