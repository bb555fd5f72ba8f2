"""The mpq console script."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import mpq_commands
import pytest

from mpq_cli import __version__
from mpq_cli.cli import EXIT_BROKEN_PIPE, main
from mpq_cli.demo import run_demo


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().out


def test_unknown_command_is_one_line_error():
    proc = subprocess.run([sys.executable, "-m", "mpq_cli.cli", "frobnicate"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "invalid choice" in proc.stderr


def test_demo_replays_the_walkthrough():
    lines: list[str] = []
    tree = run_demo(emit=lines.append)
    assert tree.n_leaves == 1 and tree.n_prototypes == 4
    text = "\n".join(lines)
    assert "2 leaves" in text and "6 prototypes" in text
    assert text.rstrip().endswith("1 leaves ([0,2]x[0,1]), 4 prototypes")


def test_inspect_summarises_a_log(tmp_path, capsys):
    from mpq_cli.log import RunLog

    with RunLog(tmp_path, config={"env": "seller"}) as log:
        for i in range(5):
            log.experience(i, 0, [1.0], [2.0], 3.0, [4.0], False, 0.5, True)
        log.eval(5, {"profit": 1.0})
    assert main(["inspect", str(tmp_path / "run.mcap")]) == 0
    out = capsys.readouterr().out
    assert "/experience" in out and "/eval" in out


def test_inspect_of_a_missing_file_is_one_line_and_exit_2(tmp_path):
    proc = mpq_commands.mpq("inspect", str(tmp_path / "nope.mcap"))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("command", [["inspect", "LOG"], ["inspect", "LOG", "--json"],
                                     ["run", "--help"], ["run", "env=seller", "--cfg", "job"]])
def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path, command):
    """``mpq inspect RUN | head -3``: stdout is a pipe whose reader has gone (closed here
    before the command starts, so every write fails): exit 141, nothing on stderr."""
    from mpq_cli.log import RunLog

    with RunLog(tmp_path, config={"env": "seller"}) as log:
        for i in range(5):
            log.experience(i, 0, [1.0], [2.0], 3.0, [4.0], False, 0.5, True)
    argv = [str(tmp_path / "run.mcap") if a == "LOG" else a for a in command]
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "mpq_cli", *argv], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert (proc.returncode, proc.stderr) == (EXIT_BROKEN_PIPE, "")
    assert EXIT_BROKEN_PIPE == 128 + signal.SIGPIPE


def test_recover_writes_a_complete_copy(tmp_path, capsys):
    from mcap.reader import make_reader

    from mpq_cli.log import RunLog

    with RunLog(tmp_path / "whole.mcap", chunk_size=512, flush_interval_s=None) as log:
        for i in range(100):
            log.experience(i, 0, [1.0], [2.0], 3.0, [4.0], False, 0.5, True)
    data = (tmp_path / "whole.mcap").read_bytes()
    with open(tmp_path / "whole.mcap", "rb") as fh:
        last_chunk = make_reader(fh).get_summary().chunk_indexes[-1].chunk_start_offset
    (tmp_path / "cut.mcap").write_bytes(data[:last_chunk - 10])
    assert main(["recover", str(tmp_path / "cut.mcap"), "--out", str(tmp_path / "out.mcap")]) == 0
    assert "wrote" in capsys.readouterr().out
    with open(tmp_path / "out.mcap", "rb") as fh:
        assert 0 < sum(1 for _ in make_reader(fh).iter_messages()) < 100
