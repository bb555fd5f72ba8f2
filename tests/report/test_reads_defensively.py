"""``mpq report`` reads defensively (issue 35): a run without a number for its headline result
is in no table or figure and is listed with why, also when it is the only run; the output
folder holds only what the last report wrote and an interrupted report leaves the previous
one whole; symlinked runs count once and a link loop is listed. Made-up run directories
(``write_run``), figures stood in for by one file per environment."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import pytest

from mpq_cli.cli import main
from mpq_cli.report import catalog
from mpq_cli.report.kit import Figure
from mpq_cli.report.main import EXIT_INCOMPLETE, EXIT_OK, EXIT_USAGE, NoRunsError, build_report

from . import write_run


@pytest.fixture
def drawn(monkeypatch) -> list[list[Path]]:
    """The figures stood in for: ``figures/<env>.png`` for each env of the runs given; the
    run paths each call was given."""
    calls: list[list[Path]] = []

    def draw(runs, out, progress=None):
        calls.append([r.path for r in runs])
        figs = []
        for env in sorted({r.env for r in runs}):
            (out / f"{env}.png").write_bytes(b"png")
            figs.append(Figure(env, env, "", [out / f"{env}.png"]))
        return figs, []

    monkeypatch.setattr(catalog, "make_figures", draw)
    return calls


def seller(root: Path, seed: int, profit: float, fraction: float | None) -> Path:
    return write_run(root, f"moving/seed{seed}", seed=seed,
                     eval={"profit": profit, "fraction_of_best": fraction, "best_profit": 200.0})


def files(d: Path) -> dict[str, bytes]:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file()}


def leftovers(d: Path) -> list[str]:
    """The report's temporary folders beside ``d / "report"``."""
    return sorted(p.name for p in d.iterdir() if p.name.startswith(".report."))


# ------------------------------------------------------------------ 1. no headline result
def test_a_run_without_a_headline_is_in_no_table_or_figure(tmp_path, drawn):
    d = tmp_path / "runs"
    seller(d, 0, 100.0, 0.5)
    seller(d, 1, 140.0, 0.7)
    seller(d, 2, 1e6, math.nan)  # its profit would lift Table 4.1's mean to 333,413
    result = build_report(d)
    t = next(t for t in result.tables if t.name == "table4_1")
    moving = t.data[t.data["method"] == "moving"].iloc[0]
    assert moving["n_runs"] == 2
    assert moving["profit_mean"] == pytest.approx(120.0)
    assert moving["fraction_of_best_mean"] == pytest.approx(0.6)
    bad = d / "moving" / "seed2"
    assert all(bad not in {r.path for r in t.runs} for t in result.tables)
    assert all(t.problems == [] for t in result.tables)  # left out once, by the loader
    assert drawn == [[d / "moving" / "seed0", d / "moving" / "seed1"]]
    text = result.path.read_text()
    assert ": 2 counted, 1 left out of the numbers" in text
    assert "| `moving/seed2` | no headline result: eval.fraction_of_best is NaN |" in text


@pytest.mark.parametrize(("results", "why"), [
    ({"profit": 1.0, "fraction_of_best": math.nan}, "is NaN"),
    ({"profit": 1.0, "fraction_of_best": None}, "is null"),
    ({}, "is missing (eval is empty)"),
])
def test_a_lone_run_without_a_headline_writes_report_md_not_a_traceback(tmp_path, capsys,
                                                                        drawn, results, why):
    # before: KeyError 'uniform_n_runs' from the sensitivity table, tables and no REPORT.md
    d = tmp_path / "runs"
    write_run(d, "seed0", eval=results)
    assert main(["report", str(d)]) == EXIT_INCOMPLETE
    assert "no usable runs" in capsys.readouterr().err
    text = (d / "report" / "REPORT.md").read_text()
    assert f"| `seed0` | no headline result: eval.fraction_of_best {why} |" in text
    assert sorted(p.name for p in (d / "report").iterdir()) == ["REPORT.md", "tables"]


# --------------------------------------------------------------------- 2. the output folder
def two_envs(d: Path) -> None:
    seller(d, 0, 100.0, 0.5)
    write_run(d, "pendulum/seed0", env="pendulum", approx="moving",
              eval={"balance_steps": 10.0})


