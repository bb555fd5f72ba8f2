"""``mpq_cli.log.bulk.add_messages``: the same file, byte for byte, as one ``add_message``
call per message, on random message runs, chunk sizes and interleavings."""

from __future__ import annotations

import io

from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from mpq_cli.log.bulk import add_messages, fast_path

# a run of messages on the bulk channel, or one message on another channel
_runs = st.lists(st.one_of(
    st.lists(st.tuples(st.integers(0, 2**40), st.binary(max_size=300)), max_size=40),
    st.tuples(st.integers(0, 2**40), st.binary(max_size=300))), max_size=12)


def _write(runs, chunk_size: int, bulk: bool) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=CompressionType.NONE)
    w.start(profile="", library="test")
    schema = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    other = w.register_channel(topic="/other", message_encoding="json", schema_id=schema)
    many = w.register_channel(topic="/many", message_encoding="json", schema_id=schema)
    seq = 0
    for k, run in enumerate(runs):
        if isinstance(run, tuple):
            w.add_message(other, run[0], run[1], run[0], k)
        elif bulk:
            seq = add_messages(w, many, seq, run)
        else:
            for t, data in run:
                w.add_message(many, t, data, t, seq)
                seq += 1
    w.finish()
    return buf.getvalue()


@given(_runs, st.sampled_from([1, 64, 500, 4096, 128 * 1024]))
def test_many_messages_at_once_write_the_same_file(runs, chunk_size):
    assert _write(runs, chunk_size, bulk=True) == _write(runs, chunk_size, bulk=False)


def test_the_fast_path_is_taken_and_the_file_reads_back():
    # without mcap's private state the function still works, through add_message; this
    # says the installed mcap has it, so the speed is real
    w = Writer(io.BytesIO())
    assert fast_path(w)
    runs = [[(t, b'{"i":%d}' % t) for t in range(2000)]]
    data = _write(runs, 1000, bulk=True)
    messages = [(m.log_time, m.data) for _, _, m in make_reader(io.BytesIO(data))
                .iter_messages()]
    assert messages == runs[0]


def test_without_the_private_state_it_falls_back(monkeypatch):
    import mpq_cli.log.bulk as bulk

    monkeypatch.setattr(bulk, "fast_path", lambda writer: False)
    runs = [[(t, b"x" * (t % 50)) for t in range(300)], (5, b"y"), [(1, b"z")]]
    assert _write(runs, 700, bulk=True) == _write(runs, 700, bulk=False)
