"""The capacity study (``experiments/capacity*.yaml``): what Moving Prototypes reaches as
its prototype budget N grows, beside the explicit table's level and an oracle.

- The seller table: one row per sampling protocol and N (runs labelled ``capacity``), with
  the explicit table on the same protocol (runs labelled ``capacity_table``).
- The pendulum table: one row per experiment and N (runs labelled ``capacity_pendulum``).
- The figure: the seller's fraction of the DP optimum against the prototypes held, one line
  per protocol, the table's level on each, and the oracle's curve: the exact Q* (value
  iteration on the known model) written into a tree with room to spare and merged at a
  series of merging thresholds, so each point is how few prototypes can still hold a policy
  that good (:func:`seller_oracle_curve`).

These runs (``Run.capacity_study``) are kept out of the thesis's tables and figures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import Future
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpq_cli.report import cache
from mpq_cli.report.kit import (
    CI_NOTE,
    LINESTYLES,
    METHOD,
    TUNING_TEXT,
    Figure,
    Plotted,
    Row,
    Table,
    counts_by,
    eval_values,
    field_values,
    frames,
    log_axis,
    method_colour,
    new_figure,
    plain,
    save,
    series_label,
    setting_words,
    shades,
    style,
    suptitle,
    tuning_cell,
    usable,
)
from mpq_cli.report.pendulum import PRESETS
from mpq_cli.report.progress import Progress
from mpq_cli.report.runs import Problem, Run, finite_number
from mpq_cli.report.stats import fmt_num, mean_ci

if TYPE_CHECKING:
    from mpq_cli.envs.seller_market import SellerMarket

__all__ = ["ORACLE_THRESHOLDS", "TITLE", "capacity_figure", "capacity_pendulum_table",
           "capacity_seller_table", "capacity_steps", "oracle_beside", "seller_oracle_curve"]

ORACLE_THRESHOLDS = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
"""Merging thresholds (dollars) of the oracle's curve."""

TITLE = {
    "capacity_seller": "Capacity — seller: fraction of the DP optimum against N",
    "capacity_pendulum": "Capacity — pendulum: seeds balanced against N",
}
"""The capacity tables' titles, by table name."""

def _capacity(run: Run) -> int | None:
    c = finite_number(run.setting("approx.capacity"))
    return None if c is None else int(c)


def _sampling(run: Run) -> str:
    return str(run.setting("protocol.sampling", "uniform"))


def _held(runs: Sequence[Run]) -> list[float]:
    """Prototypes held at most: tuples_max less the one experience in hand."""
    return [v - 1 for v in field_values(runs, "tuples_max")]


def capacity_seller_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    problems: list[Problem] = []
    chosen = usable([r for r in runs if r.env == "seller" and r.capacity_study
                     and r.approx in ("moving", "table")], ["fraction_of_best"],
                    "Capacity table (seller)", problems)
    if not chosen and not problems:
        return None
    table_level = {s: mean_ci(eval_values([r for r in chosen if r.approx == "table"
                                            and _sampling(r) == s], "fraction_of_best"))[0]
                   for s in {_sampling(r) for r in chosen}}
    groups: dict[tuple[str, int, str], list[Run]] = {}
    for r in chosen:
        n = _capacity(r) if r.approx == "moving" else None
        groups.setdefault((_sampling(r), n if n is not None else 10**12, r.approx), []).append(r)
    rows = []
    for sampling, n, approx in sorted(groups):
        g = groups[(sampling, n, approx)]
        row = Row()
        row.put("sampling", sampling, sampling=sampling)
        row.put("method", METHOD.get(approx, approx), approx=approx)
        row.put("N", f"{n:,}" if approx == "moving" else "—",
                capacity=n if approx == "moving" else None)
        row.put("seeds", str(len(g)), n_runs=len(g))
        fr = eval_values(g, "fraction_of_best")
        row.ci("fraction of DP best", "fraction", fr, 3)
        row.put("lowest seed", fmt_num(min(fr), 3), fraction_min=min(fr))
        level = table_level.get(sampling, math.nan)
        row.ci("vs table", "vs_table", [f / level for f in fr] if level > 0 else [], 3)
        row.ci("prototypes held", "held", _held(g), 0)
        rows.append(row)
    frame, data = frames(rows)
    notes = [
        f"Runs: seller runs labelled capacity or capacity_table — "
        f"{counts_by(chosen, lambda r: METHOD.get(r.approx, r.approx))}.",
        f"Numbers are {CI_NOTE}.",
        "Tuning of the Moving Prototypes runs: "
        f"{tuning_cell([r for r in chosen if r.approx == 'moving'])} (every N alike; "
        f"{TUNING_TEXT})",
        "vs table: each seed's fraction of the DP best over the explicit table's mean on the "
        "same sampling protocol. Prototypes held: tuples_max less the experience in hand "
        "(the table holds every grid point).",
    ]
    return Table("capacity_seller", TITLE["capacity_seller"], frame, data, notes, chosen,
                 problems, left_columns=3)


