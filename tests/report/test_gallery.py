"""The figures gallery: every figure the report makes, rendered from a small real sweep (the
report tests' sweep plus a small capacity study), each CSV checked against the run summaries
it came from, and no two series of one figure drawn alike."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpq_cli.report.figures import FAR_BUDGET, far_series
from mpq_cli.report.kit import PLOTTED_COLUMNS
from mpq_cli.report.main import build_report

from . import copy_sweep, run_all, sweep

CAPACITY = [
    *[(f"cap/{smp}_{n}_s{s}", ["env=seller", "agent.experiences=300", "logger=off",
                               "approx=moving", f"protocol.sampling={smp}",
                               f"approx.capacity={n}", f"seed={s}"], "capacity")
      for smp in ("uniform", "price_sweep") for n in (20, 60) for s in range(2)],
    *[(f"cap_table/{smp}_s{s}", ["env=seller", "agent.experiences=300", "logger=off",
                                 "approx=table", f"protocol.sampling={smp}", f"seed={s}"],
       "capacity_table") for smp in ("uniform", "price_sweep") for s in range(2)],
]

GALLERY = {
    "learning_curves_seller", "tuples_seller", "q_function_seller",
    "learning_curves_seller_table4_2", "tuples_seller_table4_2",
    "learning_curves_pendulum_big", "tuples_pendulum_big", "q_function_pendulum_big",
    "learning_curves_worm", "tuples_worm", "q_function_worm", "trajectories_worm",
    "capacity_seller",
}


@pytest.fixture(scope="module")
def gallery(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = copy_sweep(sweep(tmp_path_factory), tmp_path_factory.mktemp("gallery") / "runs")
    run_all(root, CAPACITY, "gallery_tests")
    build_report(root, root / "report", progress="off")
    return root, root / "report" / "figures"


def _summaries(root: Path) -> dict[str, dict]:
    return {p.parent.relative_to(root).as_posix(): json.loads(p.read_text())
            for p in root.rglob("summary.json") if "report" not in p.parts}


def test_every_figure_is_drawn_with_its_csv(gallery: tuple[Path, Path]) -> None:
    _, figures = gallery
    names = {p.stem for p in figures.glob("*.png")}
    assert names == GALLERY
    for name in names:
        assert (figures / f"{name}.svg").is_file()
        data = pd.read_csv(figures / f"{name}.csv")
        assert list(data.columns[:len(PLOTTED_COLUMNS)]) == list(PLOTTED_COLUMNS)
        assert len(data) and data["series"].notna().all()


def test_no_two_series_of_a_figure_look_alike(gallery: tuple[Path, Path]) -> None:
    _, figures = gallery
    for csv in figures.glob("*.csv"):
        data = pd.read_csv(csv, keep_default_na=False)
        lines = data[data["colour"] != ""]  # heat maps are drawn by value, not by colour
        looks: dict[tuple[str, str, str], set[str]] = {}
        for (panel, series), g in lines.groupby(["panel", "series"]):
            for colour, style in set(zip(g["colour"], g["style"], strict=True)):
                looks.setdefault((panel, colour, style), set()).add(series)
        alike = {k: v for k, v in looks.items() if len(v) > 1}
        assert not alike, f"{csv.name}: series drawn alike: {alike}"


def test_learning_curves_are_the_means_of_the_summaries(gallery: tuple[Path, Path]) -> None:
    root, figures = gallery
    data = pd.read_csv(figures / "learning_curves_seller.csv")
    runs = {k: s for k, s in _summaries(root).items() if k.startswith("seller/table4_1/")}
    for approx in ("moving", "table"):
        mine = [s for k, s in runs.items() if f"/{approx}/" in k]
        rows = data[data["method"] == approx]
        assert set(rows["seeds"]) == {len(mine)}
        for _, row in rows.iterrows():
            # each seed's latest evaluation at or before x (independently of the report)
            values = [max((h for h in s["history"] if h["index"] <= row.x),
                          key=lambda h: h["index"])["fraction_of_best"] for s in mine]
            assert row["mean"] == pytest.approx(np.mean(values))
            assert min(values) - 1e-12 <= row["low"] <= row["mean"] <= row["high"] \
                <= max(values) + 1e-12
    # the batch learner is evaluated once: one marker per panel, at its seeds' mean
    batch = data[data["method"] == "batch"]
    mine = [s for k, s in runs.items() if "/batch/" in k]
    assert len(batch) == 1 and batch.iloc[0]["style"].startswith("marker")
    assert batch.iloc[0]["mean"] == pytest.approx(
        np.mean([s["eval"]["fraction_of_best"] for s in mine]))


def test_tuples_end_where_the_summaries_do(gallery: tuple[Path, Path]) -> None:
    root, figures = gallery
    data = pd.read_csv(figures / "tuples_pendulum_big.csv")
    runs = _summaries(root)
    for (method, seed), g in data.groupby(["method", "seed"]):
        s = next(v for k, v in runs.items() if k == f"pendulum/{method}/seed{seed}")
        assert g["mean"].iloc[-1] == s["tuples_final"]
        assert g["mean"].max() <= s["tuples_max"]


def test_the_capacity_figure_holds_the_summaries_numbers(gallery: tuple[Path, Path]) -> None:
    root, figures = gallery
    data = pd.read_csv(figures / "capacity_seller.csv")
    runs = _summaries(root)
    for smp in ("uniform", "price_sweep"):
        moving = data[(data["method"] == "moving") & data["series"].str.contains(smp)]
        assert len(moving) == 2  # one marker per N
        for n, (_, row) in zip((20, 60), moving.iterrows(), strict=True):
            mine = [v for k, v in runs.items() if k.startswith(f"cap/{smp}_{n}_")]
            assert row["mean"] == pytest.approx(
                np.mean([v["eval"]["fraction_of_best"] for v in mine]))
            assert row["seeds"] == len(mine)
        table = data[(data["method"] == "table") & data["series"].str.contains(smp)]
        mine = [v for k, v in runs.items() if k.startswith(f"cap_table/{smp}_")]
        assert table.iloc[0]["mean"] == pytest.approx(
            np.mean([v["eval"]["fraction_of_best"] for v in mine]))


def test_the_q_map_counts_are_the_last_snapshot(gallery: tuple[Path, Path]) -> None:
    root, figures = gallery
    data = pd.read_csv(figures / "q_function_seller.csv")
    last = data[data["panel"] == data[data["series"] == "learned Q"]["panel"].iloc[-1]]
    seed0 = _summaries(root)["seller/table4_1/moving/seed0"]
    assert last["prototypes"].iloc[0] == seed0["stats"]["prototypes"]
    assert math.isfinite(last["mean"].max())


def test_a_budget_orders_of_magnitude_apart_gets_its_own_panel() -> None:
    assert far_series([1400, 1500, 1_900_000]).tolist() == [False, False, True]
    assert far_series([216, 216 * FAR_BUDGET]).tolist() == [False, True]
    assert not far_series([216, 216 * FAR_BUDGET * 0.9]).any()
    assert not far_series([10_800]).any()
