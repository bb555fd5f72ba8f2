"""Reading a run's ``run.mcap``, finished or not: :func:`summarise` (what ``mpq inspect``
shows), :func:`read_messages` (the decoded messages of some topics, what the report reads),
:func:`is_complete`, and :class:`RecordScan` (the records front to back, as far as they can
be read, which ``mpq recover`` copies).

A run killed before closing its log leaves a file without its summary section, often cut off
inside a chunk; mcap's standard reader fails on it, so these read such a file record by
record and keep what came before the cut.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO, cast

from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream

from mpq_cli.log.schemas import LOG_METADATA

__all__ = ["MAGIC", "UNFINISHED_NOTE", "RecordScan", "is_complete", "not_mcap",
           "read_messages", "summarise"]

MAGIC = b"\x89MCAP0\r\n"
UNFINISHED_NOTE = "no summary (unfinished file)"


def not_mcap(path: Any, why: str) -> ValueError:
    """The error for ``path``, which is not an MCAP file (``why``)."""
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
            raise not_mcap(path, "empty file")
        if head != MAGIC:
            raise not_mcap(path, "bad magic bytes")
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


class _Upto:
    """``fh`` read as far as offset ``limit``, as if the file ended there (``read`` and
    ``tell``: what mcap's stream reader and :class:`RecordScan` use)."""

    def __init__(self, fh: BinaryIO, limit: int) -> None:
        self._fh, self._limit = fh, limit

    def read(self, size: int = -1) -> bytes:
        left = max(self._limit - self._fh.tell(), 0)
        return self._fh.read(left if size < 0 else min(size, left))

    def tell(self) -> int:
        return self._fh.tell()


class RecordScan:
    """An MCAP file's records front to back, as far as they can be read, with ``mcap``'s
    stream reader. Iterating yields each record outside chunks as ``(record, [record])``
    and each chunk as ``(chunk, the records inside it)``, CRC-checked: all of them, or for
    a damaged chunk none. It stops quietly at a truncated or damaged tail (a killed run's
    half-written chunk); ``stopped`` then says what stopped it, and ``end`` is the offset
    just past the last record read. A file that does not start with an MCAP header is a
    ``ValueError("PATH: not an MCAP file (...)")``."""

    def __init__(self, fh: BinaryIO, path: Path) -> None:
        # only the bytes there now: a live run's writer may add them faster than a scan
        # reads, and a scan that followed it would never end
        self._fh = cast(BinaryIO, _Upto(fh, os.fstat(fh.fileno()).st_size))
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
                    raise not_mcap(self._path, "no header record")
                inner = (breakup_chunk(record, validate_crc=True)
                         if isinstance(record, Chunk) else [record])
                self.end = self._fh.tell()
                yield record, inner
            self.end = self._fh.tell()  # the closing magic bytes
        except Exception as exc:  # a truncated or damaged tail: what came before stands
            if self.library is None:
                if isinstance(exc, ValueError):
                    raise
                raise not_mcap(self._path,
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


def is_complete(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` ends with a footer that leads to a summary section (False for a file
    that cannot be read)."""
    try:
        fh = open(path, "rb")
    except OSError:
        return False
    with fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() < 2 * len(MAGIC):
            return False
        fh.seek(-len(MAGIC), os.SEEK_END)
        if fh.read(len(MAGIC)) != MAGIC:
            return False
        fh.seek(0)
        try:
            return make_reader(fh).get_summary() is not None
        except Exception:  # noqa: BLE001 - a damaged end: not complete
            return False


def _indexed_messages(fh: BinaryIO, summary: Any, out: dict[str, list[Any]]) -> None:
    """The decoded messages of the topics ``out`` holds, appended to it in file order, read
    through a finished file's indexes: each chunk's message index gives where in the chunk
    those topics' messages lie, so only they are parsed, not every experience around them
    (mcap's own ``iter_messages`` parses each record of each chunk it opens: 20 s of a
    reproduce's report, for the tuples curves' few ``/approx/stats`` messages a chunk)."""
    channels = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in out}
    record_head = 1 + 8  # a record's opcode and length
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        wanted = [cid for cid in ci.message_index_offsets if cid in channels]
        if not wanted:
            continue
        at: list[tuple[int, int]] = []
        for cid in wanted:
            fh.seek(ci.message_index_offsets[cid] + record_head)
            at += [(offset, cid) for _, offset in MessageIndex.read(ReadDataStream(fh)).records]
        fh.seek(ci.chunk_start_offset + record_head)
        stream, size = get_chunk_data_stream(Chunk.read(ReadDataStream(fh)))
        data = stream.read(size)
        for offset, cid in sorted(at):
            length = int.from_bytes(data[offset + 1:offset + record_head], "little")
            body = ReadDataStream(io.BytesIO(data[offset + record_head:
                                                  offset + record_head + length]))
            out[channels[cid]].append(json.loads(Message.read(body, length).data))


def read_messages(path: Path, topics: set[str]) -> tuple[dict[str, list[dict[str, Any]]],
                                                          str | None]:
    """The decoded JSON messages of ``topics`` in a ``run.mcap``, in file order, and None;
    or what could be read and why the rest could not (a truncated or corrupt file)."""
    out: dict[str, list[dict[str, Any]]] = {t: [] for t in topics}
    try:  # a finished file: its indexes lead to these topics' messages
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.chunk_indexes:
                _indexed_messages(fh, summary, out)
                return out, None
            if summary is not None:  # finished but not chunked: nothing to skip
                for _, channel, message in reader.iter_messages(topics=sorted(topics),
                                                                log_time_order=False):
                    out[channel.topic].append(json.loads(message.data))
                return out, None
    except Exception:  # noqa: BLE001 - fall through to reading record by record
        out = {t: [] for t in topics}
    channels: dict[int, str] = {}
    try:
        with open(path, "rb") as fh:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic in out:
                        out[topic].append(json.loads(record.data))
    except Exception as exc:  # noqa: BLE001 - any damage: keep what was read, say why
        return out, f"{path.name}: {type(exc).__name__}: {' '.join(str(exc).split())}"
    return out, f"{path.name}: unfinished (no summary section); read record by record"
