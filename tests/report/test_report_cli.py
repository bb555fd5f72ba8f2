"""``mpq report DIR [--out OUT]`` end to end: the files it writes, the links in REPORT.md, exit
codes and one-line errors, and that nothing in a result file is ever executed."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from pathlib import Path

import mpq_commands
import pytest

from mpq_cli.cli import main
from mpq_cli.report import catalog
from mpq_cli.report.main import EXIT_INCOMPLETE, EXIT_OK, EXIT_USAGE, report
from mpq_cli.report.runs import load_runs

from . import copy_sweep, sweep

LINK = re.compile(r"\]\(([^)#][^)]*)\)")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return sweep(tmp_path_factory)


@pytest.fixture
def no_figures(monkeypatch):
    """The figures are another module's work (and its tests'): skip drawing them here."""
    monkeypatch.setattr(catalog, "make_figures", lambda runs, out, progress=None: ([], []))


def mpq(*args: str) -> subprocess.CompletedProcess[str]:
    """``mpq ARGS``, forked from the fork server (tests/mpq_commands.py)."""
    return mpq_commands.mpq(*args, timeout=300)


def links(md: Path) -> list[str]:
    return [t.replace("%20", " ") for t in LINK.findall(md.read_text())
            if "://" not in t]


@pytest.fixture(scope="module")
def reported(root, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``mpq report DIR`` (the command) on a copy of the sweep, made once for the tests that
    read a whole report with its figures."""
    d = copy_sweep(root, tmp_path_factory.mktemp("reported") / "sweep")
    return d, mpq("report", str(d))


def test_mpq_report_writes_the_report_and_every_link_resolves(reported):
    d, proc = reported
    assert proc.returncode == EXIT_OK, proc.stderr
    md = d / "report" / "REPORT.md"
    assert md.is_file()
    assert "Traceback" not in proc.stderr
    targets = links(md)
    for name in ("table4_1", "table4_2", "pendulum", "worm"):
        for ext in ("md", "tex", "csv"):
            assert f"tables/{name}.{ext}" in targets
    for t in targets:
        assert (md.parent / t).is_file(), t
    text = md.read_text()
    assert "## Runs counted" in text and "| seller | table | 3 | table4_1 (3) |" in text
    assert "### Table 4.1" in text and "| explicit table" in text  # the tables are embedded
    assert "No run under the directory was left out." in text


def test_out_option_and_in_process_dispatch(root, tmp_path, capsys, no_figures):
    out = tmp_path / "elsewhere" / "rep"
    assert main(["report", str(root), "--out", str(out)]) == EXIT_OK
    assert (out / "REPORT.md").is_file() and (out / "tables" / "table4_1.csv").is_file()
    assert "wrote" in capsys.readouterr().out
    assert not (out / "figures").exists()  # no figures drawn: no empty directory left


def test_missing_dir_is_one_line_and_exit_2(tmp_path):
    proc = mpq("report", str(tmp_path / "nope"))
    assert proc.returncode == EXIT_USAGE
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mpq report: error: ")
    assert "no such directory" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "nope").exists()


def test_a_file_for_dir_is_exit_2(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["report", str(f)]) == EXIT_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]


def test_unwritable_out_is_exit_2(root, tmp_path, capsys, no_figures):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the report's directory should go")
    assert main(["report", str(root), "--out", str(blocker / "rep")]) == EXIT_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mpq report: error: ")


def test_an_out_that_cannot_be_made_is_one_line_and_nothing_is_written(root, tmp_path,
                                                                      monkeypatch, capsys,
                                                                      no_figures):
    # a file for OUT, and a read-only folder (what it does for a user who is not root:
    # mkdir is refused): one line naming --out, exit 2, before anything is written
    import tempfile

    (tmp_path / "a_file").write_text("keep me")
    for out in (tmp_path / "a_file", tmp_path / "a_file" / "rep"):
        assert main(["report", str(root), "--out", str(out)]) == EXIT_USAGE
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mpq report: error: --out: cannot make {out}: {tmp_path / 'a_file'} "
                       f"is not a folder"]

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    out = tmp_path / "ro" / "rep"
    assert main(["report", str(root), "--out", str(out)]) == EXIT_USAGE
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f"mpq report: error: --out: cannot make {out}: Permission denied (in {tmp_path})"]
    assert captured.out == "" and sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
    assert (tmp_path / "a_file").read_text() == "keep me"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root may write into a read-only folder")
def test_a_read_only_out_is_one_line(root, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = mpq("report", str(root), "--out", str(ro / "rep"))
    finally:
        ro.chmod(0o755)
    assert proc.returncode == EXIT_USAGE and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"mpq report: error: --out: cannot make {ro / 'rep'}")
    assert list(ro.iterdir()) == []


def test_a_dir_without_runs_writes_nothing_and_exits_1(tmp_path, capsys):
    d = tmp_path / "empty"
    (d / "notes").mkdir(parents=True)
    (d / "notes" / "todo.txt").write_text("no run here")
    for args in ([str(d)], [str(d), "--out", str(tmp_path / "a_file" / "rep")]):
        assert main(["report", *args]) == EXIT_INCOMPLETE  # OUT does not matter then
        captured = capsys.readouterr()
        assert captured.out == ""
        assert captured.err.strip().splitlines() == [
            f"mpq report: no runs under {d} (no summary.json, run.mcap or config.yaml in it "
            f"or below); nothing written"]
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
        "empty", "empty/notes", "empty/notes/todo.txt"]


