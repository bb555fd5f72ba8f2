"""The report's statistics and tables: numbers checked by hand against the summaries of a
small real sweep, the grouping rules on made-up runs, the three file formats, and runs that
cannot be used."""

from __future__ import annotations

import io
import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mpq_cli.report import catalog
from mpq_cli.report.catalog import build_tables
from mpq_cli.report.kit import write_table
from mpq_cli.report.main import build_report
from mpq_cli.report.pendulum import pendulum_table
from mpq_cli.report.runs import Run, load_runs
from mpq_cli.report.seller import table_4_1, table_4_2
from mpq_cli.report.stats import fmt_ci, fmt_num, mean_ci
from mpq_cli.report.worm import worm_table

from . import copy_sweep, summaries, sweep


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return sweep(tmp_path_factory)


@pytest.fixture(scope="module")
def runs(root) -> list[Run]:
    runs, problems = load_runs(root)
    assert problems == []
    return runs


@pytest.fixture
def no_figures(monkeypatch):
    """The figures are another module's work (and its tests'): skip drawing them here."""
    monkeypatch.setattr(catalog, "make_figures", lambda runs, out, progress=None: ([], []))


def row(table, column: str, value: Any) -> pd.Series:
    """The one raw row of ``table`` (a Table or its data) whose ``column`` is ``value``."""
    data = table if isinstance(table, pd.DataFrame) else table.data
    rows = data[data[column] == value]
    assert len(rows) == 1, (column, value, data[column].tolist())
    return rows.iloc[0]


def shown(table, column: str, value: Any) -> pd.Series:
    idx = table.data.index[table.data[column] == value]
    assert len(idx) == 1
    return table.frame.loc[idx[0]]


def ordered(r: pd.Series, key: str) -> None:
    lo, m, hi = r[f"{key}_low"], r[f"{key}_mean"], r[f"{key}_high"]
    assert lo <= m + 1e-12 and m <= hi + 1e-12, (key, lo, m, hi)


def fake(path: str, summary: dict[str, Any], config: dict[str, Any] | None = None) -> Run:
    base = {"seed": 0, "experiences": 300, "tuples_max": 10, "wall_time_s": 0.5,
            "status": "complete", "experiment": None}
    return Run(Path("/runs") / path, {**base, **summary}, config or {})


# ------------------------------------------------------------------------------ stats
def test_mean_ci_of_no_one_and_equal_values():
    assert all(math.isnan(x) for x in mean_ci([]))
    m, lo, hi = mean_ci([0.75])
    assert m == 0.75 and math.isnan(lo) and math.isnan(hi)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mean_ci([3.0, 3.0, 3.0]) == (3.0, 3.0, 3.0)
        assert mean_ci([0.1] * 5) == (0.1, 0.1, 0.1)
    # None and non-finite values are not samples
    assert mean_ci([None, 2.0, float("nan")])[0] == 2.0


def test_mean_ci_is_deterministic_and_brackets_the_mean():
    values = [0.90, 0.95, 0.97, 0.93]
    a, b = mean_ci(values), mean_ci(values)
    assert a == b
    m, lo, hi = a
    assert m == pytest.approx(np.mean(values))
    assert min(values) <= lo < m < hi <= max(values)
    # a wider confidence gives a wider interval
    _, lo99, hi99 = mean_ci(values, 0.99)
    assert lo99 <= lo and hi99 >= hi
    with pytest.raises(ValueError):
        mean_ci(values, 1.5)


@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=2, max_size=12))
def test_mean_ci_interval_is_ordered_and_within_the_values(values):
    m, lo, hi = mean_ci(values, n_resamples=999)
    tol = 1e-9 * max(1.0, max(abs(v) for v in values))
    assert min(values) - tol <= lo <= m + tol
    assert m - tol <= hi <= max(values) + tol


def test_fmt_ci():
    assert fmt_ci(0.948, 0.931, 0.96, 3) == "0.948 [0.931, 0.960]"
    assert fmt_ci(0.948, math.nan, math.nan, 3) == "0.948"
    assert fmt_ci(math.nan, math.nan, math.nan, 3) == "—"
    assert fmt_ci(10202, 10202, 10202, 0) == "10,202 [10,202, 10,202]"
    assert fmt_num(-0.0001, 3) == "0.000"
    assert fmt_num(None, 1) == "—"


