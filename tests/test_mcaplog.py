"""The MCAP run log: writing, reading back with the official reader, summarising, inspecting."""

from __future__ import annotations

import json
import shutil

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from mpq_cli.approx.base import Update
from mpq_cli.log import (
    SCHEMAS,
    TOPIC_EVAL,
    TOPIC_EXPERIENCE,
    TOPIC_PARTITION,
    TOPIC_SNAPSHOT,
    TOPIC_STATS,
    TREE_STATS,
    UNFINISHED_NOTE,
    ProcessRunLog,
    RunLog,
    inspect_main,
    summarise,
)

CONFIG = {"env": "pendulum", "seed": 3, "agent": {"alpha": 0.5, "gamma": 0.9},
          "approx": {"capacity": 400, "name": "moving", "dims": [1, 2]}}
SNAP = {"approx": "moving", "config": {"name": "moving", "capacity": 400}, "tuples": 4,
        "dims": [{"name": n, "low": 0, "high": 1, "resolution": 1, "kind": k}
                 for n, k in (("x", "state"), ("a", "action"))],
        "leaves": [{"low": (0.0, 0.0), "high": (1.0, 1.0)}],
        "prototypes": [{"point": (0.0, 1.0), "value": 2.5}],
        "counts": {"prototypes": 4, "leaves": 1, "nodes": 1, "capacity": 400},
        "thresholds": {"breaking": 0.0, "merging": 0.0, "schedule": "constant"},
        "stats": dict.fromkeys(TREE_STATS, 0)}


def _write(path, n=10, **kw):
    with RunLog(path, config=CONFIG, **kw) as log:
        for i in range(n):
            log.experience(i, i // 5, np.array([0.1 * i, -1.0]), (1.0,), np.float32(0.5),
                           [0.2, np.float64(0.3)], i == n - 1, *Update(0.25 * i, i % 2 == 0))
            log.stats(i, {"tuples": np.int64(i + 4)})
        log.snapshot(n, SNAP)
        log.eval(n, {"profit": np.float64(12.0), "fraction_of_best": None, "best_profit": 0.0})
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
    assert got[TOPIC_EVAL][0][3] == {"index": 10, "profit": 12.0, "fraction_of_best": None,
                                     "best_profit": 0.0}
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


@pytest.mark.parametrize("writer", [RunLog, ProcessRunLog])
def test_a_blocks_rows_share_one_log_time_and_times_never_go_back(tmp_path, writer):
    import time

    n = 40
    rows = (np.zeros((n, 1)), np.zeros((n, 1)), np.arange(n, dtype=float), np.zeros((n, 1)),
            np.zeros(n, bool), np.zeros(n), np.zeros(n, bool))
    before = time.time_ns()
    with writer(tmp_path / "m.mcap") as log:
        for lo in range(0, n, 10):
            log.experiences(lo, 0, *(c[lo:lo + 10] for c in rows))
            time.sleep(0.002)
    after = time.time_ns()
    exp = [m[2].log_time for m in _read(tmp_path / "m.mcap")[TOPIC_EXPERIENCE]]
    # the rows of a block are logged at once, at one clock reading; blocks in order
    assert [len(set(exp[k:k + 10])) for k in range(0, n, 10)] == [1] * 4
    assert exp == sorted(exp) and len(set(exp)) == 4
    assert before - 10**8 <= exp[0] and exp[-1] <= after + 10**8
    with writer(tmp_path / "i.mcap", time_source="index") as log:
        log.experiences(5, 0, *rows)
    assert [m[2].log_time for m in _read(tmp_path / "i.mcap")[TOPIC_EXPERIENCE]] == list(
        range(5, 5 + n))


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


def _experiences(log: RunLog, start: int, stop: int) -> None:
    """Experiences ``start .. stop - 1`` into ``log``, each index its own state."""
    for i in range(start, stop):
        log.experience(i, 0, [i], [0], 1.0, [i + 1], False)


def test_summarise_a_run_killed_before_close(tmp_path):
    path, copy = tmp_path / "run.mcap", tmp_path / "killed.mcap"
    log = RunLog(path, config=CONFIG, time_source="index", chunk_size=2048,
                 flush_interval_s=None)
    _experiences(log, 0, 200)
    log.flush()
    _experiences(log, 200, 210)  # still in the open chunk when the run "dies"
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


