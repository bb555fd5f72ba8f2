"""``mpq`` commands for the tests, each run as a fork of the fork server that ``mpq
reproduce`` starts its sweeps from (:func:`mpq_cli.workers.start_command`): the command's own
``main``, with its exit status, standard output and standard error, in a process of its own,
without the 1.5-2.5 s of one core that a new interpreter takes to import and set up.

A test of what only a new interpreter shows (the console script itself, a signal to a
process group, a terminal, what a command imports) starts one with :mod:`subprocess`
instead.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Mapping
from pathlib import Path

from mpq_cli.workers import start_command


def mpq(*args: str, cwd: str | os.PathLike[str] | None = None, timeout: float = 120,
        env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``mpq ARGS`` run to its end (killed after ``timeout`` seconds, which raises
    :class:`subprocess.TimeoutExpired`), as :func:`subprocess.run` with ``capture_output``
    and ``text`` would give it; ``env`` defaults to this process's environment."""
    with tempfile.TemporaryDirectory() as d:
        out, err = Path(d, "stdout"), Path(d, "stderr")
        command = start_command("mpq_cli.cli", list(args),
                                dict(os.environ if env is None else env), str(err), str(out),
                                cwd=None if cwd is None else str(cwd))
        code = command.wait(timeout)
        if code is None:
            command.kill()
            command.wait()
            raise subprocess.TimeoutExpired(["mpq", *args], timeout)
        return subprocess.CompletedProcess(
            ["mpq", *args], code,
            out.read_text() if out.exists() else "", err.read_text() if err.exists() else "")
