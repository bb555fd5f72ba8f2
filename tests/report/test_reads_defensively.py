"""``mpq report`` reads defensively (issue 35): a run without a number for its headline result
is in no table or figure and is listed with why, also when it is the only run; symlinked
runs count once and a link loop is listed. Made-up run directories (``write_run``), figures
stood in for by one file per environment."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from mpq_cli.cli import main
from mpq_cli.report import catalog
from mpq_cli.report.kit import Figure
from mpq_cli.report.main import EXIT_INCOMPLETE, EXIT_OK, NoRunsError, build_report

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
