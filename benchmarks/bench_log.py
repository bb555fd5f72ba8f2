"""Speed of the run log's ``/experience`` path, each step beside mcap's own in the same run.

    python benchmarks/bench_log.py [--repeats 5] [--rows 108000]

Seller-shaped experiences (1-D state and action, the seller's batch run's 108,000 rows) go
through the steps the helper process of ``logger.writer=process`` takes:

- the pipe's load: pickling and unpickling the rows as :class:`ExperienceBlock` columns, beside
  the row tuples sent before;
- formatting every row's JSON message (:func:`block_data`);
- adding the messages to the MCAP file: :func:`mpq_cli.log.bulk.add_messages`, beside one
  ``Writer.add_message`` call per message (mcap's way), both writing the same bytes, which
  the script checks.

Figures are the best of ``--repeats`` runs, in µs an experience.
"""

from __future__ import annotations

import argparse
import io
import pickle

import numpy as np
from mcap.writer import CompressionType, Writer
from timing import best_of, best_of_with_result

from mpq_cli.log.bulk import add_messages
from mpq_cli.log.encoding import BATCH, ExperienceBlock, block_data, experience_block


def blocks(rows: int) -> list[ExperienceBlock]:
    rng = np.random.default_rng(0)
    s = rng.integers(0, 101, (rows, 1)) / 100
    a = rng.integers(0, 101, (rows, 1)) / 100
    r = rng.integers(0, 100, rows) * 100.0
    d = rng.standard_normal(rows)
    out = []
    for k in range(0, rows, BATCH):
        sl = slice(k, k + BATCH)
        block = experience_block(k, 1, 0, s[sl], a[sl], r[sl], s[sl], np.zeros(len(r[sl]), bool),
                                 d[sl], np.ones(len(r[sl]), bool), lambda idx: 10**18 + idx)
        assert block is not None
        out.append(block)
    return out


def write(messages: list[list[tuple[int, bytes]]], bulk: bool) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=128 * 1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="bench")
    schema = w.register_schema(name="e", encoding="jsonschema", data=b"{}")
    ch = w.register_channel(topic="/experience", message_encoding="json", schema_id=schema)
    seq = 0
    for batch in messages:
        if bulk:
            seq = add_messages(w, ch, seq, batch)
        else:
            for t, data in batch:
                w.add_message(ch, t, data, t, seq)
                seq += 1
    w.finish()
    return buf.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rows", type=int, default=108_000)
    args = parser.parse_args()
    bs = blocks(args.rows)
    n = args.rows
    us = 1e6 / n

    def pipe_columns() -> None:
        pickle.loads(pickle.dumps(bs, protocol=pickle.HIGHEST_PROTOCOL))

    rows = [b.rows() for b in bs]

    def pipe_rows() -> None:
        pickle.loads(pickle.dumps(rows, protocol=pickle.HIGHEST_PROTOCOL))

    templates: dict[tuple[int, int, int], str] = {}
    fmt, messages = best_of_with_result(args.repeats,
                                        lambda: [block_data(b, templates) for b in bs])
    t_bulk, bulk = best_of_with_result(args.repeats, lambda: write(messages, True))
    t_each, each = best_of_with_result(args.repeats, lambda: write(messages, False))
    assert bulk == each, "add_messages wrote other bytes than add_message"
    print(f"{n:,} seller experiences, best of {args.repeats} (µs an experience):")
    print(f"  pipe, columns (now)         {best_of(args.repeats, pipe_columns) * us:6.2f}"
          f"   rows (before): {best_of(args.repeats, pipe_rows) * us:6.2f}")
    print(f"  format the JSON messages    {fmt * us:6.2f}")
    print(f"  into the MCAP file, bulk    {t_bulk * us:6.2f}   mcap's add_message: "
          f"{t_each * us:6.2f}  ({t_each / t_bulk:.1f}x; the same {len(bulk):,} bytes)")


if __name__ == "__main__":
    main()
