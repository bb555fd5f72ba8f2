"""The seller's protocol axis in the report: a small real sweep over two protocols for Table
4.1, grid batches for Table 4.2, and the sensitivity table, each checked against the
numbers in the runs' summaries."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mpq_cli.report.catalog import build_tables
from mpq_cli.report.runs import load_runs
from mpq_cli.report.seller import sensitivity_table, table_4_1, table_4_2
from mpq_cli.report.stats import mean_ci

from . import run_all, summaries

SELLER = ["env=seller", "agent.experiences=300"]
RUNS = [
    *[(f"t41/{a}_{p}/seed{s}", [*SELLER, f"approx={a}", f"protocol.sampling={p}", f"seed={s}"],
       "table4_1") for a in ("table", "moving") for p in ("uniform", "price_sweep")
      for s in range(3)],
    # 121 = 11 x 11 prices: every 10th; 2 batches
    *[(f"t42/grid_ms{m}/seed0", ["env=seller", "approx=batch", "approx.batch_size=121",
                                 "approx.extra_iterations=1", "approx.sweeps=2",
                                 f"approx.min_samples={m}", "protocol.sampling=grid",
                                 "seed=0"], "table4_2_grid") for m in (2, 6)],
]


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("protocol_sweep")
    run_all(out, RUNS, "protocol_tests", ("logger=off",))
    return out


@pytest.fixture(scope="module")
def runs(root):
    runs, problems = load_runs(root)
    assert problems == []
    return runs


def fractions(root: Path, prefix: str) -> list[float]:
    return [s["eval"]["fraction_of_best"] for s in summaries(root, prefix)]


def test_table_4_1_per_protocol_holds_the_summaries_numbers(root, runs):
    t = table_4_1(runs, root)
    assert t is not None
    d = t.data
    for p in ("uniform", "price_sweep"):
        ref = np.mean([s["eval"]["profit"] for s in summaries(root, f"t41/table_{p}/")])
        for a in ("table", "moving"):
            r = d[(d["protocol"] == p) & (d["method"] == a)].iloc[0]
            profit = [s["eval"]["profit"] for s in summaries(root, f"t41/{a}_{p}/")]
            assert r["n_runs"] == 3
            assert r["normalised_reward_mean"] == pytest.approx(np.mean(profit) / ref)
            m, lo, hi = mean_ci(fractions(root, f"t41/{a}_{p}/"))
            assert r["fraction_of_best_mean"] == pytest.approx(m)
            assert (math.isnan(lo) and math.isnan(r["fraction_of_best_low"])) or \
                r["fraction_of_best_low"] == pytest.approx(lo)
    # the first 300 pairs of price_sweep are the same for every seed: one exact value
    swept = fractions(root, "t41/table_price_sweep/")
    assert len(set(swept)) == 1
    i = d.index[(d["protocol"] == "price_sweep") & (d["method"] == "table")][0]
    assert t.frame.loc[i, "fraction of DP best"] == f"{swept[0]:.3f}"


def test_table_4_2_and_the_sensitivity_table_hold_the_grid_runs(root, runs):
    t = table_4_2(runs, root)
    assert t is not None
    ours = t.data[t.data["n_runs"] > 0]
    assert set(ours["protocol"]) == {"grid"} and set(ours["min_samples"]) == {2, 6}
    ref = np.mean([s["eval"]["profit"] for s in summaries(root, "t41/table_price_sweep/")])
    for m in (2, 6):
        (s,) = summaries(root, f"t42/grid_ms{m}/")
        r = ours[ours["min_samples"] == m].iloc[0]
        assert r["experiences"] == 242 and r["batch_size"] == 121
        assert r["pct_worse_mean"] == pytest.approx(100 * (1 - s["eval"]["profit"] / ref))

    sens = sensitivity_table(runs, root)
    assert sens is not None
    d = sens.data
    assert list(d["method"]) == ["explicit table", "Moving Prototypes",
                                 "batch 121 × 1, min_samples 2", "batch 121 × 1, min_samples 6"]
    for a, label in (("table", "explicit table"), ("moving", "Moving Prototypes")):
        r = d[d["method"] == label].iloc[0]
        for p in ("uniform", "price_sweep"):
            assert r[f"{p}_mean"] == pytest.approx(np.mean(fractions(root, f"t41/{a}_{p}/")))
            assert r[f"{p}_n_runs"] == 3
        assert r["grid_n_runs"] == 0 and math.isnan(r["grid_mean"])
    for m in (2, 6):
        r = d[d["method"] == f"batch 121 × 1, min_samples {m}"].iloc[0]
        assert r["grid_mean"] == pytest.approx(fractions(root, f"t42/grid_ms{m}/")[0])
        assert r["uniform_n_runs"] == 0
    assert "sensitivity" in [x.name for x in build_tables(runs, root)[0]]


def test_one_protocol_needs_no_sensitivity_table(runs):
    uniform = [r for r in runs if r.setting("protocol.sampling") == "uniform"]
    assert uniform and sensitivity_table(uniform) is None


def test_table_4_2s_claims_are_judged_from_the_group_means():
    from mpq_cli.report.seller import table_4_2_claims

    from .test_tables import fake

    def batch(ms: int, bs: int, extra: int, fob: float, sampling: str = "grid",
              seed: int = 0) -> object:
        return fake(f"b{ms}_{bs}_{extra}_{sampling}_{seed}",
                    {"env": "seller", "approx": "batch", "seed": seed,
                     "experiment": "table4_2_grid", "eval": {"fraction_of_best": fob}},
                    {"protocol": {"sampling": sampling},
                     "approx": {"min_samples": ms, "batch_size": bs, "extra_iterations": extra}})
    runs = [batch(6, 441, 46, 0.5), batch(6, 2601, 10, 0.7), batch(6, 10201, 10, 0.6),
            batch(2, 441, 46, 0.6), batch(2, 2601, 10, 0.8), batch(2, 10201, 10, 0.9),
            batch(6, 441, 46, 0.2, "uniform", 0), batch(6, 441, 46, 0.4, "uniform", 1),
            fake("mp", {"env": "seller", "approx": "moving", "experiment": "table4_1",
                        "eval": {"fraction_of_best": 0.85}},
                 {"protocol": {"sampling": "uniform"}})]
    t = table_4_2_claims(runs)
    assert t is not None
    d = t.data.set_index(["protocol", "claim"])["holds"]
    assert d[("grid", "order_min_samples_6")] is False  # 0.7 > 0.6 breaks the order
    assert d[("grid", "order_min_samples_2")] is True
    assert d[("grid", "stopping_rule")] is True
    assert d[("grid", "below_moving")] is False  # 0.9 against the uniform runs' 0.85
    assert d[("uniform", "order_min_samples_6")] is None  # 2,601 and 10,201 did not run
    assert d[("uniform", "below_moving")] is True  # mean 0.3 against 0.85
    i = t.data.index[(t.data["protocol"] == "grid")
                     & (t.data["claim"] == "order_min_samples_6")][0]
    assert t.frame.loc[i, "numbers"] == "0.500 / 0.700 / 0.600"