# ------------------------------------------------------------------------------ Table 4.1
def test_table_4_1_numbers_match_the_summaries(root, runs):
    t = table_4_1(runs, root)
    assert t is not None
    profit = {a: [s["eval"]["profit"] for s in summaries(root, f"seller/table4_1/{a}/seed")]
              for a in ("table", "batch", "moving")}
    assert all(len(v) == 3 for v in profit.values())
    ref = np.mean(profit["table"])

    table = row(t, "method", "table")
    assert table["normalised_reward_mean"] == pytest.approx(1.0, abs=1e-15)
    assert shown(t, "method", "table")["normalised reward"].startswith("1.000")
    for a in ("batch", "moving"):
        r = row(t, "method", a)
        assert r["n_runs"] == 3
        assert r["normalised_reward_mean"] == pytest.approx(np.mean(profit[a]) / ref)
        lo, hi = mean_ci(profit[a])[1:]
        assert r["normalised_reward_low"] == pytest.approx(lo / ref)
        assert r["normalised_reward_high"] == pytest.approx(hi / ref)
        fob = [s["eval"]["fraction_of_best"] for s in summaries(root, f"seller/table4_1/{a}/seed")]
        assert r["fraction_of_best_mean"] == pytest.approx(np.mean(fob))
        tmax = [s["tuples_max"] for s in summaries(root, f"seller/table4_1/{a}/seed")]
        assert r["tuples_max_mean"] == pytest.approx(np.mean(tmax))
        assert r["experiences_mean"] == 300
    for a in ("table", "batch", "moving"):
        r = row(t, "method", a)
        for key in ("normalised_reward", "profit", "fraction_of_best", "tuples_max",
                    "wall_time_s"):
            ordered(r, key)
    # the thesis beside ours
    assert list(t.data["thesis_normalised_reward"][:3]) == [1.0, 0.948, 1.0]
    assert list(t.data["thesis_tuples"][:3]) == [10_202, 11_975, 413]
    assert list(t.frame["wall time (thesis)"][:3]) == ["—", "> 7 h", "10 min"]
    # the DP optimum's row: best_profit over the table's mean profit
    dp = row(t, "method", "dp_optimum")
    best = summaries(root, "seller/table4_1/table/seed")[0]["eval"]["best_profit"]
    assert dp["normalised_reward_mean"] == pytest.approx(best / ref)
    assert shown(t, "method", "dp_optimum")["method"] == "DP optimum (300 steps)"
    # only table4_1 (and unlabelled) seller runs: the table4_2 batch runs are not in it
    assert {r.experiment for r in t.runs} == {"table4_1"} and len(t.runs) == 9


def test_table_4_1_without_table_runs_normalises_by_nothing():
    runs = [fake(f"m{s}", {"env": "seller", "approx": "moving", "seed": s,
                           "eval": {"profit": 100.0 + s}}) for s in range(2)]
    t = table_4_1(runs)
    assert t is not None
    assert math.isnan(row(t, "method", "moving")["normalised_reward_mean"])
    assert shown(t, "method", "moving")["normalised reward"] == "—"
    assert any("nothing to normalise by" in n for n in t.notes)
    assert row(t, "method", "moving")["profit_mean"] == pytest.approx(100.5)


def test_table_4_1_notes_runs_that_differ_in_settings_and_keeps_out_runs_without_profit():
    runs = [fake("t0", {"env": "seller", "approx": "table", "eval": {"profit": 10.0}},
                 {"agent": {"gamma": 0.7}, "seed": 0}),
            fake("t1", {"env": "seller", "approx": "table", "seed": 1,
                        "eval": {"profit": 12.0}}, {"agent": {"gamma": 0.5}, "seed": 1}),
            fake("t2", {"env": "seller", "approx": "table", "seed": 2, "eval": {}}),
            fake("x", {"env": "seller", "approx": "moving", "experiment": "other",
                       "eval": {"profit": 1.0}})]
    t = table_4_1(runs)
    assert t is not None
    assert row(t, "method", "table")["n_runs"] == 2
    assert row(t, "method", "moving")["n_runs"] == 0  # labelled "other": not Table 4.1's
    assert [(p.path.name, p.reason) for p in t.problems] == [
        ("t2", "Table 4.1: eval has no profit")]
    assert any("agent.gamma (0.5, 0.7)" in n for n in t.notes)