def test_summarise_reads_a_live_file_as_far_as_it_was_when_it_began(tmp_path, monkeypatch):
    # a live run's writer may add records faster than a scan reads them: the scan stops at
    # the size the file had, or it could follow the file for ever
    import mpq_cli.log.reader as reader

    path, early = tmp_path / "run.mcap", tmp_path / "early.mcap"
    log = RunLog(path, config=CONFIG, time_source="index", chunk_size=2048,
                 flush_interval_s=None)
    _experiences(log, 0, 200)
    log.flush()
    shutil.copyfile(path, early)
    _experiences(log, 200, 400)
    log.flush()
    rest = path.read_bytes()[early.stat().st_size:]
    log.close()
    grown = []

    class Growing(reader.StreamReader):  # type: ignore[misc,name-defined]
        @property
        def records(self):
            for k, record in enumerate(super().records):
                if k == 1:  # the writer goes on once the scan has begun
                    with open(early, "ab") as f:
                        f.write(rest)
                    grown.append(True)
                yield record

    monkeypatch.setattr(reader, "StreamReader", Growing)
    s = summarise(early)
    assert grown and s["finished"] is False
    assert s["topics"][TOPIC_EXPERIENCE]["count"] == 200  # not the 400 there now
    assert summarise(early)["topics"][TOPIC_EXPERIENCE]["count"] == 400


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


# ----------------------------------------------------------------- schemas of real runs' messages
def _objects(schema, where="schema"):
    """Every (where, subschema) in ``schema`` that describes a JSON object."""
    if isinstance(schema, dict):
        types = schema.get("type")
        if "properties" in schema or types == "object" or (isinstance(types, list)
                                                             and "object" in types):
            yield where, schema
        for key, sub in schema.items():
            yield from _objects(sub, f"{where}.{key}")
    elif isinstance(schema, list):
        for i, sub in enumerate(schema):
            yield from _objects(sub, f"{where}[{i}]")


def test_every_schema_declares_every_field():
    """Foxglove and other tools build their field lists from the schema: every object in
    each one lists its properties, each with a type, and allows no others."""
    for topic, (name, schema) in SCHEMAS.items():
        if name.startswith("foxglove."):  # Foxglove's own, as published (tests/log_foxglove)
            continue
        jsonschema.Draft7Validator.check_schema(schema)
        for where, obj in _objects(schema, topic):
            if ".anyOf[" in where:  # a case of which fields go together: they are declared
                assert set(obj.get("properties", {})) <= set(schema["properties"]), where
                continue
            assert obj.get("additionalProperties") is False, where
            for name, prop in obj["properties"].items():
                assert "type" in prop or "const" in prop, f"{where}.{name}"


def test_the_schemas_list_what_the_components_write():
    from dataclasses import fields

    from mpq_cli import registry as R
    from mpq_cli.approx import _tree as K

    assert TREE_STATS == tuple(name for name, _ in K.STAT_NAMES)
    snapshot = SCHEMAS[TOPIC_SNAPSHOT][1]
    config = snapshot["properties"]["config"]["properties"]
    written = {"name": str}
    for spec in R.APPROXES.values():
        written.update({f.name: f.type for f in fields(spec.config)})
    assert set(config) == set(written)
    json_type = {"int": "integer", "float": ["number", "null"], "str": "string"}
    for name, kind in written.items():
        if kind in json_type:
            assert config[name]["type"] == json_type[kind], name
    assert snapshot["properties"]["approx"]["enum"] == list(R.APPROXES)


def _run_messages(compose_run, tmp_path, env, approx, *more):
    from mpq_cli import registry as R
    from mpq_cli.runner import run

    run(compose_run(f"env={env}", f"approx={approx}", *R.ENVS[env].smoke,
                    *R.APPROXES[approx].smoke, *more, "logger.progress=off"), tmp_path / "r")
    with open(tmp_path / "r" / "run.mcap", "rb") as fh:
        return [(schema, channel.topic, json.loads(message.data)) for schema, channel, message
                in make_reader(fh).iter_messages(log_time_order=False)]