def capacity_pendulum_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    problems: list[Problem] = []
    chosen = usable([r for r in runs if r.env == "pendulum" and r.capacity_study],
                    ["balance_steps"], "Capacity table (pendulum)", problems)
    if not chosen and not problems:
        return None
    groups: dict[tuple[int, str, int], list[Run]] = {}
    for r in chosen:
        preset = str(r.setting("env.preset", "?"))
        rank = PRESETS.index(preset) if preset in PRESETS else len(PRESETS)
        groups.setdefault((rank, preset, _capacity(r) or 0), []).append(r)
    rows = []
    for key in sorted(groups):
        _, preset, n = key
        g = groups[key]
        solved = [r for r in g if finite_number(r.eval.get("solved_after")) is not None]
        row = Row()
        row.put("experiment", preset, preset=preset)
        row.put("N", f"{n:,}", capacity=n)
        row.put("seeds", str(len(g)), n_runs=len(g))
        row.put("balanced", f"{len(solved)} of {len(g)}", balanced=len(solved))
        after = eval_values(solved, "solved_after")
        row.put("median solved after", fmt_num(np.median(after), 0) if after else "—",
                solved_after_median=float(np.median(after)) if after else None)
        held = [v - 1 for v in field_values(solved, "tuples_final")]
        row.put("median prototypes when solved", fmt_num(np.median(held), 0) if held else "—",
                held_solved_median=float(np.median(held)) if held else None)
        row.ci("prototypes held", "held", _held(g), 0)
        rows.append(row)
    frame, data = frames(rows)
    notes = [
        f"Runs: pendulum runs labelled capacity_pendulum ({len(chosen)}).",
        f"Tuning: {tuning_cell(chosen)} (every N alike; {TUNING_TEXT})",
        "Balanced: every evaluation episode reached the eval cap within the budget; the "
        "medians are over those runs. Prototypes when solved: tuples_final less one.",
        f"Prototypes held: {CI_NOTE}.",
    ]
    return Table("capacity_pendulum", TITLE["capacity_pendulum"], frame, data, notes, chosen,
                 problems, left_columns=2)


@lru_cache(maxsize=4)
def _seller_model(gamma: float) -> tuple[SellerMarket, np.ndarray, float]:
    """The seller's market, its exact Q* at ``gamma`` (value iteration) and the DP best."""
    from mpq_cli.envs.seller import best_profit, optimal_q
    from mpq_cli.envs.seller_market import SellerMarket

    market = SellerMarket()
    return market, optimal_q(market, gamma), best_profit(market)


@lru_cache(maxsize=32)
def _oracle_point(gamma: float, m_th: float) -> tuple[float, int, float]:
    """One point of :func:`seller_oracle_curve` (about 2 s)."""
    from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
    from mpq_cli.domain import Dim, Domain
    from mpq_cli.envs.seller import policy_profit

    market, q, best = _seller_model(gamma)
    n = q.shape[0]
    dom = Domain([Dim("competitor_price", 0, n - 1, 1)], [Dim("price", 0, n - 1, 1)])
    tree = PrototypeTree(dom, THESIS_RULES, capacity=2 * n * n, merging_threshold=m_th,
                         merge_budget=0)
    tree.write_grid(q)  # every grid point a corner: the tree holds Q* exactly
    while tree.merge_pass(4 * tree.n_leaves + 8) > 0:
        pass
    policy = tree.grid_values().argmax(axis=1)
    return m_th, tree.n_prototypes, policy_profit(market, policy) / best


_BESIDE: dict[tuple[float, tuple[float, ...]], Future[tuple[tuple[float, int, float], ...]]] = {}
"""Oracle curves being computed in a process of their own (:func:`oracle_beside`)."""
_CURVES: dict[tuple[float, tuple[float, ...]], tuple[tuple[float, int, float], ...]] = {}
"""The oracle curves this process has (each is computed once a process)."""