# ------------------------------------------------------------------------------ Table 4.2
def test_table_4_2_uses_the_labelled_runs_against_every_table_run(root, runs):
    t = table_4_2(runs, root)
    assert t is not None
    assert {r.experiment for r in t.runs} == {"table4_2"} and len(t.runs) == 3
    ref = np.mean([s["eval"]["profit"] for s in summaries(root, "seller/table4_1/table/seed")])
    st_profit = [s["eval"]["profit"] for s in summaries(root, "seller/table4_2/st_100x0/seed")]
    ours = t.data[t.data["n_runs"] > 0]
    assert len(ours) == 2
    st_row = ours[ours["min_samples"] == 6].iloc[0]
    assert st_row["convention"] == "Sridharan-Tesauro (min_samples=6)"
    assert (st_row["batch_size"], st_row["extra_iterations"], st_row["experiences"]) == \
        (100, 0, 300)
    assert st_row["pct_worse_mean"] == pytest.approx(100 * (1 - np.mean(st_profit) / ref))
    ordered(st_row, "pct_worse")
    main = ours[ours["min_samples"] == 2].iloc[0]
    assert main["convention"] == "thesis main (min_samples=2)" and main["batch_size"] == 150
    # every thesis configuration is shown, with its number, even without runs
    thesis = t.data.dropna(subset=["thesis_pct_worse"])
    got = {(r.min_samples, r.batch_size, r.thesis_pct_worse) for r in thesis.itertuples()}
    assert got == {(6, 441, 32.1), (6, 2601, 16.4), (6, 10201, 7.7), (2, 10201, 5.2),
                   (2, 2601, 3.0), (2, 441, 13.2), (2, 10201, 0.9)}
    assert any("†" in n and "Moving Prototypes" in n for n in t.notes)
    # the notes name the reference runs
    ref_note = next(n for n in t.notes if n.startswith("% worse"))
    for s in range(3):
        assert f"seller/table4_1/table/seed{s}" in ref_note


def test_table_4_2_falls_back_to_batch_runs_not_in_table_4_1():
    def batch(name: str, experiment: str | None, ms: int, bs: int, extra: int,
              profit: float) -> Run:
        return fake(name, {"env": "seller", "approx": "batch", "experiment": experiment,
                           "experiences": bs * (1 + extra), "eval": {"profit": profit}},
                    {"approx": {"min_samples": ms, "batch_size": bs, "extra_iterations": extra,
                                "leaf": "constant"}})

    runs = [fake("t", {"env": "seller", "approx": "table", "experiment": "table4_1",
                       "eval": {"profit": 200.0}}),
            batch("in41", "table4_1", 2, 10201, 0, 150.0),
            batch("st441", None, 6, 441, 46, 100.0),
            batch("sweep", "batch_grid", 2, 2601, 10, 190.0),
            batch("long", "batch_grid", 2, 10201, 5, 198.0),
            batch("st10201", "batch_grid", 6, 10201, 10, 160.0)]
    t = table_4_2(runs)
    assert t is not None
    assert sorted(r.path.name for r in t.runs) == ["long", "st10201", "st441", "sweep"]
    assert any("no run is labelled table4_2" in n for n in t.notes)
    st441 = row(t, "thesis_pct_worse", 32.1)
    assert st441["n_runs"] == 1 and st441["pct_worse_mean"] == pytest.approx(50.0)
    main = row(t, "thesis_pct_worse", 3.0)
    assert main["pct_worse_mean"] == pytest.approx(5.0)
    assert row(t, "thesis_pct_worse", 5.2)["n_runs"] == 0  # 10201x0 is only in Table 4.1
    # "more than 6 times the experiences": 10201 x 5 extra iterations, main convention only
    six = row(t, "thesis_pct_worse", 0.9)
    assert (six["n_runs"], six["extra_iterations"]) == (1, 5)
    assert six["pct_worse_mean"] == pytest.approx(1.0)
    assert row(t, "thesis_pct_worse", 7.7)["pct_worse_mean"] == pytest.approx(20.0)
    # rows: main convention first, then Sridharan-Tesauro, each by batch size
    assert list(t.data["min_samples"]) == sorted(t.data["min_samples"])
    # labelled runs win over the fallback
    runs.append(batch("labelled", "table4_2", 6, 2601, 10, 180.0))
    t = table_4_2(runs)
    assert t is not None and [r.path.name for r in t.runs] == ["labelled"]
    # no seller batch run at all: no table
    assert table_4_2([runs[0]]) is None


