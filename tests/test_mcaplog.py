"""The MCAP run log: writing, reading back with the official reader, summarising, inspecting."""

from __future__ import annotations

import json
import shutil

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from mpq_cli.approx.base import Update
from mpq_cli.mcaplog import (
    SCHEMAS,
    TOPIC_EVAL,
    TOPIC_EXPERIENCE,
    TOPIC_SNAPSHOT,
    TOPIC_STATS,
    UNFINISHED_NOTE,
    RunLog,
    inspect_main,
    summarise,
)

CONFIG = {"env": "pendulum", "seed": 3, "agent": {"alpha": 0.5, "gamma": 0.9},
          "approx": {"capacity": 400, "name": "moving", "dims": [1, 2]}}
SNAP = {"leaves": [{"low": (0.0, 0.0), "high": (1.0, 1.0)}],
        "prototypes": [{"point": (0.0, 1.0), "value": 2.5}],
        "counts": {"prototypes": 4, "leaves": 1}, "thresholds": {"breaking": 0.0}}


def _write(path, n=10, **kw):
    with RunLog(path, config=CONFIG, **kw) as log:
        for i in range(n):
            log.experience(i, i // 5, np.array([0.1 * i, -1.0]), (1.0,), np.float32(0.5),
                           [0.2, np.float64(0.3)], i == n - 1, *Update(0.25 * i, i % 2 == 0))
            log.stats(i, {"tuples": np.int64(i + 4), "leaves": 1, "splits": 0, "merges": i})
        log.snapshot(n, SNAP)
        log.eval(n, {"balance_steps": np.float64(12.0), "solved_after": None})
    return path