def _curve(gamma: float, thresholds: tuple[float, ...]) -> tuple[tuple[float, int, float], ...]:
    return tuple(_oracle_point(gamma, m_th) for m_th in thresholds)


def _kept(key: tuple[float, tuple[float, ...]]) -> bool:
    """Whether this process has the curve, taking it from an earlier report of this code
    (:mod:`mpq_cli.report.cache`) if it had none."""
    if key in _CURVES:
        return True
    got = cache.load("seller_oracle", [key[0], list(key[1])])
    if got is None:
        return False
    try:
        curve = tuple((float(m_th), int(n), float(f)) for m_th, n, f in got)
    except (TypeError, ValueError):  # not a curve
        return False
    if tuple(p[0] for p in curve) != key[1]:
        return False
    _CURVES[key] = curve
    return True


def _keep(key: tuple[float, tuple[float, ...]],
          curve: tuple[tuple[float, int, float], ...]) -> None:
    _CURVES[key] = curve
    cache.store("seller_oracle", [key[0], list(key[1])], [list(p) for p in curve])


def oracle_beside(runs: Sequence[Run]) -> None:
    """If the runs make the capacity figure, start its oracle curve (about 6 s on one core)
    in a forked process now, so that the report's tables and other figures are made beside
    it instead of before or after it (``mpq reproduce`` starts it when the capacity sweep
    ends); :func:`seller_oracle_curve` takes the result. Nothing starts where a report of
    this code kept the curve already, nor where fork is not the default (macOS, Windows):
    the curve is then computed when needed, as before."""
    import multiprocessing as mp
    import sys
    from concurrent.futures import ProcessPoolExecutor

    moving = _figure_runs(runs)[1]
    if not moving or not sys.platform.startswith("linux"):
        return
    key = (float(moving[0].setting("agent.gamma", 0.7)), ORACLE_THRESHOLDS)
    if key in _BESIDE or _kept(key):  # coming, or made by an earlier report of this code
        return
    pool = ProcessPoolExecutor(1, mp_context=mp.get_context("fork"))
    _BESIDE[key] = pool.submit(_curve, *key)
    pool.shutdown(wait=False)


def seller_oracle_curve(gamma: float = 0.7,
                        thresholds: tuple[float, ...] = ORACLE_THRESHOLDS,
                        progress: Progress | None = None
                        ) -> tuple[tuple[float, int, float], ...]:
    """``(m_th, prototypes, fraction of the DP best)`` for the exact Q* at ``gamma`` written
    into a tree (every grid point a corner) and merged at each threshold until nothing more
    merges: the fewest prototypes at which a policy that good is representable. Each point
    is computed once a process, and the curve once a version of the code: later reports
    read it from :mod:`mpq_cli.report.cache`. ``progress`` (the report's bar) is told of
    each point, since computing the curve is most of a small report's time (about 6 s)."""
    key = (float(gamma), tuple(thresholds))
    beside = _BESIDE.pop(key, None)
    if beside is not None and key not in _CURVES:
        try:
            _keep(key, beside.result())
        except Exception:  # noqa: BLE001 - the process failed (memory, a signal): here then
            pass
    if _kept(key):
        if progress is not None:
            for m_th in thresholds:
                progress.step(f"capacity_seller: the oracle at m_th = {m_th:,.0f}")
        return _CURVES[key]
    out = []
    for m_th in thresholds:
        if progress is not None:
            progress.step(f"capacity_seller: the oracle at m_th = {m_th:,.0f}")
        out.append(_oracle_point(gamma, m_th))
    _keep(key, tuple(out))
    return _CURVES[key]


def _figure_runs(runs: Sequence[Run]) -> tuple[list[Run], list[Run]]:
    """The capacity figure's seller runs with a fraction of the DP best, and of them the
    Moving Prototypes runs with a capacity (no figure without these)."""
    seller = [r for r in runs if r.env == "seller" and r.capacity_study
              and finite_number(r.eval.get("fraction_of_best")) is not None]
    return seller, [r for r in seller if r.approx == "moving" and _capacity(r) is not None]


def capacity_steps(runs: Sequence[Run]) -> int:
    """The steps :func:`capacity_figure` tells its ``progress`` of: the figure and the
    oracle's points, or none without the figure."""
    return 1 + len(ORACLE_THRESHOLDS) if _figure_runs(runs)[1] else 0