# ------------------------------------------------------------------------------ pendulum, worm
def test_pendulum_table_matches_the_summaries(root, runs):
    t = pendulum_table(runs, root)
    assert t is not None
    moving = summaries(root, "pendulum/moving/seed")
    r = row(t.data[t.data["preset"] == "big"], "approx", "moving")
    solved = [s["eval"]["solved_after"] for s in moving if s["eval"]["solved_after"] is not None]
    assert r["n_runs"] == 3 and r["balanced"] == len(solved)
    assert shown(t, "n_runs", 3)["balanced"] == f"{len(solved)} of 3"
    assert r["balance_steps_mean"] == pytest.approx(np.mean([s["eval"]["balance_steps"]
                                                             for s in moving]))
    ordered(r, "balance_steps")
    if solved:
        assert r["solved_after_mean"] == pytest.approx(np.mean(solved))
    assert r["experiences_mean"] == pytest.approx(np.mean([s["experiences"] for s in moving]))
    assert r["eval_cap"] == 10
    assert (r["thesis_experiences"], r["thesis_result"], r["thesis_tuples"]) == \
        (216, "balanced indefinitely", "< 200")
    lspi = row(t.data[t.data["preset"] == "big"], "approx", "lspi")
    assert lspi["experiences_mean"] == 300 and lspi["thesis_experiences"] == 1_902_621
    assert lspi["thesis_result"] == "26 steps"
    # the other experiments' thesis rows are there, empty on our side
    medium = t.data[t.data["preset"] == "medium"]
    assert list(medium["n_runs"]) == [0, 0]
    assert list(medium["thesis_experiences"]) == [324, 183_618]


def test_worm_table_matches_the_summary(root, runs):
    t = worm_table(runs, root)
    assert t is not None
    (s,) = summaries(root, "worm/moving/seed")
    r = row(t, "approx", "moving")
    assert r["speed_mean"] == pytest.approx(s["eval"]["speed"])
    assert math.isnan(r["speed_low"])  # one seed: no interval
    assert r["speed_minus_x_mean"] == pytest.approx(s["eval"]["speed_minus_x"])
    assert r["speed_circle_mean"] == pytest.approx(s["eval"]["speed_circle"])
    if "reference_speed" in s["eval"]:
        assert r["speed_over_reference_mean"] == pytest.approx(
            s["eval"]["speed"] / s["eval"]["reference_speed"])
    assert (r["thesis_steps"], r["thesis_wall_time"], r["thesis_tuples"]) == \
        (25_000, "< 2 min", "< 900")
    assert any("not comparable" in n or "no speed in comparable" in n for n in t.notes)


def test_worm_table_without_reference_speed_says_so():
    t = worm_table([fake("w", {"env": "worm", "approx": "moving",
                               "eval": {"speed": 0.1, "speed_minus_x": 0.05}})])
    assert t is not None
    assert math.isnan(row(t, "approx", "moving")["reference_speed_mean"])
    assert any("record no reference speed" in n for n in t.notes)


def test_tables_without_runs_are_skipped():
    tables, skipped = build_tables([fake("w", {"env": "worm", "approx": "moving",
                                               "eval": {"speed": 0.1}})])
    assert [t.name for t in tables] == ["worm"]
    assert [s.name for s in skipped] == ["table4_1", "table4_2", "table4_2_claims",
                                         "sensitivity", "pendulum", "capacity_seller",
                                         "capacity_pendulum", "seller_10cent", "problems"]


