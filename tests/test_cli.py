"""The mpq console script."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mpq_cli import __version__
from mpq_cli.cli import main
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