def capacity_figure(runs: Sequence[Run], out: Path, progress: Progress | None = None
                    ) -> Figure | None:
    """Seller: fraction of the DP best against the prototypes held, per sampling protocol
    (mean over seeds at each N, with its 95% interval), the explicit table's level on each
    protocol, and the oracle's curve; None without capacity runs on the seller.
    ``progress`` (the report's bar) counts the oracle's points."""
    seller, moving = _figure_runs(runs)
    capacities = {id(r): _capacity(r) or 0 for r in moving}
    if not moving:
        return None
    if progress is not None:
        progress.step("capacity_seller")
    with style():
        return _draw(seller, moving, capacities, Path(out), progress)


def _draw(seller: list[Run], moving: list[Run], capacities: dict[int, int], out: Path,
          progress: Progress | None) -> Figure:
    fig = new_figure(7.0, 4.5)
    ax = fig.add_subplot()
    plotted = Plotted()
    samplings = sorted({_sampling(r) for r in moving})
    ours = shades(method_colour("moving"), len(samplings))
    tables = shades(method_colour("table"), len(samplings))
    for k, sampling in enumerate(samplings):
        colour, style_k = ours[k], LINESTYLES[k % len(LINESTYLES)]
        xs, ys, los, his, lows, highs, seeds = [], [], [], [], [], [], []
        for n in sorted({capacities[id(r)] for r in moving if _sampling(r) == sampling}):
            g = [r for r in moving if _sampling(r) == sampling and capacities[id(r)] == n]
            values = eval_values(g, "fraction_of_best")
            m, lo, hi = mean_ci(values)
            xs.append(float(np.mean(_held(g))))
            ys.append(m)
            lows.append(lo)
            highs.append(hi)
            seeds.append(len(values))
            los.append(m - lo if math.isfinite(lo) else 0.0)
            his.append(hi - m if math.isfinite(hi) else 0.0)
        label = series_label("moving", [setting_words("sampling", sampling)])
        ax.errorbar(xs, ys, yerr=[los, his], color=colour, linestyle=style_k, marker="o",
                    label=plain(label), clip_on=False, zorder=3)
        plotted.add(label, "moving", xs, ys, lows, highs, seeds, colour=colour,
                    style=f"{style_k} with markers")
        table = eval_values([r for r in seller if r.approx == "table"
                             and _sampling(r) == sampling], "fraction_of_best")
        if table:
            m, lo, hi = mean_ci(table)
            label = series_label("table", [setting_words("sampling", sampling),
                                           "10,201 entries"], len(table))
            ax.axhline(m, color=tables[k], linestyle=style_k, linewidth=1, label=plain(label))
            plotted.add(label, "table", [math.nan], m, lo, hi, len(table), colour=tables[k],
                        style=f"{style_k} level")
    oracle = seller_oracle_curve(float(moving[0].setting("agent.gamma", 0.7)),
                                 progress=progress)
    label = "oracle: Q* merged at a threshold"
    ax.plot([p for _, p, _ in oracle], [f for _, _, f in oracle], color="black",
            linestyle=":", marker="s", label=label, clip_on=False, zorder=3)
    plotted.add(label, "oracle", [p for _, p, _ in oracle], [f for _, _, f in oracle],
                seeds=1, colour="black", style="dotted with squares",
                threshold=[t for t, _, _ in oracle])
    log_axis(ax, "x")
    suptitle(fig, "Seller: the greedy policy's quality against the prototypes held, Moving "
                  "Prototypes beside the explicit table and the oracle")
    ax.set_xlabel("prototypes held (mean over seeds)")
    ax.set_ylabel("fraction of the 300-step DP optimum")
    ax.set_ylim(bottom=0.0, top=1.02)
    ax.grid(True, which="major")
    ax.legend(loc="lower right")
    caption = ("The fraction of the DP optimum against the prototypes held, for each N of "
               "experiments/capacity.yaml (mean over seeds with its 95% bootstrap interval), "
               "beside the explicit table on the same protocol (horizontal lines) and the "
               "exact Q* merged at m_th = "
               f"{', '.join(f'{t:,.0f}' for t, _, _ in oracle)} dollars (dotted).")
    return save(fig, out, "capacity_seller", "Capacity — seller", caption, plotted)