def test_every_other_problem_is_in_one_table_from_its_registration():
    from mpq_cli.report.problems import problems_table

    runs = [fake(f"g{s}", {"env": "gridworld", "approx": a, "experiences": 200,
                           "eval": {"return": float(s)}}) for s in range(3)
            for a in ("moving", "table")]
    runs += [fake("w", {"env": "worm", "approx": "moving", "eval": {"speed": 0.1}}),
             fake("bad", {"env": "gridworld", "approx": "table", "eval": {"steps": 3}})]
    t = problems_table(runs)
    assert t is not None and len(t.runs) == 6  # the worm has a table of its own
    assert list(t.data["approx"]) == ["moving", "table"]
    assert list(t.data["result"]) == ["return", "return"]  # EnvSpec.headline
    assert list(t.data["value_mean"]) == [1.0, 1.0]
    assert [p.reason for p in t.problems] == ["Other problems — each one's headline result, "
                                           "steps, tuples, wall time: eval has no return"]


def test_table_4_1_says_which_tuning_file_each_method_used():
    def seller(approx: str, seed: int, **more: Any) -> Run:
        return fake(f"{approx}{seed}", {"env": "seller", "approx": approx, "seed": seed,
                                        "eval": {"profit": 100.0 + seed}, **more})
    runs = [seller("table", s, tuning=None) for s in range(2)]
    runs += [seller("moving", s, tuning="tuning/seller_moving.yaml") for s in range(2)]
    runs += [seller("batch", 0)]  # a summary from before summary.json named its tuning
    t = table_4_1(runs)
    assert t is not None
    assert row(t, "method", "table")["tuning"] == "none"
    assert row(t, "method", "moving")["tuning"] == "tuning/seller_moving.yaml"
    assert shown(t, "method", "moving")["tuning"] == "tuning/seller_moving.yaml"
    assert row(t, "method", "batch")["tuning"] == "not recorded"
    assert any(n.startswith("Tuning:") for n in t.notes)


def test_the_10_cent_seller_has_its_own_table_with_the_explicit_table_beside():
    def cents(approx: str, seed: int, fraction: float, tuples: int) -> Run:
        label = "seller_10cent_table" if approx == "table" else "seller_10cent"
        config = {"approx": {"capacity": 1000}} if approx == "moving" else {}
        return fake(f"{label}/{seed}", {"env": "seller", "approx": approx, "seed": seed,
                                        "experiment": label, "tuples_max": tuples,
                                        "tuning": None if approx == "table" else
                                        "tuning/seller_moving.yaml",
                                        "eval": {"profit": 1000.0 * fraction,
                                                 "fraction_of_best": fraction}}, config)
    runs = [cents("table", s, f, 1_002_002) for s, f in enumerate((0.84, 0.86))]
    runs += [cents("moving", s, f, 1001) for s, f in enumerate((0.9, 0.12))]
    tables, _ = build_tables(runs)
    assert [t.name for t in tables] == ["seller_10cent"]  # not Table 4.1's, nor anyone else's
    t = tables[0]
    assert list(t.data["method"]) == ["table", "moving"]
    assert row(t, "method", "table")["normalised_reward_mean"] == pytest.approx(1.0)
    m = row(t, "method", "moving")
    assert m["normalised_reward_mean"] == pytest.approx(0.51 / 0.85)
    assert m["fraction_of_best_mean"] == pytest.approx(0.51)
    assert m["fraction_of_best_min"] == pytest.approx(0.12)
    assert m["capacity"] == 1000 and m["tuples_max_mean"] == 1001
    assert m["tuning"] == "tuning/seller_moving.yaml"


