"""The run's MCAP log written by a helper process, so that a run's learning loop only copies
each experience's numbers (about 2 µs) while the formatting and the ``mcap`` writer (about
8 µs of pure Python an experience) run on another core.

:class:`ProcessRunLog` has the methods of :class:`~mpq_cli.log.writer.RunLog` the runner uses
and produces the same file: the helper runs a ``RunLog``, and every message goes to it through
one pipe, in order, stamped with its log time in this process. Experiences are sent in batches
of up to 512 (``BATCH``), with the counters (``stats``) logged between them, and at least
every half ``flush_interval_s``; the other messages go at once. The helper closes the
open chunk at least every half ``flush_interval_s`` too (also when nothing arrives), so a run
killed with SIGKILL loses at most about ``flush_interval_s`` of its log. If only the run is
killed, the helper sees the pipe close, writes what it has and finishes the file (summary
section and all). The helper ignores SIGINT and SIGTERM: the run decides when the log ends.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from mpq_cli.log.encoding import (
    BATCH,
    ExperienceBlock,
    LogClock,
    experience_block,
    floats,
    indexed,
    to_container,
)
from mpq_cli.log.schemas import TOPIC_EVAL, TOPIC_SNAPSHOT, TOPIC_STATS
from mpq_cli.log.writer import RunLog

__all__ = ["LogWriterError", "ProcessRunLog"]


class LogWriterError(RuntimeError):
    """The helper process could not write the log."""


def _serve(conn: Connection, run_end: Connection, path: str, kwargs: dict[str, Any]) -> None:
    """The helper's loop: open the RunLog, apply every request, finish the file."""
    run_end.close()  # a forked copy of the run's end would keep the pipe from ever closing
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        log = RunLog(path, **kwargs)
    except Exception as exc:  # noqa: BLE001 - reported to the run, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    half = (kwargs.get("flush_interval_s") or 2.0) / 2
    error: str | None = None
    try:
        while True:
            if not conn.poll(half):
                log.flush()  # nothing arrived for a while: what we have goes to disk
                continue
            try:
                item = conn.recv()
            except (EOFError, OSError):
                break  # the run is gone: finish the file with what arrived
            kind = item[0]
            if kind == "blocks":
                for block in item[1]:
                    if isinstance(block, ExperienceBlock):
                        log.write_block(block)
                    elif isinstance(block, list):
                        log.write_rows(block)  # rows whose vectors differ in length
                    else:
                        _write_message(log, block)  # counters sent with the rows
            elif kind == "msg":
                _write_message(log, item)
            elif kind == "meta":
                log.metadata(item[1], item[2])
            elif kind == "flush":
                log.flush()
            elif kind == "close":
                break
    except Exception as exc:  # noqa: BLE001 - e.g. the disk is full
        error = f"{type(exc).__name__}: {exc}"
    finally:
        try:
            log.close()
        except Exception as exc:  # noqa: BLE001
            error = error or f"{type(exc).__name__}: {exc}"
    try:
        conn.send(("closed", error))
    except (BrokenPipeError, OSError):
        pass


def _context() -> Any:
    # fork starts in milliseconds; elsewhere (macOS, Windows) spawn is the safe default
    return mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")


def _write_message(log: RunLog, item: tuple[Any, ...]) -> None:
    """Write a ``("msg", topic, index, message, log time)`` request."""
    _, topic, index, message, t = item
    if topic == TOPIC_SNAPSHOT:  # the partition is drawn here, not in the run
        log.write_snapshot(index, message, t)
    else:
        log.write_message(topic, index, message, t)
    if topic == TOPIC_EVAL:
        log.flush()