def _read(path):
    """{topic: [(schema, channel, message, decoded json)]} with the official reader."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (schema, channel, message, json.loads(message.data)))
    return out


def test_every_topic_round_trips_through_the_mcap_reader(tmp_path):
    path = _write(tmp_path / "run.mcap")
    got = _read(path)
    assert {t: len(v) for t, v in got.items()} == {
        TOPIC_EXPERIENCE: 10, TOPIC_STATS: 10, TOPIC_SNAPSHOT: 1, TOPIC_EVAL: 1}
    exp = [m[3] for m in got[TOPIC_EXPERIENCE]]
    assert exp[3] == {"index": 3, "episode": 0, "s": [pytest.approx(0.3), -1.0], "a": [1.0],
                      "r": 0.5, "s_next": [0.2, 0.3], "terminal": False, "delta": 0.75,
                      "applied": False}
    assert exp[9]["terminal"] is True and exp[9]["episode"] == 1 and exp[8]["applied"] is True
    assert [m[3]["tuples"] for m in got[TOPIC_STATS]] == list(range(4, 14))
    snap = got[TOPIC_SNAPSHOT][0][3]
    assert snap["index"] == 10 and snap["leaves"] == [{"low": [0.0, 0.0], "high": [1.0, 1.0]}]
    assert snap["prototypes"][0]["value"] == 2.5
    assert got[TOPIC_EVAL][0][3] == {"index": 10, "balance_steps": 12.0, "solved_after": None}
    for topic, rows in got.items():
        schema, channel, _, _ = rows[0]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema" and schema.name == SCHEMAS[topic][0]
        js = json.loads(schema.data)
        jsonschema.Draft7Validator.check_schema(js)
        for *_, decoded in rows:
            jsonschema.validate(decoded, js)
        assert [m[2].sequence for m in rows] == list(range(len(rows)))
    fields = json.loads(got[TOPIC_EXPERIENCE][0][0].data)
    assert set(fields["properties"]) == {"index", "episode", "s", "a", "r", "s_next",
                                         "terminal", "delta", "applied"}
    assert set(fields["required"]) == set(fields["properties"])


def test_experience_schema_rejects_a_malformed_message():
    js = SCHEMAS[TOPIC_EXPERIENCE][1]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"index": 0, "s": "not an array"}, js)


@pytest.mark.parametrize(("every", "expected"), [(1, list(range(10))), (3, [0, 3, 6, 9]),
                                                 (0, [])])
def test_every_thins_experiences_only(tmp_path, every, expected):
    got = _read(_write(tmp_path / "run.mcap", every=every))
    assert [m[3]["index"] for m in got.get(TOPIC_EXPERIENCE, [])] == expected
    assert len(got[TOPIC_STATS]) == 10 and len(got[TOPIC_EVAL]) == 1


@pytest.mark.parametrize(("compression", "record_value"),
                         [("zstd", "zstd"), ("lz4", "lz4"), ("none", "")])
def test_chunk_compression(tmp_path, compression, record_value):
    path = _write(tmp_path / "run.mcap", n=300, compression=compression, chunk_size=4096)
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert len(summary.chunk_indexes) > 1  # small chunks
    assert {c.compression for c in summary.chunk_indexes} == {record_value}
    assert len(_read(path)[TOPIC_EXPERIENCE]) == 300
    assert summarise(path)["compression"] == [compression]


def test_bad_arguments_are_value_errors(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        RunLog(tmp_path / "a.mcap", compression="gzip")
    with pytest.raises(ValueError, match="time_source"):
        RunLog(tmp_path / "b.mcap", time_source="wall")
    with RunLog(tmp_path / "c.mcap") as log, pytest.raises(ValueError, match="index"):
        log.stats(3, {"index": 4})


def test_metadata_holds_the_config(tmp_path):
    path = _write(tmp_path / "run.mcap", time_source="index", every=2)
    with open(path, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert meta["config"] == {"env": "pendulum", "seed": "3", "agent.alpha": "0.5",
                              "agent.gamma": "0.9", "approx.capacity": "400",
                              "approx.name": "moving", "approx.dims": "[1, 2]"}
    assert meta["mpq_log"]["time_source"] == "index" and meta["mpq_log"]["every"] == "2"
    assert all(isinstance(v, str) for m in meta.values() for v in m.values())


def test_log_times(tmp_path):
    got = _read(_write(tmp_path / "i.mcap", time_source="index"))
    assert [m[2].log_time for m in got[TOPIC_EXPERIENCE]] == list(range(10))
    assert got[TOPIC_EVAL][0][2].log_time == 10
    got = _read(_write(tmp_path / "m.mcap"))
    times = [m[2].log_time for rows in got.values() for m in rows]
    exp = [m[2].log_time for m in got[TOPIC_EXPERIENCE]]
    assert exp == sorted(exp) and min(times) > 10**18  # anchored at the wall clock (ns)


def test_non_finite_and_numpy_values_become_json(tmp_path):
    with RunLog(tmp_path, time_source="index") as log:  # a directory: writes run.mcap in it
        log.stats(0, {"a": np.arange(3), "b": float("inf"), "c": {1: np.bool_(True)}})
    got = _read(tmp_path / "run.mcap")
    assert got[TOPIC_STATS][0][3] == {"index": 0, "a": [0, 1, 2], "b": None, "c": {"1": True}}


def test_summarise_a_complete_file(tmp_path):
    s = summarise(_write(tmp_path / "run.mcap", time_source="index", every=2))
    assert s["finished"] is True and s["note"] is None
    assert {t: v["count"] for t, v in s["topics"].items()} == {
        TOPIC_EXPERIENCE: 5, TOPIC_SNAPSHOT: 1, TOPIC_STATS: 10, TOPIC_EVAL: 1}
    assert s["topics"][TOPIC_EXPERIENCE]["schema"] == "mpq.Experience"
    assert s["messages"] == 17 and (s["start_time"], s["end_time"]) == (0, 10)
    assert s["metadata"] == ["mpq_log", "config"] and s["time_source"] == "index"


def test_summarise_a_run_killed_before_close(tmp_path):
    path, copy = tmp_path / "run.mcap", tmp_path / "killed.mcap"
    log = RunLog(path, config=CONFIG, time_source="index", chunk_size=2048,
                 flush_interval_s=None)
    for i in range(200):
        log.experience(i, 0, [i], [0], 1.0, [i + 1], False)
    log.flush()
    for i in range(200, 210):  # still in the open chunk when the run "dies"
        log.experience(i, 0, [i], [0], 1.0, [i + 1], False)
    shutil.copyfile(path, copy)
    log.close()
    with pytest.raises(Exception):  # noqa: B017 - the plain reader needs the summary
        with open(copy, "rb") as fh:
            list(make_reader(fh).iter_messages())
    s = summarise(copy)
    assert s["finished"] is False and s["note"] == UNFINISHED_NOTE
    assert s["topics"][TOPIC_EXPERIENCE]["count"] == 200
    assert (s["start_time"], s["end_time"]) == (0, 199)
    assert s["metadata"] == ["mpq_log", "config"] and s["chunks"] > 1
    assert summarise(path)["topics"][TOPIC_EXPERIENCE]["count"] == 210


def test_summarise_a_truncated_file(tmp_path):
    path = _write(tmp_path / "run.mcap", n=400, chunk_size=4096, time_source="index")
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    s = summarise(cut)
    assert s["finished"] is False and s["note"] == UNFINISHED_NOTE
    assert 0 < s["topics"][TOPIC_EXPERIENCE]["count"] < 400
    assert s["end_time"] < 400


@pytest.mark.parametrize("content", [b"", b"hello, world\n" * 10, b"\x89MCAP0\r\n" + b"\xff" * 40])
def test_non_mcap_file_is_a_value_error_naming_the_path(tmp_path, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(ValueError, match=f"{bad}: not an MCAP file"):
        summarise(bad)


def test_inspect_prints_a_table(tmp_path, capsys):
    path = _write(tmp_path / "run.mcap")
    assert inspect_main([str(path)]) == 0
    out = capsys.readouterr().out
    for topic in (TOPIC_EXPERIENCE, TOPIC_SNAPSHOT, TOPIC_STATS, TOPIC_EVAL, "config"):
        assert topic in out
    assert "finished" in out and "time span" in out
    assert inspect_main([str(tmp_path), "--json"]) == 0  # the run directory works too
    assert json.loads(capsys.readouterr().out)["messages"] == 22


@pytest.mark.parametrize("content", [None, b"not mcap"])
def test_inspect_bad_file_is_a_one_line_error(tmp_path, capsys, content):
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    assert inspect_main([str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and str(path) in captured.err
    assert "Traceback" not in captured.err


@pytest.mark.parametrize("target", ["dir", "file"])
def test_inspect_of_a_run_made_with_logger_off_says_so(compose_run, tmp_path, capsys, target):
    from mpq_cli.runner import run

    d = tmp_path / "run"
    run(compose_run("env=seller", "logger=off", "agent.experiences=300",
                    "logger.progress=off"), d)
    assert (d / "summary.json").is_file() and not (d / "run.mcap").exists()
    assert inspect_main([str(d if target == "dir" else d / "run.mcap")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (f"mpq inspect: {d}: no run.mcap: the run was made with logger=off "
                            f"(its config.yaml has logger.enabled: false); summary.json holds "
                            f"its results\n")