# ------------------------------------------------------------------------------ files
def test_every_table_writes_markdown_latex_and_csv(root, runs, tmp_path):
    tables, skipped = build_tables(runs, root)
    assert [t.name for t in tables] == ["table4_1", "table4_2", "table4_2_claims", "pendulum",
                                        "worm"]
    # the capacity study's tables have runs of their own (tests/report/test_capacity.py), and
    # one protocol needs no sensitivity table (tests/report/test_protocol_tables.py)
    assert [s.name for s in skipped] == ["sensitivity", "capacity_seller", "capacity_pendulum",
                                         "seller_10cent", "problems"]
    for t in tables:
        paths = write_table(t, tmp_path)
        assert set(paths) == {"md", "tex", "csv"}
        back = pd.read_csv(paths["csv"])
        assert list(back.columns) == list(t.data.columns) and len(back) == len(t.data)
        numeric = t.data.select_dtypes("number").columns
        pd.testing.assert_frame_equal(back[numeric], t.data[numeric], check_dtype=False)
        tex = paths["tex"].read_text()
        assert "\\begin{tabular}" in tex and "\\end{tabular}" in tex
        assert "—" not in tex and "×" not in tex  # pdflatex-safe
        md = paths["md"].read_text()
        assert md.startswith(f"# {t.title}\n")
        assert all(col in md for col in t.frame.columns)
        assert len(t.frame) == len(t.data) and not t.frame.isna().any().any()


def test_csv_keeps_mean_low_high_apart(root, runs, tmp_path):
    t = table_4_1(runs, root)
    assert t is not None
    back = pd.read_csv(io.StringIO(t.data.to_csv(index=False)))
    for key in ("normalised_reward", "fraction_of_best", "tuples_max", "wall_time_s"):
        assert {f"{key}_mean", f"{key}_low", f"{key}_high"} <= set(back.columns)


