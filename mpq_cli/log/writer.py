"""The run's MCAP log written in the run's own process: :class:`RunLog` (README "Logs",
docs/decisions.md D22 and D30), and :class:`RunLogWriter`, what both writers are.

The topics, schemas and metadata are :mod:`mpq_cli.log.schemas`'; the message data is made
by :mod:`mpq_cli.log.encoding`.

Log times: ``time_source="monotonic"`` (default) stamps each message with a monotonic clock in
nanoseconds, anchored at the wall-clock time the log was opened (so it never runs backwards and
Foxglove shows real dates); ``time_source="index"`` stamps it with the experience index instead
(reproducible files; the time span is then in experiences).

Chunks are compressed (``zstd`` default, ``lz4`` or ``none``), small (``chunk_size`` bytes of
uncompressed records, 128 KiB default), written to the OS as soon as they close, and closed at
least every ``flush_interval_s`` seconds and after every ``/eval``, so a killed run loses at
most its last chunk. :func:`~mpq_cli.log.reader.summarise` reads such an unfinished file
record by record, and ``mpq recover`` (:mod:`mpq_cli.log.recover`) writes it as a complete
file, which mcap's standard reader needs.
"""

from __future__ import annotations

import io
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from mcap.writer import CompressionType, Writer

from mpq_cli.log.bulk import add_messages
from mpq_cli.log.encoding import (
    BATCH,
    ExperienceBlock,
    LogClock,
    block_data,
    experience_block_data,
    experience_data,
    flatten,
    floats,
    indexed,
    message_bytes,
)
from mpq_cli.log.partition import drawn_partition
from mpq_cli.log.schemas import (
    FIRST_MESSAGE_CHANNELS,
    LOG_METADATA,
    PROFILE,
    SCHEMAS,
    TOPIC_EVAL,
    TOPIC_EXPERIENCE,
    TOPIC_PARTITION,
    TOPIC_SNAPSHOT,
    TOPIC_STATS,
)

__all__ = ["RunLog", "RunLogWriter"]

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}
_TIME_SOURCES = ("monotonic", "index")


class RunLogWriter(Protocol):
    """What a run writes its log through: :class:`RunLog` (in this process) and
    :class:`~mpq_cli.log.process_writer.ProcessRunLog` (a helper process) both are one."""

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
        self._log_time = LogClock(time_source)
        self._last_flush = time.monotonic()
        self._fh: io.BufferedWriter | None = open(self.path, "wb")
        self._writer = Writer(self._fh, chunk_size=int(chunk_size),
                              compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=f"mpq mcaplog / {self._library()}")
        self._channels: dict[str, int] = {}
        self._templates: dict[tuple[int, int, int], str] = {}
        self._pending: list[tuple[Any, ...]] = []
        self._sequence: dict[str, int] = {}
        for topic in SCHEMAS:
            if topic not in FIRST_MESSAGE_CHANNELS:
                self._register(topic)
        self.metadata(LOG_METADATA, {
            "time_source": "index" if time_source == "index" else "monotonic_ns",
            "wall_start_ns": self._log_time.wall0, "every": self.every, "compression": compression,
            "chunk_size": int(chunk_size)})
        if config is not None:
            self.config(config)
        self._fh.flush()  # the header is on disk even if the run dies at once

    def _register(self, topic: str) -> int:
        """Write ``topic``'s schema and channel records; its channel id."""
        name, schema = SCHEMAS[topic]
        schema_id = self._writer.register_schema(
            name=name, encoding="jsonschema", data=json.dumps(schema, sort_keys=True).encode())
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=schema_id)
        self._sequence[topic] = 0
        return self._channels[topic]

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
    def write_message(self, topic: str, index: int, message: Mapping[str, Any],
                      t: int | None = None) -> None:
        """Add ``message`` (with its index, as :func:`~mpq_cli.log.encoding.indexed` makes
        it) on ``topic``; ``t`` is its log time (default: now, or the index)."""
        self._write_bytes(topic, index, message_bytes(message), t)

    def _write_bytes(self, topic: str, index: int, data: bytes, t: int | None = None) -> None:
        """Add one message; ``t`` is its log time (default: now, or the index)."""
        if self._fh is None:
            raise ValueError(f"{self.path}: the log is closed")
        if self._pending:
            self._drain()  # keep the file in the order things happened
        if t is None:
            t = self._log_time(index)
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._register(topic)
        seq = self._sequence[topic]
        self._sequence[topic] = seq + 1
        self._writer.add_message(channel_id=channel, log_time=t, data=data,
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
        self._pending.append((int(index), int(episode), floats(s), floats(a), float(r),
                              floats(s_next), bool(terminal), float(delta), bool(applied),
                              self._log_time(index)))
        if len(self._pending) >= BATCH or (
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
        new = experience_block_data(start, self.every, episode, s, a, r, s_next, terminal,
                                    delta, applied, self._log_time.times, self._templates)
        if new:
            self._drain()  # what came one by one before it goes first
            self._write_experiences(new)
        return len(new)

    def write_block(self, block: ExperienceBlock) -> None:
        """Write an :class:`~mpq_cli.log.encoding.ExperienceBlock` (log times included),
        after what is buffered."""
        self._drain()
        self._write_experiences(block_data(block, self._templates))

    def write_rows(self, rows: list[tuple[Any, ...]]) -> None:
        """Write experience rows (:mod:`~mpq_cli.log.encoding`: as :meth:`experience` copies
        them, log time included), after what is buffered."""
        self._pending.extend(rows)
        self._drain()

    def _drain(self) -> None:
        """Write the buffered experiences, each as its own /experience message
        (:func:`experience_data`)."""
        pending, self._pending = self._pending, []
        if pending:
            self._write_experiences(experience_data(pending, self._templates))

    def _write_experiences(self, messages: list[tuple[int, bytes]]) -> None:
        """Write formatted /experience messages ``(log time, data)``, in order."""
        self._sequence[TOPIC_EXPERIENCE] = add_messages(
            self._writer, self._channels[TOPIC_EXPERIENCE], self._sequence[TOPIC_EXPERIENCE],
            messages)
        if (self.flush_interval_s is not None
                and time.monotonic() - self._last_flush >= self.flush_interval_s):
            self.flush()
        else:
            self._fh.flush()  # type: ignore[union-attr]  # a chunk that just closed goes out

    def _indexed(self, topic: str, index: int, data: Mapping[str, Any]) -> None:
        self.write_message(topic, index, indexed(topic, index, data))

    def snapshot(self, index: int, snapshot: Mapping[str, Any]) -> None:
        """Log ``approximator.snapshot()`` on ``/approx/snapshot``, and a tree learner's
        partition on ``/approx/partition``."""
        self.write_snapshot(index, indexed(TOPIC_SNAPSHOT, index, snapshot))

    def write_snapshot(self, index: int, message: Mapping[str, Any],
                       t: int | None = None) -> None:
        """Add a snapshot message (as :func:`~mpq_cli.log.encoding.indexed` makes it) and,
        if it has leaf boxes, its partition (:func:`~mpq_cli.log.partition.drawn_partition`)
        at the same log time ``t`` (default: now, or the index)."""
        if t is None:
            t = self._log_time(index)
        self.write_message(TOPIC_SNAPSHOT, index, message, t)
        data = drawn_partition(message, t)
        if data is not None:
            self._write_bytes(TOPIC_PARTITION, index, data, t)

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

