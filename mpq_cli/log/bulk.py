"""Many messages of one channel into an ``mcap`` :class:`~mcap.writer.Writer` at once, the
file byte for byte what one ``add_message`` call per message writes.

``Writer.add_message`` builds a ``Message`` record, updates the statistics and the chunk's
message index, and checks the chunk's size, through a dozen small Python calls: about 3.7 µs
a message, more than formatting the message takes (``benchmarks/bench_log.py``).
:func:`add_messages` does the same per message with one ``struct.pack`` and list appends,
and hands the chunk its records in one write, closing the chunk exactly where
``add_message`` would (after the message that takes it past ``chunk_size``). It reaches
into the writer's private state (``mcap`` 1.6's ``Writer`` and ``ChunkBuilder``); when that
is not there (another ``mcap``), it falls back to ``add_message``, which
``tests/test_mcaplog_bulk.py`` notices, and holds the files equal either way.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

__all__ = ["add_messages", "fast_path"]

_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log and publish time
_MESSAGE = int(Opcode.MESSAGE)
_FIELDS = 2 + 4 + 8 + 8  # the Message record's fields before its data


@dataclass
class _PackedIndex(MessageIndex):
    """A chunk's message index that writes its entries in one call (mcap writes two
    ``struct.pack`` calls an entry): the same bytes."""

    def write(self, stream: RecordBuilder) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.records) * 16)
        stream.write(np.asarray(self.records, dtype="<u8").tobytes())
        stream.finish_record()


def fast_path(writer: Writer) -> bool:
    """Whether ``writer`` has the private state :func:`add_messages` writes directly."""
    cb = getattr(writer, "_Writer__chunk_builder", None)
    return (cb is not None and hasattr(writer, "_Writer__statistics")
            and hasattr(writer, "_Writer__chunk_size")
            and hasattr(writer, "_Writer__finalize_chunk")
            and hasattr(getattr(cb, "record_writer", None), "_buffer"))


def add_messages(writer: Writer, channel_id: int, sequence: int,
                 messages: Sequence[tuple[int, bytes]]) -> int:
    """Add ``messages`` (``(log time, data)``, the publish time the same) on ``channel_id``
    with sequence numbers from ``sequence``; the next sequence number."""
    if not messages:
        return sequence
    if not fast_path(writer):
        for t, data in messages:
            writer.add_message(channel_id, t, data, t, sequence)
            sequence += 1
        return sequence
    stats = writer._Writer__statistics  # type: ignore[attr-defined]
    limit = writer._Writer__chunk_size  # type: ignore[attr-defined]
    pack = _HEAD.pack
    i, n = 0, len(messages)
    while i < n:
        cb = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        index = cb.message_indices.get(channel_id)
        if not index:  # as ChunkBuilder.add_message: a new index for the chunk's first
            index = cb.message_indices[channel_id] = _PackedIndex(channel_id=channel_id,
                                                                  records=[])
        offsets = index.records
        count = cb.count
        parts = []
        first_t = messages[i][0]
        lo = hi = first_t
        while i < n:
            t, data = messages[i]
            offsets.append((t, count))
            parts.append(pack(_MESSAGE, _FIELDS + len(data), channel_id, sequence, t, t))
            parts.append(data)
            count += 9 + _FIELDS + len(data)
            lo = t if t < lo else lo
            hi = t if t > hi else hi
            sequence += 1
            i += 1
            if count > limit:  # add_message would close the chunk after this one
                break
        added = len(parts) // 2
        if cb.num_messages == 0:
            cb.message_start_time = lo
        else:
            cb.message_start_time = min(cb.message_start_time, lo)
        cb.message_end_time = max(cb.message_end_time, hi)
        cb.num_messages += added
        cb.record_writer._buffer.write(b"".join(parts))
        if stats.message_count == 0:
            stats.message_start_time = lo
        else:
            stats.message_start_time = min(stats.message_start_time, lo)
        stats.message_end_time = max(stats.message_end_time, hi)
        stats.channel_message_counts[channel_id] += added
        stats.message_count += added
        if count > limit:
            writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
    return sequence
