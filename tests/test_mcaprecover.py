"""``mpq recover``: a cut-off log as a complete MCAP file, the original left as it was."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from mpq_cli.log import (
    TOPIC_EVAL,
    TOPIC_EXPERIENCE,
    TOPIC_STATS,
    NothingToRecover,
    RecoverError,
    RunLog,
    recover,
    recover_main,
    summarise,
)
from mpq_cli.runlock import LOCK, RunLock


def _log(path, n=300, compression="zstd"):
    with RunLog(path, config={"env": "seller", "seed": 1}, time_source="index",
                chunk_size=2048, flush_interval_s=None, compression=compression) as log:
        for i in range(n):
            log.experience(i, 0, [float(i)], [1.0], 2.0, [float(i + 1)], False, 0.5, True)
            if i % 50 == 0:
                log.stats(i, {"tuples": i})
        log.eval(n, {"profit": 1.0})
    return path


def _messages(path):
    """Every message as mcap's standard reader gives it: (topic, log time, sequence, data)."""
    with open(path, "rb") as fh:
        return [(ch.topic, m.log_time, m.sequence, m.data)
                for _, ch, m in make_reader(fh).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_cut_of_a_log_recovers_to_a_complete_file_with_what_was_kept(tmp_path,
                                                                          compression):
    whole = _log(tmp_path / "whole.mcap", n=1500, compression=compression)
    everything = _messages(whole)
    data = whole.read_bytes()
    kept_counts, cut_inside = set(), 0
    for k, cut in enumerate(range(200, len(data) - 100, max(1, len(data) // 30))):
        killed = tmp_path / f"killed{k}.mcap"
        killed.write_bytes(data[:cut])
        with pytest.raises(Exception):  # noqa: B017 - why recovering is needed
            _messages(killed)
        kept = summarise(killed)
        r = recover(killed, tmp_path / f"out{k}.mcap")
        assert killed.read_bytes() == data[:cut]  # never changed
        got = _messages(tmp_path / f"out{k}.mcap")
        assert got == everything[:len(got)]  # the messages before the cut, as they were
        assert len(got) == kept["messages"] == r["messages"]
        assert r["read_bytes"] <= cut == r["size"]
        s = summarise(tmp_path / f"out{k}.mcap")
        assert s["finished"] is True and s["note"] is None
        assert s["metadata"] == kept["metadata"]
        assert s["compression"] == ([] if not got else [compression])
        kept_counts.add(len(got))
        cut_inside += r["read_bytes"] < cut
    assert len(kept_counts) > 10 and cut_inside > 10  # cuts all along, mostly inside records


def test_recover_main_writes_run_recovered_mcap_beside_the_log(tmp_path, capsys):
    _log(tmp_path / "whole.mcap")
    data = (tmp_path / "whole.mcap").read_bytes()
    with open(tmp_path / "whole.mcap", "rb") as fh:  # the /eval closes the last chunk
        last_chunk = make_reader(fh).get_summary().chunk_indexes[-1].chunk_start_offset
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.mcap").write_bytes(data[:last_chunk - 10])
    (run / "summary.json").write_text(json.dumps({"status": "running"}))
    assert recover_main([str(run)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"mpq recover: wrote {run / 'run.recovered.mcap'}: ")
    assert "could not be read" in out and out.count("\n") == 1
    topics = {t for t, *_ in _messages(run / "run.recovered.mcap")}
    assert topics == {TOPIC_EXPERIENCE, TOPIC_STATS}  # the /eval came after the cut
    assert TOPIC_EVAL not in out
    # again: the copy is never overwritten
    assert recover_main([str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists" in err and "Traceback" not in err


def test_a_complete_log_needs_no_recovering(tmp_path, capsys):
    path = _log(tmp_path / "run.mcap")
    with pytest.raises(NothingToRecover):
        recover(path, tmp_path / "copy.mcap")
    assert recover_main([str(tmp_path)]) == 0
    assert "nothing to recover" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]


def test_a_running_run_is_not_recovered(tmp_path, capsys):
    _log(tmp_path / "whole.mcap")
    (tmp_path / "run.mcap").write_bytes((tmp_path / "whole.mcap").read_bytes()[:1000])
    lock = RunLock(tmp_path)
    (tmp_path / "summary.json").write_text(json.dumps({"status": "running"}))
    try:
        assert recover_main([str(tmp_path)]) == 2
    finally:
        lock.release()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "still running" in err and LOCK in err
    assert not (tmp_path / "run.recovered.mcap").exists()


@pytest.mark.parametrize("content", [None, b"", b"not an mcap file at all"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, content):
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    assert recover_main([str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert str(path) in captured.err and "Traceback" not in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if content is None else ["x.mcap"])


def test_out_must_not_exist(tmp_path):
    _log(tmp_path / "whole.mcap")
    (tmp_path / "cut.mcap").write_bytes((tmp_path / "whole.mcap").read_bytes()[:1500])
    (tmp_path / "taken.mcap").write_bytes(b"mine")
    with pytest.raises(RecoverError, match="taken.mcap: exists"):
        recover(tmp_path / "cut.mcap", tmp_path / "taken.mcap")
    assert (tmp_path / "taken.mcap").read_bytes() == b"mine"


def test_an_out_in_a_missing_folder_blames_out(tmp_path, capsys):
    _log(tmp_path / "whole.mcap")
    data = (tmp_path / "whole.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    assert recover_main([str(cut), "--out", str(tmp_path / "missing" / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert err == f"mpq recover: --out: {tmp_path / 'missing'}: no such folder\n"
    assert recover_main([str(tmp_path / "nothing.mcap")]) == 2  # a missing input is its own
    assert capsys.readouterr().err == f"mpq recover: {tmp_path / 'nothing.mcap'}: no such file\n"