class ProcessRunLog:
    """A :class:`~mpq_cli.log.writer.RunLog` in a helper process (module docstring); same
    arguments. Raises :class:`LogWriterError` if the helper cannot open or write the file."""

    def __init__(self, path: str | os.PathLike[str], *, every: int = 1,
                 compression: str = "zstd", chunk_size: int = 128 * 1024,
                 time_source: str = "monotonic", flush_interval_s: float | None = 1.0,
                 config: Mapping[str, Any] | None = None) -> None:
        if int(every) < 0:
            raise ValueError(f"every must be >= 0, got {every}")
        p = Path(path)
        self.path = p / "run.mcap" if p.is_dir() else p
        self.every = int(every)
        self.time_source = time_source
        self.flush_interval_s = flush_interval_s
        self._send_every = (flush_interval_s or 2.0) / 2
        self._log_time = LogClock(time_source)
        self._pending: list[tuple[Any, ...]] = []  # rows of experience(), not yet a block
        # what goes with the next send, in order: blocks, rows, and counters' messages
        self._blocks: list[ExperienceBlock | list[tuple[Any, ...]] | tuple[Any, ...]] = []
        self._buffered = 0  # rows in _blocks
        self._last_send = time.monotonic()
        kwargs = dict(every=every, compression=compression, chunk_size=chunk_size,
                      time_source=time_source, flush_interval_s=flush_interval_s,
                      config=to_container(config) if config is not None else None)
        ctx = _context()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self._conn, str(self.path), kwargs),
                                 name="mpq-log-writer", daemon=True)
        self._proc.start()
        child.close()
        kind, msg = self._conn.recv()
        if kind != "ready":
            self._proc.join(5)
            raise LogWriterError(f"{self.path}: {msg}")
        self._open = True

    # -- context manager, state
    def __enter__(self) -> ProcessRunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return not self._open

    def _send(self, item: tuple[Any, ...]) -> None:
        if not self._open:
            raise ValueError(f"{self.path}: the log is closed")
        try:
            self._conn.send(item)
        except (BrokenPipeError, OSError) as exc:
            self._open = False
            raise LogWriterError(f"{self.path}: {self._why_stopped(exc)}") from None

    def _why_stopped(self, exc: BaseException) -> str:
        """Why the helper stopped: its own last word if it left one (a full disk, a file
        too large), else what the broken pipe says."""
        try:
            if self._conn.poll(0):
                kind, error = self._conn.recv()
                if kind == "closed" and error:
                    return str(error)
        except (EOFError, OSError, ValueError):
            pass
        return f"the log writer stopped ({exc})"

    def _block_pending(self) -> None:
        """The rows of ``experience`` so far, as one block (columns: the pipe carries arrays
        for a fraction of what as many tuples cost, on both sides)."""
        if self._pending:
            rows, self._pending = self._pending, []
            block = ExperienceBlock.of_rows(rows)
            self._blocks.append(rows if block is None else block)
            self._buffered += len(rows)

    def _send_pending(self) -> None:
        self._block_pending()
        if self._blocks:
            blocks, self._blocks, self._buffered = self._blocks, [], 0
            self._send(("blocks", blocks))
        self._last_send = time.monotonic()

    # -- messages
    def experience(self, index: int, episode: int, s: Any, a: Any, r: float, s_next: Any,
                   terminal: bool, delta: float = 0.0, applied: bool = False) -> bool:
        """As :meth:`RunLog.experience`: copy the numbers now, send them in a batch."""
        if self.every == 0 or int(index) % self.every != 0:
            return False
        if not self._open:
            raise ValueError(f"{self.path}: the log is closed")
        self._pending.append((int(index), int(episode), floats(s), floats(a), float(r),
                              floats(s_next), bool(terminal), float(delta), bool(applied),
                              self._log_time(index)))
        self._send_if_due()
        return True

    def experiences(self, start: int, episode: Any, s: Any, a: Any, r: Any, s_next: Any,
                    terminal: Any, delta: Any, applied: Any) -> int:
        """As :meth:`RunLog.experiences`: copy the rows now, send them in a batch."""
        if self.every == 0:
            return 0
        if not self._open:
            raise ValueError(f"{self.path}: the log is closed")
        block = experience_block(start, self.every, episode, s, a, r, s_next, terminal,
                                 delta, applied, self._log_time.times)
        if block is None:
            return 0
        self._block_pending()  # what came one by one before it goes first
        self._blocks.append(block)
        self._buffered += len(block.indices)
        self._send_if_due()
        return len(block.indices)

    def _send_if_due(self) -> None:
        """Send what waits once it holds a batch of rows, or half a flush interval after the
        last send."""
        if (len(self._pending) + self._buffered >= BATCH
                or time.monotonic() - self._last_send >= self._send_every):
            self._send_pending()

    def _message(self, topic: str, index: int, data: Mapping[str, Any],
                 waits: bool = False) -> None:
        """Send ``data`` on ``topic`` after what waits; ``waits``: it waits with the rows for
        the next send instead."""
        message = indexed(topic, index, data)  # checked and made plain here
        item = ("msg", topic, int(index), message, self._log_time(index))
        if waits:
            self._block_pending()
            self._blocks.append(item)
            self._send_if_due()
        else:
            self._send_pending()
            self._send(item)

    def snapshot(self, index: int, snapshot: Mapping[str, Any]) -> None:
        self._message(TOPIC_SNAPSHOT, index, snapshot)

    def stats(self, index: int, counters: Mapping[str, Any]) -> None:
        # Counters are flat numbers (Approximator.stats), so the dict indexed() makes is the
        # message as it is now: it waits for the next send with the experiences instead of
        # taking a send of its own. (A send for the counters after each block of 100
        # experiences, and one for the block before them, were 0.6 of the run's 3.4 s of a
        # 112,211-experience batch run, the run waiting on the pipe.)
        self._message(TOPIC_STATS, index, counters, waits=True)

    def eval(self, index: int, results: Mapping[str, Any]) -> None:
        self._message(TOPIC_EVAL, index, results)

    def metadata(self, name: str, data: Mapping[str, Any]) -> None:
        self._send_pending()
        self._send(("meta", name, dict(data)))

    def config(self, cfg: Mapping[str, Any]) -> None:
        self.metadata("config", cfg)

    def flush(self) -> None:
        """Send what is buffered and have the helper close its chunk."""
        if self._open:
            self._send_pending()
            self._send(("flush",))

    def close(self, timeout: float = 60.0) -> None:
        """Send the rest, let the helper finish the file, and wait for it (idempotent)."""
        if not self._open:
            return
        error: str | None = None
        try:
            self._send_pending()
            self._send(("close",))
            if self._conn.poll(timeout):
                kind, error = self._conn.recv()
            else:
                error = f"the log writer did not finish within {timeout:.0f} s"
        except LogWriterError as exc:  # _send said why already
            error = str(exc).removeprefix(f"{self.path}: ")
        except (EOFError, OSError) as exc:
            error = self._why_stopped(exc)
        finally:
            self._open = False
            self._conn.close()
            self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.kill()
        if error:
            raise LogWriterError(f"{self.path}: {error}")
