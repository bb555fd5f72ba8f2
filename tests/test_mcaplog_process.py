"""The helper-process MCAP writer gives the same file contents as the in-process RunLog."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from mpq_cli.log import LogWriterError, ProcessRunLog, RunLog


def feed(log, n: int = 1500) -> None:
    rng = np.random.default_rng(0)
    for i in range(n):
        s, s2 = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        r = float("nan") if i == 7 else float(rng.normal())
        log.experience(i, i // 100, s, [i % 3], r, s2, i % 100 == 99, 0.5 * r, i % 2 == 0)
        if i % 500 == 499:
            log.stats(i, {"tuples": i, "leaves": np.int64(3)})
            log.snapshot(i, {"prototypes": [{"point": (1.0, 2.0), "value": 0.5}]})
            log.eval(i + 1, {"balance_steps": 12.5, "steps": [1, 2]})
    log.metadata("extra", {"a": {"b": 1}})


def contents(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        msgs = [(ch.topic, m.log_time, json.loads(m.data)) for _, ch, m in
                reader.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return msgs, meta


@pytest.mark.parametrize("every", [1, 3])
def test_same_messages_as_the_inline_writer(tmp_path, every):
    kw = dict(every=every, time_source="index", flush_interval_s=1.0,
              config={"seed": 3, "agent": {"alpha": 0.5}})
    with RunLog(tmp_path / "inline.mcap", **kw) as a:
        feed(a)
    with ProcessRunLog(tmp_path / "process.mcap", **kw) as b:
        feed(b)
    ma, meta_a = contents(tmp_path / "inline.mcap")
    mb, meta_b = contents(tmp_path / "process.mcap")
    assert mb == ma
    assert len([m for m in mb if m[0] == "/experience"]) == len(range(0, 1500, every))
    if every == 1:
        nan_row = next(m[2] for m in mb if m[0] == "/experience" and m[2]["index"] == 7)
        assert nan_row["r"] is None and nan_row["delta"] is None
    assert meta_b["config"] == meta_a["config"] and meta_b["extra"] == meta_a["extra"]


def test_monotonic_log_times_come_from_the_run(tmp_path):
    import time

    before = time.time_ns()
    with ProcessRunLog(tmp_path / "t.mcap") as log:
        for i in range(10):
            log.experience(i, 0, [0.0], [1.0], 0.0, [0.0], False)
    after = time.time_ns()
    msgs, _ = contents(tmp_path / "t.mcap")
    times = [t for topic, t, _ in msgs if topic == "/experience"]
    assert times == sorted(times) and before - 1e8 <= times[0] <= times[-1] <= after + 1e8


def test_errors(tmp_path):
    with pytest.raises(LogWriterError, match="No such file"):
        ProcessRunLog(tmp_path / "missing" / "run.mcap")
    log = ProcessRunLog(tmp_path / "c.mcap")
    log.close()
    log.close()  # idempotent
    assert log.closed
    with pytest.raises(ValueError, match="closed"):
        log.experience(0, 0, [0.0], [0.0], 0.0, [0.0], False)
    with pytest.raises(ValueError, match="every"):
        ProcessRunLog(tmp_path / "d.mcap", every=-1)


def _rows(n: int = 1500):
    rng = np.random.default_rng(0)
    s, s2 = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2))
    r = rng.normal(size=n)
    r[7] = float("nan")
    a = (np.arange(n) % 3).reshape(n, 1).astype(float)
    return s, a, r, s2, np.arange(n) % 100 == 99, 0.5 * r, np.arange(n) % 2 == 0


def _one_by_one(log, n: int = 1500) -> None:
    s, a, r, s2, t, d, ap = _rows(n)
    for i in range(n):
        log.experience(i, i // 100, s[i], a[i], float(r[i]), s2[i], bool(t[i]), float(d[i]),
                       bool(ap[i]))
        if i % 500 == 499:
            log.stats(i, {"tuples": i})


def _in_blocks(log, n: int = 1500) -> None:
    s, a, r, s2, t, d, ap = _rows(n)
    # blocks end at every episode (100) and counters (500) boundary, and at odd places
    cuts = sorted({0, n, *range(100, n, 100), *range(500, n, 500), 1, 2, 37, 38, 251, 1499})
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        log.experiences(lo, lo // 100, s[lo:hi], a[lo:hi], r[lo:hi], s2[lo:hi], t[lo:hi],
                        d[lo:hi], ap[lo:hi])
        if hi % 500 == 0:
            log.stats(hi - 1, {"tuples": hi - 1})


@pytest.mark.parametrize("every", [1, 3, 7])
@pytest.mark.parametrize("writer", [RunLog, ProcessRunLog])
def test_a_block_of_experiences_logs_as_one_at_a_time(tmp_path, writer, every):
    kw = dict(every=every, time_source="index", flush_interval_s=1.0)
    with writer(tmp_path / "one.mcap", **kw) as log:
        _one_by_one(log)
    with writer(tmp_path / "blocks.mcap", **kw) as log:
        _in_blocks(log)
    one, _ = contents(tmp_path / "one.mcap")
    blocks, _ = contents(tmp_path / "blocks.mcap")
    assert blocks == one
    assert len([m for m in one if m[0] == "/experience"]) == len(range(0, 1500, every))


def test_counters_go_with_the_experiences_not_in_a_send_of_their_own(tmp_path, monkeypatch):
    sends = []
    real = ProcessRunLog._send

    def counted(self, item):
        sends.append(item[0])
        real(self, item)

    monkeypatch.setattr(ProcessRunLog, "_send", counted)
    s, a, r, s2, t, d, ap = _rows(1000)

    def feed_blocks(log) -> None:
        for lo in range(0, 1000, 100):  # as the runner logs: a block, then its counters
            hi = lo + 100
            log.experiences(lo, 0, s[lo:hi], a[lo:hi], r[lo:hi], s2[lo:hi], t[lo:hi],
                            d[lo:hi], ap[lo:hi])
            log.stats(hi - 1, {"tuples": hi - 1, "leaves": np.int64(3)})

    kw = dict(time_source="index", flush_interval_s=1.0)
    with ProcessRunLog(tmp_path / "process.mcap", **kw) as log:
        feed_blocks(log)
    with RunLog(tmp_path / "inline.mcap", **kw) as log:
        feed_blocks(log)
    # the counters rode along with the rows: no send of their own (one a block, before)
    assert "msg" not in sends and sends.count("blocks") <= 4, sends
    assert contents(tmp_path / "process.mcap")[0] == contents(tmp_path / "inline.mcap")[0]
