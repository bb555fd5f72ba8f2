"""``mpq recover RUN``: a killed run's log as a complete MCAP file, what ``mcap recover`` does.

A run killed outright (SIGKILL to its process group, the out-of-memory killer, a lost machine)
leaves a ``run.mcap`` without its summary section, often cut off inside a chunk. ``mcap``'s
standard reader (``make_reader(f).iter_messages()``) then fails: it takes the file's last
bytes for the footer, and in a cut-off file they are the middle of a chunk, whose "record
length" is nonsense (``RecordLengthLimitExceeded``). No layout of the chunks avoids that,
since whatever the writer last wrote before the kill ends the file.

:func:`recover` reads the file front to back with ``mcap``'s stream reader
(:class:`~mpq_cli.log.reader.RecordScan`: every whole chunk, CRC-checked, up to the cut) and
writes what it read with ``mcap``'s own writer: the same schemas, channels, messages (log
and publish times, sequence numbers, data) and metadata, in file order, in chunks of the same
compression, then the summary section with the chunk and message indexes. The original is
never changed; the copy is written beside it (``run.recovered.mcap``) under a temporary name
and renamed when complete.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from mpq_cli.cli_args import parse_args
from mpq_cli.log.reader import MAGIC, RecordScan, is_complete, not_mcap
from mpq_cli.runlock import LOCK, RUNNING, live_status

__all__ = ["RECOVERED", "NothingToRecover", "RecoverError", "recover", "recover_main"]

RECOVERED = "run.recovered.mcap"
"""The complete copy of a killed run's log that ``mpq recover RUN`` writes beside it."""

_CHUNK_SIZE = 128 * 1024  # RunLog's own
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "": CompressionType.NONE}


class RecoverError(ValueError):
    """No place to write the copy; the message names the file."""


class NothingToRecover(RecoverError):
    """The file is complete already."""


def recover(path: str | os.PathLike[str], out: str | os.PathLike[str]) -> dict[str, Any]:
    """Write ``out``, a complete MCAP file with everything of ``path`` that can be read
    (module docstring), and say what it holds: ``messages``, ``chunks``, ``topics`` (count
    per topic), ``metadata`` (names), ``read_bytes`` and ``size`` of ``path`` (the bytes
    after ``read_bytes`` were unreadable) and ``stopped`` (what stopped the reading, or
    None). ``path`` is left as it was.

    Raises :class:`NothingToRecover` if ``path`` is complete already,
    :class:`RecoverError` if ``out`` exists, ``FileNotFoundError`` without ``path``,
    ``ValueError("PATH: not an MCAP file (...)")`` and ``OSError`` as reading does.
    """
    src, dst = Path(path), Path(out)
    with open(src, "rb") as fh:
        head = fh.read(len(MAGIC))
        if head != MAGIC:
            raise not_mcap(src, "empty file" if not head else "bad magic bytes")
    if is_complete(src):
        raise NothingToRecover(f"{src}: complete already (it has its summary section); "
                               f"nothing to recover")
    if dst.exists():
        raise RecoverError(f"{dst}: exists; recovering never overwrites a file "
                           f"(remove it or pass --out)")
    tmp = dst.with_name(dst.name + ".tmp")
    try:
        with open(src, "rb") as fh, open(tmp, "wb") as sink:
            size = os.fstat(fh.fileno()).st_size
            result = _copy(RecordScan(fh, src), sink)
            sink.flush()
            os.fsync(sink.fileno())  # whole on disk before it takes the name
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    result.update(size=size, path=str(src), out=str(dst))
    return result


def _copy(scan: RecordScan, sink: Any) -> dict[str, Any]:
    """Write every record ``scan`` reads to ``sink`` through a fresh ``mcap`` writer."""
    writer: Writer | None = None
    schemas: dict[int, int] = {0: 0}  # the file's ids -> the copy's (0: no schema)
    channels: dict[int, int] = {}
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    metadata: list[str] = []
    header: Header | None = None
    chunks = 0
    pending: list[Any] = []  # the records before the first chunk says its compression

    def start(compression: str) -> Writer:
        assert header is not None
        w = Writer(sink, chunk_size=_CHUNK_SIZE,
                   compression=_COMPRESSION.get(compression, CompressionType.ZSTD))
        w.start(profile=header.profile, library=f"{header.library} / mpq recover")
        return w

    def put(w: Writer, rec: Any) -> None:
        if isinstance(rec, Schema):
            if rec.id not in schemas:
                schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in channels:
                channels[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0),
                    dict(rec.metadata))
                topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            if rec.channel_id in channels:  # a message without its channel cannot be read
                w.add_message(channels[rec.channel_id], rec.log_time, rec.data,
                              rec.publish_time, rec.sequence)
                topic = topics[rec.channel_id]
                counts[topic] = counts.get(topic, 0) + 1
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
            metadata.append(rec.name)
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                             rec.data)

    for record, inner in scan:
        if isinstance(record, Header):
            header = record
            continue
        if isinstance(record, Chunk):
            chunks += 1
            if writer is None:
                writer = start(record.compression)
                for rec in pending:
                    put(writer, rec)
        if writer is None:
            pending.extend(inner)
            continue
        for rec in inner:
            put(writer, rec)
    if writer is None:  # no chunk at all: nothing says how to compress
        writer = start("zstd")
        for rec in pending:
            put(writer, rec)
    writer.finish()
    return {"messages": sum(counts.values()), "chunks": chunks, "topics": counts,
            "metadata": metadata, "read_bytes": scan.end, "stopped": scan.stopped}


def recover_main(argv: Sequence[str] | None = None) -> int:
    """``mpq recover RUN [--out OUT]``: 0 when the copy is written (or the log is complete
    already: nothing is written), 2 for bad input or a run still running."""
    parser = argparse.ArgumentParser(
        prog="mpq recover",
        description="Write a killed run's log as a complete MCAP file (summary section and "
                    "indexes), leaving the original as it is.")
    parser.add_argument("run", help="a run directory (its run.mcap) or an .mcap file")
    parser.add_argument("--out", "-o", default=None,
                        help=f"the file to write (default: {RECOVERED} in the run "
                             f"directory, or FILE.recovered.mcap beside FILE)")
    args = parse_args(parser, argv)
    if isinstance(args, int):
        return args
    given = Path(args.run)
    if given.is_dir():
        run_dir, path = given, given / "run.mcap"
        default = given / RECOVERED
    else:
        run_dir, path = given.parent, given
        default = given.with_name(f"{given.stem}.recovered.mcap")
    if (run_dir / "summary.json").is_file() and live_status(run_dir) == RUNNING:
        print(f"mpq recover: {run_dir}: the run is still running (its process holds "
              f"{LOCK}); recover its log once it has ended", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out is not None else default
    if args.out is not None and not out.parent.is_dir():  # blame --out, not the run
        print(f"mpq recover: --out: {out.parent}: no such folder", file=sys.stderr)
        return 2
    try:
        r = recover(path, out)
    except NothingToRecover as exc:
        print(f"mpq recover: {exc}")
        return 0
    except FileNotFoundError:
        print(f"mpq recover: {path}: no such file", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"mpq recover: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    lost = r["size"] - r["read_bytes"]
    tail = (f"; the last {lost:,} bytes of {path} (what the kill cut off) could not be read"
            if lost > 0 else "")
    per_topic = ", ".join(f"{t} {n:,}" for t, n in r["topics"].items()) or "no messages"
    print(f"mpq recover: wrote {r['out']}: {r['messages']:,} messages ({per_topic}) from "
          f"{r['chunks']} chunks of {path}{tail}; {path} is left as it was")
    return 0