# ------------------------------------------------------------------------------ problem runs
def test_problem_runs_are_named_and_leave_the_numbers_unchanged(root, tmp_path, no_figures):
    clean = build_report(copy_sweep(root, tmp_path / "clean"), tmp_path / "clean_report")
    d = copy_sweep(root, tmp_path / "dirty")
    (d / "broken").mkdir()
    (d / "broken" / "summary.json").write_text('{"env": "seller", "approx": ')
    running = d / "seller" / "table4_1" / "moving" / "killed"
    src = d / "seller" / "table4_1" / "moving" / "seed0"
    running.mkdir()
    summary = json.loads((src / "summary.json").read_text())
    (running / "summary.json").write_text(json.dumps({**summary, "status": "running",
                                                      "seed": 7}))
    truncated = d / "seller" / "table4_1" / "table" / "truncated"
    truncated.mkdir()
    data = (d / "seller" / "table4_1" / "table" / "seed0" / "run.mcap").read_bytes()
    (truncated / "run.mcap").write_bytes(data[: len(data) // 2])
    (truncated / "config.yaml").write_text(
        (d / "seller" / "table4_1" / "table" / "seed0" / "config.yaml").read_text())

    dirty = build_report(d, tmp_path / "dirty_report")
    reasons = {p.path.relative_to(d).as_posix(): p.reason for p in dirty.problems}
    assert set(reasons) == {"broken", "seller/table4_1/moving/killed",
                            "seller/table4_1/table/truncated"}
    assert "unreadable" in reasons["broken"]
    assert "running" in reasons["seller/table4_1/moving/killed"]
    assert "no summary.json" in reasons["seller/table4_1/table/truncated"]
    text = dirty.path.read_text()
    section = text[text.index("## Left out of the numbers"):]
    for rel, reason in reasons.items():
        assert f"`{rel}`" in section
        assert reason.split(" (")[0] in section
    # the numbers are those of the clean sweep
    assert len(dirty.runs) == len(clean.runs)
    for t_clean, t_dirty in zip(clean.tables, dirty.tables, strict=True):
        pd.testing.assert_frame_equal(t_clean.data, t_dirty.data)


def test_table_4_1_has_a_row_per_protocol_and_method_each_normalised_by_its_own_table():
    def seller(name: str, approx: str, sampling: str, seed: int, profit: float) -> Run:
        return fake(f"{name}{seed}", {"env": "seller", "approx": approx, "seed": seed,
                                      "experiment": "table4_1",
                                      "eval": {"profit": profit, "fraction_of_best": profit / 400,
                                               "best_profit": 400.0}},
                    {"protocol": {"sampling": sampling}, "seed": seed})
    runs = [seller("tu", "table", "uniform", s, 300.0 + s) for s in range(3)]
    runs += [seller("mu", "moving", "uniform", s, 270.0 + 3 * s) for s in range(3)]
    runs += [seller("tp", "table", "price_sweep", s, 390.0) for s in range(3)]
    runs += [seller("bp", "batch", "price_sweep", s, 351.0) for s in range(3)]
    t = table_4_1(runs)
    assert t is not None
    d = t.data
    assert list(d["protocol"]) == ["uniform"] * 3 + ["price_sweep"] * 3 + ["any"]
    key = d["protocol"] + "/" + d["method"]
    r = d[key == "uniform/moving"].iloc[0]
    assert r["normalised_reward_mean"] == pytest.approx(273.0 / 301.0)
    assert r["normalised_reward_low"] < r["normalised_reward_mean"]  # three seeds, an interval
    r = d[key == "price_sweep/batch"].iloc[0]
    assert r["normalised_reward_mean"] == pytest.approx(351.0 / 390.0)
    # three seeds with one value: exact, shown without an interval of zero width
    i = d.index[key == "price_sweep/batch"][0]
    assert t.frame.loc[i, "normalised reward"] == "0.900"
    assert t.frame.loc[i, "profit"] == "351"
    assert any("exact: every seed gave the same value" in n for n in t.notes)
    assert d[key == "price_sweep/moving"].iloc[0]["n_runs"] == 0
    note = next(n for n in t.notes if n.startswith("Normalised reward"))
    assert "uniform: 301 over 3 runs" in note and "price_sweep: 390 over 3 runs" in note
    assert row(t, "method", "dp_optimum")["normalised_reward_mean"] == pytest.approx(400 / 301)


def test_table_4_2_has_a_row_per_batch_protocol_against_the_swept_table():
    def seller(name: str, approx: str, sampling: str, seed: int, profit: float) -> Run:
        return fake(f"{name}{seed}", {"env": "seller", "approx": approx, "seed": seed,
                                      "experiment": "table4_2" if approx == "batch" else None,
                                      "experiences": 441 * 47, "eval": {"profit": profit}},
                    {"protocol": {"sampling": sampling}, "seed": seed,
                     "approx": {"min_samples": 6, "batch_size": 441, "extra_iterations": 46,
                                "leaf": "constant"}})
    runs = [seller("tu", "table", "uniform", s, 100.0) for s in range(2)]
    runs += [seller("tp", "table", "price_sweep", s, 200.0) for s in range(2)]
    runs += [seller("bu", "batch", "uniform", s, 20.0 + 10 * s) for s in range(3)]
    runs += [seller("bg", "batch", "grid", s, 150.0) for s in range(3)]
    t = table_4_2(runs)
    assert t is not None
    ours = t.data[t.data["n_runs"] > 0]
    assert list(ours["protocol"]) == ["uniform", "grid"]
    uni, grid = ours.iloc[0], ours.iloc[1]
    assert uni["pct_worse_mean"] == pytest.approx(100 * (1 - 30.0 / 200.0))  # against T = 200
    assert grid["pct_worse_mean"] == pytest.approx(25.0)
    assert uni["thesis_pct_worse"] == grid["thesis_pct_worse"] == 32.1
    i = ours.index[1]
    assert t.frame.loc[i, "% worse than table"] == "25.0"  # deterministic: no interval
    assert "[" in t.frame.loc[ours.index[0], "% worse than table"]
    note = next(n for n in t.notes if n.startswith("% worse"))
    assert "on price_sweep" in note and "tp0" in note and "tu0" not in note
    assert any("exact: every seed gave the same value" in n for n in t.notes)


def test_table_4_1_lists_a_registered_method_the_thesis_did_not_run():
    # the thesis's three methods always, then any other registered approximator with runs
    runs = [fake(f"/x/{a}{s}", {"env": "seller", "approx": a, "seed": s,
                                "eval": {"profit": p + s, "fraction_of_best": 0.5}})
            for a, p in (("table", 100.0), ("lspi", 80.0)) for s in range(2)]
    table = table_4_1(runs)
    assert list(table.data["method"]) == ["table", "batch", "moving", "lspi"]
    lspi = row(table, "method", "lspi")
    assert lspi["n_runs"] == 2 and math.isnan(lspi["thesis_normalised_reward"])
    assert shown(table, "method", "lspi")["normalised reward (thesis)"] == "—"
    assert lspi["normalised_reward_mean"] == pytest.approx(80.5 / 100.5)