# Every kind of message at least once: each environment's /eval, the tree's /approx/stats
# and each approximator's /approx/snapshot, with two of LSPI's bases (pendulum: rbf,
# gridworld: tabular; the seller's polynomial one takes 5-15 s, so only the slow grid has it)
# and the batch learner's two kinds of tree.
SCHEMA_CASES = [("seller", "moving", ()), ("pendulum", "lspi", ()),
                ("worm", "table", ()), ("worm", "batch", ("approx.leaf=interpolated",)),
                ("gridworld", "batch", ()), ("gridworld", "lspi", ()), ("gym", "tiles", ())]


def _grid():
    """Every env with every approximator (and the interpolated batch tree), behind the slow
    marker where SCHEMA_CASES does not have it: about 40 s in all."""
    from mpq_cli import registry as R

    cases = [(env, approx, ()) for env in R.ENVS for approx in R.APPROXES]
    cases += [(env, "batch", ("approx.leaf=interpolated",)) for env in R.ENVS]
    return [c if c in SCHEMA_CASES else pytest.param(*c, marks=pytest.mark.slow)
            for c in cases]


@pytest.mark.parametrize(("env", "approx", "more"), _grid())
def test_every_message_of_a_real_run_is_what_its_schema_declares(compose_run, tmp_path, env,
                                                                 approx, more):
    """A run on the registry's small budgets: each message validates against the schema
    its channel carries, which allows no undeclared field."""
    got = _run_messages(compose_run, tmp_path, env, approx, *more)
    trees = approx in ("moving", "batch")  # only a tree learner's snapshots have a partition
    assert {topic for _, topic, _ in got} == set(SCHEMAS) - (set() if trees
                                                             else {TOPIC_PARTITION})
    validators = {}
    for schema, topic, message in got:
        if topic not in validators:
            js = json.loads(schema.data)
            assert js == json.loads(json.dumps(SCHEMAS[topic][1]))
            if schema.name.startswith("mpq."):
                assert js["additionalProperties"] is False, topic  # every field declared
            validators[topic] = jsonschema.validators.validator_for(js)(js)
        errors = list(validators[topic].iter_errors(message))
        assert not errors, (topic, message.get("index"), [e.message for e in errors][:3])


@pytest.mark.parametrize(("topic", "message"), [
    (TOPIC_STATS, {"index": 0, "tuples": 4, "splits": 1}),  # an undeclared counter
    (TOPIC_STATS, {"index": 0, "tuples": 4, "prototypes": 4}),  # a tree's, without the rest
    (TOPIC_EVAL, {"index": 3}),  # no environment's results
    (TOPIC_EVAL, {"index": 3, "profit": 1.0, "fraction_of_best": 0.5, "best_profit": 2.0,
                  "bonus": 1}),
    (TOPIC_SNAPSHOT, {"index": 0, "approx": "lspi", "config": {"name": "lspi"},
                      "tuples": 3}),  # lspi without its weights
    (TOPIC_SNAPSHOT, {"index": 0, "approx": "table", "config": {"name": "table", "x": 1},
                      "tuples": 3, "shape": [1], "dims": ["x"], "values": [0.0],
                      "clipped_points": 0}),  # an undeclared setting
])
def test_the_schemas_reject_what_no_component_writes(topic, message):
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(message, SCHEMAS[topic][1])


@pytest.mark.parametrize("log", ["cut", "finished"])
def test_inspect_says_a_run_was_killed_and_what_to_do(tmp_path, capsys, log):
    from mpq_cli.runlock import RunLock

    path = _write(tmp_path / "run.mcap", n=400, chunk_size=4096)
    if log == "cut":  # the run and its log helper killed: no summary section
        data = path.read_bytes()
        path.write_bytes(data[:len(data) // 2])
    # else only the run was killed, and its log helper finished the file
    (tmp_path / "summary.json").write_text(json.dumps({"status": "running"}))
    RunLock(tmp_path).release()  # left behind, free
    assert inspect_main([str(tmp_path)]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    killed = "run: killed (summary.json says running, but no process holds its run.lock); "
    assert last == killed + (f"`mpq recover {tmp_path}` writes its log as a complete MCAP file"
                             if log == "cut" else "its log helper finished the log")
    assert inspect_main([str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["run_status"] == "killed"
