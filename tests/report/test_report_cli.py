"""``mpq report DIR [--out OUT]`` end to end: the files it writes, the links in REPORT.md, exit
codes and one-line errors, and that nothing in a result file is ever executed."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from mpq_cli.cli import main
from mpq_cli.report import figures
from mpq_cli.report.main import EXIT_INCOMPLETE, EXIT_OK, EXIT_USAGE, report
from mpq_cli.report.tables import TABLES

from . import copy_sweep, sweep

LINK = re.compile(r"\]\(([^)#][^)]*)\)")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return sweep(tmp_path_factory)


@pytest.fixture
def no_figures(monkeypatch):
    """The figures are another module's work (and its tests'): skip drawing them here."""
    monkeypatch.setattr(figures, "make_figures", lambda runs, out: ([], []))


def mpq(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mpq_cli.cli", *args], capture_output=True,
                          text=True, timeout=300)


def links(md: Path) -> list[str]:
    return [t.replace("%20", " ") for t in LINK.findall(md.read_text())
            if "://" not in t]


def test_mpq_report_writes_the_report_and_every_link_resolves(root, tmp_path):
    d = copy_sweep(root, tmp_path / "sweep")
    proc = mpq("report", str(d))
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


def test_an_empty_dir_still_writes_report_md_and_exits_1(tmp_path, capsys, no_figures):
    d = tmp_path / "empty"
    d.mkdir()
    assert main(["report", str(d)]) == EXIT_INCOMPLETE
    assert "no usable runs" in capsys.readouterr().err
    text = (d / "report" / "REPORT.md").read_text()
    assert "No usable runs were found" in text
    assert text.count(": no runs") == len(TABLES) == 9  # one line per table of the registry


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
    def broken(runs, out):
        raise RuntimeError("no backend")

    monkeypatch.setattr(figures, "make_figures", broken)
    assert main(["report", str(root), "--out", str(tmp_path / "r")]) == EXIT_INCOMPLETE
    assert "figures failed" in capsys.readouterr().err
    text = (tmp_path / "r" / "REPORT.md").read_text()
    assert "The figures could not be made" in text and "RuntimeError: no backend" in text
    assert (tmp_path / "r" / "tables" / "table4_1.md").is_file()


def test_help_lists_report(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "report" in capsys.readouterr().out
