"""The capacity study's tables and figure, on a small real sweep labelled like
``experiments/capacity*.yaml``; its runs stay out of the thesis's tables and figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mpq_cli.report.capacity import capacity_pendulum_table, capacity_seller_table
from mpq_cli.report.main import build_report
from mpq_cli.report.pendulum import pendulum_table
from mpq_cli.report.runs import load_runs
from mpq_cli.report.seller import table_4_1, table_4_2

from . import run_all

SELLER = ["env=seller", "agent.experiences=300", "logger=off"]
PENDULUM = ["env=pendulum", "env.preset=small", "protocol.eval_episodes=2",
            "protocol.eval_cap=10", "agent.experiences=216", "approx=moving", "logger=off"]
SAMPLINGS = ("uniform", "price_sweep")
CAPACITIES = (20, 60)

RUNS = [
    *[(f"cap/{smp}_{n}_s{s}", [*SELLER, "approx=moving", f"protocol.sampling={smp}",
                               f"approx.capacity={n}", f"seed={s}"], "capacity")
      for smp in SAMPLINGS for n in CAPACITIES for s in range(2)],
    *[(f"cap_table/{smp}_s{s}", [*SELLER, "approx=table", f"protocol.sampling={smp}",
                                 f"seed={s}"], "capacity_table")
      for smp in SAMPLINGS for s in range(2)],
    *[(f"cap_pend/{n}_s{s}", [*PENDULUM, f"approx.capacity={n}", f"seed={s}"],
       "capacity_pendulum") for n in (10, 100) for s in range(2)],
]


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("capacity")
    run_all(root, RUNS, "capacity_tests")
    return root


def summaries(root: Path, pattern: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(root.glob(f"{pattern}/summary.json"))]


def test_seller_table_has_one_row_per_sampling_and_capacity_with_the_tables_level(study):
    runs, problems = load_runs(study)
    assert not problems
    t = capacity_seller_table(runs)
    assert t is not None
    d = t.data
    assert len(d) == len(SAMPLINGS) * (len(CAPACITIES) + 1)
    for smp in SAMPLINGS:
        table = [s["eval"]["fraction_of_best"] for s in summaries(study, f"cap_table/{smp}_s*")]
        row = d[(d.sampling == smp) & (d.approx == "table")].iloc[0]
        assert row.fraction_mean == pytest.approx(np.mean(table))
        for n in CAPACITIES:
            got = summaries(study, f"cap/{smp}_{n}_s*")
            fr = [s["eval"]["fraction_of_best"] for s in got]
            row = d[(d.sampling == smp) & (d.capacity == n)].iloc[0]
            assert row.n_runs == 2
            assert row.fraction_mean == pytest.approx(np.mean(fr))
            assert row.fraction_min == pytest.approx(min(fr))
            assert row.vs_table_mean == pytest.approx(np.mean(fr) / np.mean(table))
            assert row.held_mean == pytest.approx(np.mean([s["tuples_max"] - 1 for s in got]))
            assert row.held_mean <= n


def test_pendulum_table_counts_balanced_seeds_per_capacity(study):
    runs, _ = load_runs(study)
    t = capacity_pendulum_table(runs)
    assert t is not None
    d = t.data
    assert sorted(d.capacity) == [10, 100]
    for n in (10, 100):
        got = summaries(study, f"cap_pend/{n}_s*")
        row = d[d.capacity == n].iloc[0]
        assert row.n_runs == 2
        assert row.balanced == sum(s["eval"]["solved_after"] is not None for s in got)


def test_capacity_tables_write_markdown_latex_and_csv(study, tmp_path):
    import pandas as pd

    from mpq_cli.report.kit import write_table

    runs, _ = load_runs(study)
    for t in (capacity_seller_table(runs), capacity_pendulum_table(runs)):
        assert t is not None
        paths = write_table(t, tmp_path)
        back = pd.read_csv(paths["csv"])
        assert list(back.columns) == list(t.data.columns) and len(back) == len(t.data)
        tex = paths["tex"].read_text()
        assert "\\begin{tabular}" in tex and "—" not in tex
        assert t.title in paths["md"].read_text()


def test_capacity_runs_stay_out_of_the_thesis_tables(study):
    runs, _ = load_runs(study)
    assert table_4_1(runs) is None  # every seller run here is labelled capacity*
    assert table_4_2(runs) is None
    assert pendulum_table(runs) is None


def test_report_writes_the_capacity_tables_and_figure(study, tmp_path):
    result = build_report(study, tmp_path / "report")
    names = {t.name for t in result.tables}
    assert {"capacity_seller", "capacity_pendulum"} <= names
    figs = {f.name: f for f in result.figures}
    assert "capacity_seller" in figs
    png = figs["capacity_seller"].files[0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the thesis's figures do not group the capacity runs
    assert not any(name.startswith("learning_curves_seller") for name in figs)
    text = result.path.read_text()
    assert "capacity_seller" in text


def test_the_progress_bar_is_told_of_every_figure_and_each_point_of_the_oracle(study,
                                                                               tmp_path):
    from mpq_cli.report import catalog
    from mpq_cli.report.capacity import ORACLE_THRESHOLDS, capacity_steps

    class Steps:
        def __init__(self) -> None:
            self.names: list[str] = []

        def step(self, what: str) -> None:
            self.names.append(what)

    runs, _ = load_runs(study)
    steps = Steps()
    catalog.make_figures(runs, tmp_path, steps)  # type: ignore[arg-type]
    assert len(steps.names) == catalog.figure_steps(runs)  # the bar's total is right
    assert capacity_steps(runs) == 1 + len(ORACLE_THRESHOLDS)
    assert steps.names[-1 - len(ORACLE_THRESHOLDS):] == ["capacity_seller"] + [
        f"capacity_seller: the oracle at m_th = {t:,.0f}" for t in ORACLE_THRESHOLDS]


def test_the_oracle_made_beside_the_tables_is_the_oracle(monkeypatch, tmp_path):
    # the report starts the capacity oracle in a forked process before its tables; the curve
    # the figure then takes from it is the one computed here
    import sys

    from mpq_cli.report import capacity
    from mpq_cli.report.cache import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))  # no curve kept yet

    if not sys.platform.startswith("linux"):
        pytest.skip("the oracle is made beside the tables where fork is the default")

    class Moving:
        @staticmethod
        def setting(key, default):
            return 0.7

    monkeypatch.setattr(capacity, "ORACLE_THRESHOLDS", (3000.0,))
    monkeypatch.setattr(capacity, "_figure_runs", lambda runs: ([], [Moving()]))
    monkeypatch.setattr(capacity, "_CURVES", {})
    monkeypatch.setattr(capacity, "_BESIDE", {})
    capacity.oracle_beside([])
    future = capacity._BESIDE[(0.7, (3000.0,))]
    curve = capacity.seller_oracle_curve(0.7, (3000.0,))
    assert future.done() and not capacity._BESIDE
    assert curve == future.result() == (capacity._oracle_point(0.7, 3000.0),)
    capacity.oracle_beside([])  # made already: nothing starts again
    assert not capacity._BESIDE


def test_a_curve_one_report_made_is_read_by_the_next_of_the_same_code(monkeypatch, tmp_path):
    # the oracle depends on the code alone: a later report (another process) reads it from
    # the cache instead of computing it again, and other code computes it afresh
    from mpq_cli import resume
    from mpq_cli.report import capacity
    from mpq_cli.report.cache import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    points = []
    point = capacity._oracle_point

    def counted(gamma, m_th):
        points.append(m_th)
        return point(gamma, m_th)

    monkeypatch.setattr(capacity, "_oracle_point", counted)
    monkeypatch.setattr(capacity, "_BESIDE", {})
    thresholds = (3000.0,)
    for _ in range(2):  # the second as a new process would: nothing kept in memory
        monkeypatch.setattr(capacity, "_CURVES", {})
        curve = capacity.seller_oracle_curve(0.7, thresholds)
        assert curve == (point(0.7, 3000.0),) and isinstance(curve[0][1], int)
    assert points == [3000.0]

    class Moving:
        @staticmethod
        def setting(key, default):
            return 0.7

    monkeypatch.setattr(capacity, "ORACLE_THRESHOLDS", thresholds)
    monkeypatch.setattr(capacity, "_figure_runs", lambda runs: ([], [Moving()]))
    monkeypatch.setattr(capacity, "_CURVES", {})
    capacity.oracle_beside([])  # kept: no process starts
    assert not capacity._BESIDE and capacity._CURVES[(0.7, thresholds)] == curve

    fingerprint = resume.fingerprint
    monkeypatch.setattr(resume, "fingerprint", lambda conf: fingerprint(conf) + ".changed")
    monkeypatch.setattr(capacity, "_CURVES", {})
    assert capacity.seller_oracle_curve(0.7, thresholds) == curve
    assert points == [3000.0, 3000.0]


def test_a_finished_capacity_sweep_starts_the_oracle_for_the_report_to_take(
        study, monkeypatch, tmp_path):
    # mpq reproduce starts the oracle from a finished sweep's runs while a lane is free;
    # the report made later in the same process takes that curve instead of another
    import sys

    from mpq_cli.report import capacity
    from mpq_cli.report.cache import CACHE_ENV
    from mpq_cli.reproduce import _start_beside

    if not sys.platform.startswith("linux"):
        pytest.skip("the oracle is made beside the tables where fork is the default")
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))  # no curve kept yet
    monkeypatch.setattr(capacity, "ORACLE_THRESHOLDS", (3000.0,))
    monkeypatch.setattr(capacity, "_CURVES", {})
    monkeypatch.setattr(capacity, "_BESIDE", {})
    _start_beside(study)
    assert list(capacity._BESIDE) == [(0.7, (3000.0,))]
    future = capacity._BESIDE[(0.7, (3000.0,))]
    runs, _ = load_runs(study)
    capacity.oracle_beside(runs)  # the report's own start: the one coming is kept
    assert capacity._BESIDE == {(0.7, (3000.0,)): future}
    assert capacity.seller_oracle_curve(0.7, (3000.0,)) == future.result()