def test_a_dir_whose_runs_are_all_left_out_still_writes_report_md_and_exits_1(
        tmp_path, capsys, no_figures):
    d = tmp_path / "broken"
    (d / "run0").mkdir(parents=True)
    (d / "run0" / "summary.json").write_text("{not json")
    assert main(["report", str(d)]) == EXIT_INCOMPLETE
    assert "no usable runs" in capsys.readouterr().err
    text = (d / "report" / "REPORT.md").read_text()
    assert "No usable runs were found" in text and "`run0`" in text
    assert text.count(": no runs") == len(catalog.TABLES) == 10  # one line per table


def test_the_report_is_deterministic_and_drops_stale_tables(root, tmp_path, no_figures):
    d = copy_sweep(root, tmp_path / "sweep")
    first = report(d, tmp_path / "a").read_text()
    assert report(d, tmp_path / "b").read_text() == first.replace(str(tmp_path / "a"),
                                                                  str(tmp_path / "b"))
    for ext in ("md", "tex", "csv"):
        assert (tmp_path / "a" / "tables" / f"table4_1.{ext}").read_bytes() == \
            (tmp_path / "b" / "tables" / f"table4_1.{ext}").read_bytes()
    # the worm runs go away: the next report lists the worm table as "no runs", no stale files
    import shutil

    shutil.rmtree(d / "worm")
    text = report(d, tmp_path / "a").read_text()
    assert "Worm (thesis 4.3) — speed reached, steps, tuples, wall time: no runs" in text
    assert not list((tmp_path / "a" / "tables").glob("worm.*"))


def test_nothing_in_a_result_file_is_executed(root, tmp_path, no_figures):
    d = copy_sweep(root, tmp_path / "sweep")
    marker = tmp_path / "executed"
    evil = d / "evil"
    evil.mkdir()
    src = d / "worm" / "moving" / "seed0"
    (evil / "summary.json").write_text((src / "summary.json").read_text())
    (evil / "config.yaml").write_text(
        f"!!python/object/apply:os.system ['touch {marker}']\n")
    text = report(d).read_text()
    assert not marker.exists()
    section = text[text.index("## Left out of the numbers"):]
    assert "`evil`" in section and "config.yaml is unreadable" in section


def test_figure_failures_are_reported_not_raised(root, tmp_path, monkeypatch, capsys):
    def broken(runs, out, progress=None):
        raise RuntimeError("no backend")

    monkeypatch.setattr(catalog, "make_figures", broken)
    assert main(["report", str(root), "--out", str(tmp_path / "r")]) == EXIT_INCOMPLETE
    assert "figures failed" in capsys.readouterr().err
    text = (tmp_path / "r" / "REPORT.md").read_text()
    assert "The figures could not be made" in text and "RuntimeError: no backend" in text
    assert (tmp_path / "r" / "tables" / "table4_1.md").is_file()


class TtyLike(io.StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_the_progress_bar_is_drawn_on_a_terminal_only_and_changes_no_file(reported, tmp_path,
                                                                          monkeypatch, capsys):
    # off a terminal (the command's stderr is a file): nothing on stderr, one closing line
    d, proc = reported
    off = d / "report"
    assert proc.returncode == EXIT_OK and proc.stderr == "" and len(
        proc.stdout.splitlines()) == 1, proc.stdout + proc.stderr
    tty = TtyLike()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(["report", str(d), "--out", str(tmp_path / "tty")]) == EXIT_OK
    bar = tty.getvalue()
    runs, problems = load_runs(d)
    total = 1 + len(catalog.TABLES) + catalog.figure_steps(runs)
    assert bar.startswith("\rmpq report:") and f"| {total}/{total} [" in bar, bar[-300:]
    for step in (f"{len(runs) + len(problems)} runs read", "table4_1", "q_function_seller",
                 "trajectories_worm", "done"):
        assert step in bar, step
    assert capsys.readouterr().out == proc.stdout.replace(str(off), str(tmp_path / "tty"))
    # the same files, byte for byte (REPORT.md up to its own directory; the SVGs up to the
    # random element ids matplotlib gives every drawing)
    files = sorted(p.relative_to(off) for p in off.rglob("*"))
    assert files == sorted(p.relative_to(tmp_path / "tty") for p in (tmp_path / "tty").rglob("*"))
    ids = re.compile(rb"\b(image|[a-z])[0-9a-f]{10}\b")
    for rel in files:
        a, b = off / rel, tmp_path / "tty" / rel
        if a.is_dir():
            continue
        if rel.name == "REPORT.md":
            assert a.read_text().replace(str(off), "") == \
                b.read_text().replace(str(tmp_path / "tty"), "")
        elif rel.suffix == ".svg":
            assert ids.sub(rb"\1", a.read_bytes()) == ids.sub(rb"\1", b.read_bytes()), rel
        else:
            assert a.read_bytes() == b.read_bytes(), rel
    assert any(rel.suffix == ".png" for rel in files) and any(
        rel.suffix == ".csv" for rel in files)


def test_the_progress_modes(tmp_path, monkeypatch, no_figures):
    from mpq_cli.report.main import build_report
    from mpq_cli.report.progress import Progress

    monkeypatch.setattr(sys, "stderr", TtyLike())
    assert Progress("auto")._bar is not None and Progress("off")._bar is None
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert Progress("auto")._bar is None and Progress("on")._bar is not None
    with pytest.raises(ValueError, match="progress: 'sometimes' is not one of auto, on, off"):
        build_report(tmp_path, progress="sometimes")
    assert list(tmp_path.iterdir()) == []


def test_help_lists_report(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "report" in capsys.readouterr().out