def test_a_second_report_holds_only_what_it_wrote(tmp_path, drawn):
    d = tmp_path / "runs"
    two_envs(d)
    build_report(d)
    assert sorted(p.name for p in (d / "report" / "figures").iterdir()) == [
        "pendulum.png", "seller.png"]
    assert (d / "report" / "tables" / "pendulum.md").is_file()
    (d / "report" / "figures" / "from_an_older_mpq.png").write_bytes(b"png")
    shutil.rmtree(d / "pendulum")
    result = build_report(d)
    assert sorted(p.name for p in (d / "report" / "figures").iterdir()) == ["seller.png"]
    assert not list((d / "report" / "tables").glob("pendulum.*"))
    assert result.path == d / "report" / "REPORT.md" and result.path.is_file()
    assert all(Path(f).is_file() for fig in result.figures for f in fig.files)
    assert all(f.is_file() for fs in result.table_files.values() for f in fs.values())
    assert leftovers(d) == []


def test_an_interrupted_report_leaves_the_previous_one_whole(tmp_path, drawn, monkeypatch):
    d = tmp_path / "runs"
    two_envs(d)
    build_report(d)
    before = files(d / "report")
    shutil.rmtree(d / "pendulum")  # the next report would drop the pendulum's table

    def interrupted(runs, out, progress=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(catalog, "make_figures", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_report(d)
    assert files(d / "report") == before
    assert leftovers(d) == []


def test_a_report_interrupted_between_its_two_renames_puts_the_old_one_back(tmp_path, drawn,
                                                                           monkeypatch):
    d = tmp_path / "runs"
    two_envs(d)
    build_report(d)
    before = files(d / "report")
    shutil.rmtree(d / "pendulum")
    replace = os.replace

    def interrupted(src, dst):
        if Path(src).name.endswith(".tmp"):  # the new report, after the old one went aside
            raise KeyboardInterrupt
        replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_report(d)
    assert files(d / "report") == before
    assert leftovers(d) == []


def test_an_out_holding_other_files_is_not_replaced(tmp_path, capsys, drawn):
    d = tmp_path / "runs"
    two_envs(d)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["report", str(d), "--out", str(mine)]) == EXIT_USAGE
    assert capsys.readouterr().err.strip().splitlines() == [
        f"mpq report: error: --out: {mine} holds files that are not a report's (notes.txt); "
        f"the report replaces its folder whole, so choose another --out or move them"]
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    assert main(["report", str(d), "--out", str(d)]) == EXIT_USAGE  # DIR itself: its runs
    assert sorted(p.name for p in d.iterdir()) == ["moving", "pendulum"]


def test_the_reports_own_folders_are_not_searched_for_runs(tmp_path, drawn):
    d = tmp_path / "runs"
    seller(d, 0, 100.0, 0.5)
    write_run(d, "report/figures/a_copied_run", seed=7)
    write_run(d, ".report.0badcafe.tmp/a_run", seed=8)  # a report killed outright left it
    result = build_report(d)
    assert [r.seed for r in result.runs] == [0] and result.problems == []
    assert result.complete


# -------------------------------------------------------------------------- 3. symlinks
def test_symlinked_runs_count_once_and_a_loop_is_listed(tmp_path, drawn, capsys):
    d = tmp_path / "runs"
    seller(d, 0, 100.0, 0.5)
    seller(tmp_path / "elsewhere", 1, 140.0, 0.7)
    seller(tmp_path / "elsewhere", 2, 1e6, None)
    (d / "linked").symlink_to(tmp_path / "elsewhere")
    (d / "again").symlink_to("moving")
    (d / "loop").symlink_to(".")
    assert main(["report", str(d)]) == EXIT_OK
    text = (d / "report" / "REPORT.md").read_text()
    assert ": 2 counted, 1 left out of the numbers" in text
    assert "| seller | moving | 2 | (unlabelled) (2) |" in text
    # named by its path under DIR, not where the link leads
    assert "| `linked/moving/seed2` | no headline result: eval.fraction_of_best is null |" \
        in text
    section = text[text.index("Symlinks not followed:"):]
    assert "| `loop` | a symlink loop: it points to ., a folder that holds it; not followed |" \
        in section
    assert drawn == [[d / "linked" / "moving" / "seed1", d / "moving" / "seed0"]]


def test_a_dir_with_nothing_but_a_link_loop_has_no_runs(tmp_path):
    (tmp_path / "loop").symlink_to(".")
    with pytest.raises(NoRunsError):
        build_report(tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["loop"]
