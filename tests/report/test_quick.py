"""A report of quick runs says so (``reproduce.json`` from ``mpq reproduce --quick``), and a
note that would list more than three run directories points to a CSV of them instead."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from mpq_cli.report import catalog
from mpq_cli.report.kit import MAX_LISTED_RUNS, name_runs
from mpq_cli.report.main import build_report
from mpq_cli.report.quick import BANNER, MARKER, is_quick, write_marker
from mpq_cli.report.runs import Run

from . import copy_sweep, sweep


@pytest.fixture
def no_figures(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(catalog, "make_figures", lambda runs, out, progress=None: ([], []))


@pytest.mark.parametrize("quick", [True, False])
def test_a_quick_report_says_so_in_its_title_and_atop_every_table(
        tmp_path_factory: pytest.TempPathFactory, tmp_path: Path, no_figures: None,
        quick: bool) -> None:
    root = copy_sweep(sweep(tmp_path_factory), tmp_path / "runs")
    write_marker(root, quick, ["table4_1"])
    result = build_report(root, tmp_path / "report", progress="off")
    text = result.path.read_text()
    assert text.startswith("# mpq report: quick runs\n") is quick
    assert result.tables
    for t in result.tables:
        md = (tmp_path / "report" / "tables" / f"{t.name}.md").read_text()
        assert (md.splitlines()[2] == BANNER) is quick  # under the heading, above the table
        tex = (tmp_path / "report" / "tables" / f"{t.name}.tex").read_text()
        assert ("quick runs" in tex) is quick
        section = text.split(f"### {t.title}\n", 1)[1]
        assert section.lstrip().startswith(BANNER) is quick


def test_the_marker_is_found_above_and_below_the_report_root(tmp_path: Path) -> None:
    (tmp_path / "sweep" / "run").mkdir(parents=True)
    assert not is_quick(tmp_path)
    write_marker(tmp_path, True, [])
    assert is_quick(tmp_path / "sweep") and is_quick(tmp_path)
    (tmp_path / MARKER).write_text(json.dumps({"quick": False}))
    write_marker(tmp_path / "sweep", True, [])
    assert is_quick(tmp_path)  # some of the runs under it are quick
    (tmp_path / "sweep" / MARKER).write_text("{not json")
    assert not is_quick(tmp_path)  # an unreadable marker says nothing


def test_more_than_three_runs_go_to_a_csv_beside_the_table(tmp_path: Path) -> None:
    runs = [Run(tmp_path / f"run{k}", {"seed": k}, {}) for k in range(MAX_LISTED_RUNS + 1)]
    listed: dict[str, list[str]] = {}
    few = name_runs(runs[:MAX_LISTED_RUNS], tmp_path, "table4_2", "reference_runs", listed)
    assert few == "`run0`, `run1`, `run2`" and not listed
    many = name_runs(runs, tmp_path, "table4_2", "reference_runs", listed)
    assert "table4_2_reference_runs.csv" in many and "run0" not in many
    assert listed == {"reference_runs": ["run0", "run1", "run2", "run3"]}


def test_the_table_4_2_note_points_to_its_csv(tmp_path_factory: pytest.TempPathFactory,
                                              tmp_path: Path, no_figures: None) -> None:
    root = copy_sweep(sweep(tmp_path_factory), tmp_path / "runs")
    tables = root / "seller" / "table4_1" / "table"
    extra = tables / "seed3"  # a fourth explicit-table run: more than a note lists
    shutil.copytree(tables / "seed0", extra)
    summary = json.loads((extra / "summary.json").read_text())
    (extra / "summary.json").write_text(json.dumps({**summary, "seed": 3}))
    result = build_report(root, tmp_path / "report", progress="off")
    t = next(t for t in result.tables if t.name == "table4_2")
    note = next(n for n in t.notes if n.startswith("% worse"))
    assert "seeds 0, 1, 2, 3" in note and "table4_2_reference_runs.csv" in note
    assert "seller/table4_1" not in note
    listed = pd.read_csv(result.table_files["table4_2"]["reference_runs"])["run"].tolist()
    assert sorted(listed) == [f"seller/table4_1/table/seed{k}" for k in range(4)]
    assert "table4_2_reference_runs.csv" in result.path.read_text()  # linked from REPORT.md
