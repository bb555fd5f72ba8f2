"""The seller's tables: the thesis's Tables 4.1 and 4.2 (4.1.3-4.1.5), Table 4.2's claims,
the sampling protocols' sensitivity and the seller at 10-cent prices (4.1.6), rebuilt from
runs with the thesis's numbers in columns beside ours (made with :mod:`mpq_cli.report.kit`).

Which runs go where (``Run.experiment`` is ``summary.json``'s experiment label):

- Table 4.1: ``env == "seller"``, experiment ``table4_1`` or unlabelled, approx table,
  batch or moving; one row per sampling protocol (``protocol.sampling``) and approximator,
  each normalised by that protocol's explicit table, plus the DP optimum as a reference row.
- Table 4.2: seller batch runs labelled ``table4_2`` or ``table4_2_grid``; if no run has
  those labels, every seller batch run not labelled ``table4_1`` (unlabelled ones
  included). Grouped by protocol, stopping convention (``approx.min_samples``), batch size,
  extra iterations, experiences (and ``approx.leaf`` when not constant). The reference is
  the explicit-table seller runs on ``price_sweep`` under the directory, whatever their
  label, or every explicit-table seller run when none is on ``price_sweep``.
- Table 4.2's claims and the sensitivity table: Table 4.1's and Table 4.2's runs, by
  protocol.
- The 10-cent seller: seller runs labelled ``seller_10cent`` or ``seller_10cent_table``.
- A group whose seeds all give one value (a deterministic protocol) shows that value
  without an interval.
- The capacity study's runs (``Run.capacity_study``) go to its own tables only
  (:mod:`mpq_cli.report.capacity`).

A builder returns None when no run matches, and the report lists the table as "no runs".
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpq_cli import registry as R
from mpq_cli.protocols.seller import SAMPLINGS
from mpq_cli.report.kit import (
    CI_NOTE,
    METHOD,
    MISSING,
    TUNING_NOTE,
    Row,
    Table,
    counts_by,
    eval_values,
    field_values,
    frames,
    group_notes,
    method_cells,
    name_runs,
    plural,
    setting_cell,
    usable,
)
from mpq_cli.report.runs import CENT_EXPERIMENTS, Problem, Run, finite_number
from mpq_cli.report.stats import fmt_num

__all__ = ["DP_OPTIMUM_300", "SELLER_METHODS", "TABLE_4_2_LABELS", "TITLE", "seller_10cent_table",
           "sensitivity_table", "table_4_1", "table_4_2", "table_4_2_claims"]

SELLER_METHODS = ("table", "batch", "moving")
"""The methods of the thesis's Table 4.1, always listed (other registered approximators
follow, where they have runs)."""

DP_OPTIMUM_300 = 2_498_480.0
"""The seller's 300-step optimum from a competitor price of 100 by dynamic programming on
the known model (docs/decisions.md D18); the thesis reports no optimum."""

TITLE = {
    "table4_1": "Table 4.1 — seller: explicit table, batch and Moving Prototypes",
    "table4_2": "Table 4.2 — seller: batch size × extra iterations vs the explicit table",
    "sensitivity": "Seller sampling protocols — fraction of the DP best by method and protocol",
    "table4_2_claims": "Table 4.2's claims — true or false under each batch protocol",
    "seller_10cent": "Seller at 10-cent prices (thesis 4.1.6) — explicit table and Moving "
                     "Prototypes",
}
"""The seller tables' titles, by table name."""


# ------------------------------------------------------------------------------ Table 4.1
THESIS_4_1: dict[str, dict[str, Any]] = {
    "table": {"reward": 1.000, "profit": 2_423_355, "tuples": 10_202, "wall": MISSING},
    "batch": {"reward": 0.948, "profit": 2_297_100, "tuples": 11_975, "wall": "> 7 h"},
    "moving": {"reward": 1.000, "profit": 2_423_355, "tuples": 413, "wall": "10 min"},
}


_NO_THESIS: dict[str, Any] = {"reward": None, "profit": None, "tuples": None, "wall": MISSING}
"""Table 4.1's thesis columns for a method the thesis did not run."""


def _seller_4_1_runs(runs: Iterable[Run]) -> list[Run]:
    return [r for r in runs if r.env == "seller" and r.experiment in ("table4_1", None)
            and r.approx in R.APPROXES]


def _seller_methods(runs: Iterable[Run]) -> list[str]:
    """Table 4.1's methods: the thesis's, then every other registered approximator that
    has runs, in the registry's order."""
    present = {r.approx for r in runs}
    return [*SELLER_METHODS, *(a for a in R.APPROXES if a in present and a not in SELLER_METHODS)]


def _method_index(approx: str) -> int:
    methods = [*SELLER_METHODS, *(a for a in R.APPROXES if a not in SELLER_METHODS)]
    return methods.index(approx)


def _table_reference(runs: Sequence[Run]) -> float:
    """Mean profit of the explicit-table runs (NaN if none)."""
    vals = eval_values(runs, "profit")
    return float(sum(vals) / len(vals)) if vals else math.nan


def _sampling(r: Run) -> str:
    """The seller protocol's sampling a run used (``protocol.sampling``; uniform if unset)."""
    return str(r.setting("protocol.sampling", "uniform"))


def _by_sampling(runs: Sequence[Run]) -> dict[str, list[Run]]:
    """``runs`` grouped by sampling, in the protocol's order (others after, by name)."""
    names = {_sampling(r) for r in runs} or {"uniform"}
    order = sorted(names, key=lambda n: (SAMPLINGS.index(n) if n in SAMPLINGS
                                         else len(SAMPLINGS), n))
    return {n: [r for r in runs if _sampling(r) == n] for n in order}


def _exact(runs: Sequence[Run], key: str) -> bool:
    """Several runs and one value of eval ``key``: the protocol is deterministic there."""
    vals = eval_values(runs, key)
    return len(vals) > 1 and len(set(vals)) == 1


DETERMINISTIC_NOTE = (
    "A cell without an interval over several seeds is exact: every seed gave the same "
    "value (a deterministic protocol, such as price_sweep or grid for a learner that draws "
    "nothing), so one seed is the result and no interval of zero width is printed.")


def table_4_1(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """Table 4.1: seller, explicit table vs batch vs Moving Prototypes (thesis 4.1.3-4.1.5),
    for each sampling protocol the runs used; each protocol is normalised by its own
    explicit table."""
    title = TITLE["table4_1"]
    problems: list[Problem] = []
    chosen = usable(_seller_4_1_runs(runs), ["profit"], "Table 4.1", problems)
    if not chosen and not problems:
        return None
    protocols = _by_sampling(chosen)
    methods = _seller_methods(chosen)
    rows = []
    refs: dict[str, tuple[float, int]] = {}
    notes_groups: list[str] = []
    exact = False
    for proto, pruns in protocols.items():
        by = {a: [r for r in pruns if r.approx == a] for a in methods}
        ref = _table_reference(by["table"])
        refs[proto] = (ref, len(by["table"]))
        scale = 1.0 / ref if ref and math.isfinite(ref) else math.nan
        for a in methods:
            g, th = by[a], THESIS_4_1.get(a, _NO_THESIS)
            exact |= _exact(g, "profit")
            row = Row()
            row.put("protocol", proto, protocol=proto)
            method_cells(row, a, g)
            row.ci("profit", "profit", eval_values(g, "profit"), 0, plain_if_constant=True)
            row.ci("normalised reward", "normalised_reward", eval_values(g, "profit"), 3,
                   scale=scale, plain_if_constant=True)
            in_thesis = th["reward"] is not None
            row.put("normalised reward (thesis)",
                    f"{th['reward']:.3f}" if in_thesis else MISSING,
                    thesis_normalised_reward=th["reward"])
            row.ci("fraction of DP best", "fraction_of_best",
                   eval_values(g, "fraction_of_best"), 3, plain_if_constant=True)
            row.put("fraction of DP best (thesis, derived)",
                    f"{th['profit'] / DP_OPTIMUM_300:.3f}" if in_thesis else MISSING,
                    thesis_fraction_of_best=th["profit"] / DP_OPTIMUM_300 if in_thesis
                    else None)
            row.ci("max tuples", "tuples_max", field_values(g, "tuples_max"), 0,
                   plain_if_constant=True)
            row.put("max tuples (thesis)", fmt_num(th["tuples"], 0) if in_thesis else MISSING,
                    thesis_tuples=th["tuples"])
            # the numbers a learner's statistics held at most (Moving Prototypes only)
            row.ci("max statistics", "statistics_max", field_values(g, "statistics_max"), 0,
                   plain_if_constant=True)
            row.ci("experiences", "experiences", field_values(g, "experiences"), 0,
                   plain_if_constant=True)
            row.ci("wall time (s)", "wall_time_s", field_values(g, "wall_time_s"), 2)
            row.put("wall time (thesis)", th["wall"], thesis_wall_time=th["wall"])
            rows.append(row)
            label = METHOD[a] if len(protocols) == 1 else f"{proto}, {METHOD[a]}"
            notes_groups += group_notes(label, g)
    best = eval_values(chosen, "best_profit")
    normed = {p: v for p, v in refs.items() if math.isfinite(v[0]) and v[0]}
    if best:
        ref = next(iter(normed.values()))[0] if normed else math.nan
        scale = 1.0 / ref if math.isfinite(ref) else math.nan
        row = Row()
        row.put("protocol", "any", protocol="any")
        row.put("method", "DP optimum (300 steps)", method="dp_optimum")
        row.put("tuning", MISSING, tuning=None)
        row.put("seeds", str(len(best)), n_runs=len(best))
        row.ci("profit", "profit", best, 0, plain_if_constant=True)
        row.ci("normalised reward", "normalised_reward", best, 3, scale=scale,
               plain_if_constant=True)
        row.put("normalised reward (thesis)", MISSING, thesis_normalised_reward=None)
        row.put("fraction of DP best", "1.000", fraction_of_best_mean=1.0,
                fraction_of_best_low=math.nan, fraction_of_best_high=math.nan)
        row.put("fraction of DP best (thesis, derived)", "1.000", thesis_fraction_of_best=1.0)
        row.ci("max tuples", "tuples_max", [], 0)
        row.put("max tuples (thesis)", MISSING, thesis_tuples=None)
        row.ci("max statistics", "statistics_max", [], 0)
        row.ci("experiences", "experiences", [], 0)
        row.ci("wall time (s)", "wall_time_s", [], 2)
        row.put("wall time (thesis)", MISSING, thesis_wall_time=None)
        rows.append(row)
    frame, data = frames(rows)
    counts = "; ".join(
        f"{proto}: " + ", ".join(f"{METHOD[a]} {sum(r.approx == a for r in pr)}"
                                 for a in methods)
        for proto, pr in protocols.items())
    notes = [
        f"Runs: seller runs labelled table4_1 or unlabelled, by protocol.sampling — {counts}.",
        f"Numbers are {CI_NOTE}.",
        TUNING_NOTE,
    ]
    if normed:
        each = "; ".join(f"{p}: {fmt_num(ref, 0)} over {plural(n, 'run')}"
                         for p, (ref, n) in normed.items())
        notes.append(
            "Normalised reward: a method's profit over the mean profit of the explicit-table "
            f"runs of the same protocol ({each}), so the table is 1.000; the interval is the "
            "bootstrap over that method's per-seed profits divided by the same mean (the "
            "table's own spread is not propagated). The DP optimum's row is normalised by the "
            f"first protocol's table ({next(iter(normed))}).")
    lacking = [p for p in refs if p not in normed]
    if lacking:
        notes.append(f"No explicit-table runs for {', '.join(lacking)}: there is nothing to "
                     "normalise by, so the normalised-reward column is empty there.")
    if exact:
        notes.append(DETERMINISTIC_NOTE)
    notes += [
        "Fraction of DP best: eval.fraction_of_best, the greedy policy's 300-step profit "
        "over the optimum found by dynamic programming on the known model. The thesis "
        "reports no optimum; its column is derived: the thesis's profits ($2,423,355 for "
        f"table and Moving Prototypes, $2,297,100 for batch) over {fmt_num(DP_OPTIMUM_300, 0)}"
        ", docs/decisions.md D18.",
        "DP optimum: eval.best_profit of the runs (one value per seller model), over the "
        "table's mean profit.",
        "Thesis tuples: one learning experience plus the prototypes held (10,201 table "
        "entries; 412 Moving Prototypes; 10,201 batch experiences + 209 + 1,565 tree nodes). "
        "Thesis wall times are its own machine's (Moving Prototypes 10 minutes, batch more "
        "than 7 hours) and not comparable with ours.",
    ]
    notes += notes_groups
    return Table("table4_1", title, frame, data, notes, chosen, problems, left_columns=2)


# ------------------------------------------------------------------------------ Table 4.2
CONVENTION = {2: "thesis main (min_samples=2)", 6: "Sridharan-Tesauro (min_samples=6)"}
SIX_TIMES_EXTRA = (5, 6)
"""The thesis's "more than 6 times the number of learning experiences" run (4.1.5) gives no
extra iterations: batches of 10,201 with 5 or 6 extra iterations (6-7 batches, about 6 x
Moving Prototypes' 10,800 experiences; experiments/table4_2.yaml runs 5) stand for it."""


@dataclass(frozen=True)
class _Thesis42:
    min_samples: int
    batch_size: int
    extra: int | None
    """None: the "6x the experiences" run (extra iterations not given)."""
    worse: float
    against: str

    def matches(self, ms: int, bs: int, extra: int, leaf: str) -> bool:
        if (ms, bs, leaf) != (self.min_samples, self.batch_size, "constant"):
            return False
        return extra in SIX_TIMES_EXTRA if self.extra is None else extra == self.extra


THESIS_4_2 = (
    _Thesis42(6, 441, 46, 32.1, "explicit table"),
    _Thesis42(6, 2601, 10, 16.4, "explicit table"),
    _Thesis42(6, 10201, 10, 7.7, "explicit table"),
    _Thesis42(2, 10201, 0, 5.2, "Moving Prototypes †"),
    _Thesis42(2, 2601, 10, 3.0, "Moving Prototypes †"),
    _Thesis42(2, 441, 40, 13.2, "Moving Prototypes †"),
    _Thesis42(2, 10201, None, 0.9, "Moving Prototypes †"),
)


def _convention(ms: int, leaf: str) -> str:
    label = CONVENTION.get(ms, f"min_samples={ms}")
    return label if leaf == "constant" else f"{label}, leaf={leaf}"


def _int_setting(r: Run, key: str, default: int) -> int:
    v = finite_number(r.setting(key))
    return default if v is None else int(v)


def table_4_2(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """Table 4.2: the batch method's batch size x extra iterations against the explicit
    table, both stopping conventions (thesis 4.1.5)."""
    title = TITLE["table4_2"]
    seller = [r for r in runs if r.env == "seller" and not r.capacity_study]
    labelled = _table_4_2_runs(runs)
    fallback = not labelled
    picked = labelled or [r for r in seller if r.approx == "batch"
                          and r.experiment != "table4_1"]
    problems: list[Problem] = []
    chosen = usable(picked, ["profit"], "Table 4.2", problems)
    if not chosen and not problems:
        return None
    tables = [r for r in seller
              if r.approx == "table" and finite_number(r.eval.get("profit")) is not None]
    # the thesis's table is the one on price_sweep (D43); without such runs, every table run
    swept = [r for r in tables if _sampling(r) == "price_sweep"]
    tables = swept or tables
    ref = _table_reference(tables)
    have_ref = math.isfinite(ref) and ref != 0
    samplings = list(_by_sampling(chosen))

    groups: dict[tuple[str, int, str, int, int, float], list[Run]] = {}
    for r in chosen:
        key = (_sampling(r), _int_setting(r, "approx.min_samples", 2),
               str(r.setting("approx.leaf", "constant")),
               _int_setting(r, "approx.batch_size", 10201),
               _int_setting(r, "approx.extra_iterations", 0), float(r.summary["experiences"]))
        groups.setdefault(key, []).append(r)

    def order(proto: str, ms: int, leaf: str, bs: float, extra: float,
              exp: float) -> tuple[Any, ...]:
        return (samplings.index(proto) if proto in samplings else len(samplings),
                {2: 0, 6: 1}.get(ms, 2), ms, leaf != "constant", leaf, bs, extra, exp)

    entries: list[tuple[tuple[Any, ...], Row]] = []
    used: set[_Thesis42] = set()
    notes_groups: list[str] = []
    exact = False
    for (proto, ms, leaf, bs, extra, exp), g in groups.items():
        th = next((t for t in THESIS_4_2 if t.matches(ms, bs, extra, leaf)), None)
        if th is not None:
            used.add(th)
        exact |= _exact(g, "profit")
        row = Row()
        label = _convention(ms, leaf)
        row.put("protocol", proto, protocol=proto)
        row.put("stopping convention", label, convention=label, min_samples=ms, leaf=leaf)
        row.put("batch size", fmt_num(bs, 0), batch_size=bs)
        row.put("extra iterations", str(extra), extra_iterations=extra)
        row.put("experiences", fmt_num(exp, 0), experiences=exp)
        _fill_4_2(row, g, ref if have_ref else math.nan, th)
        entries.append((order(proto, ms, leaf, bs, extra, exp), row))
        where = "" if len(samplings) == 1 else f"{proto}, "
        notes_groups += group_notes(f"{where}{label} {bs}×{extra}", g,
                                    skip=("agent.experiences",))
    for th in THESIS_4_2:
        if th in used:
            continue
        row = Row()
        label = _convention(th.min_samples, "constant")
        row.put("protocol", MISSING, protocol=None)
        row.put("stopping convention", label, convention=label, min_samples=th.min_samples,
                leaf="constant")
        row.put("batch size", fmt_num(th.batch_size, 0), batch_size=th.batch_size)
        row.put("extra iterations", "5-6 (not given)" if th.extra is None else str(th.extra),
                extra_iterations=th.extra)
        row.put("experiences", "> 6 × 10,800" if th.extra is None else MISSING,
                experiences=None)
        _fill_4_2(row, [], math.nan, th)
        extra_key = math.inf if th.extra is None else th.extra
        # a thesis row no run reproduces sits among the first protocol's rows
        entries.append((order(samplings[0], th.min_samples, "constant", th.batch_size,
                              extra_key, math.inf), row))
    entries.sort(key=lambda e: e[0])
    frame, data = frames([row for _, row in entries])

    if labelled:
        which = f"seller batch runs labelled table4_2 or table4_2_grid ({len(chosen)})"
    else:
        which = (f"no run is labelled table4_2, so every seller batch run not labelled "
                 f"table4_1, unlabelled ones included ({len(chosen)})")
    notes = [f"Runs: {which}.", f"Numbers are {CI_NOTE}."]
    listed: dict[str, list[str]] = {}
    if have_ref:
        seeds = sorted({r.seed for r in tables})
        paths = (f"seeds {', '.join(map(str, seeds))}; "
                 + name_runs(tables, root, "table4_2", "reference_runs", listed))
        which_t = ("on price_sweep, the order that gives the thesis's table (D43)" if swept
                   else "(any label; none on price_sweep)")
        notes.append(
            f"% worse = 100 × (1 − profit / T), T = {fmt_num(ref, 0)}, the mean profit of "
            f"the {plural(len(tables), 'explicit-table seller run')} under the directory "
            f"{which_t}: "
            f"{paths}. The interval is the bootstrap over the group's per-seed profits with T "
            f"held fixed; a negative value is better than the table. Every batch protocol is "
            f"measured against that one T.")
    else:
        notes.append("No explicit-table seller run under the directory: there is no "
                     "reference, so the % worse column is empty.")
    notes += [
        "† The thesis's text (4.1.5) measures these main-convention variants against Moving "
        "Prototypes, whose policy equalled the explicit table's (Table 4.1: 1.000), so its "
        "figures read as % worse than the table too. 10201×0 is Table 4.1's batch run (0.948 "
        "of the table); the 0.9% run processed more than 6 times Moving Prototypes' 10,800 "
        "experiences, its extra iterations not given: our 10201×5 and 10201×6 runs stand "
        "for it.",
        "Rows with 0 seeds are thesis configurations no run here reproduces.",
    ]
    if fallback and any(r.experiment is None for r in chosen):
        notes.append("Unlabelled batch runs are also Table 4.1's batch row.")
    if exact:
        notes.append(DETERMINISTIC_NOTE)
    notes += notes_groups
    return Table("table4_2", title, frame, data, notes, chosen, problems, left_columns=2,
                 listed=listed)


def _fill_4_2(row: Row, g: Sequence[Run], ref: float, th: _Thesis42 | None) -> None:
    row.put("seeds", str(len(g)), n_runs=len(g))
    scale = -100.0 / ref if math.isfinite(ref) else math.nan
    row.ci("% worse than table", "pct_worse", eval_values(g, "profit"), 1, scale=scale,
           shift=100.0, plain_if_constant=True)
    if th is None:
        row.put("thesis % worse", MISSING, thesis_pct_worse=None)
        row.put("thesis measured against", MISSING, thesis_against=None)
    else:
        row.put("thesis % worse", f"{th.worse:.1f}", thesis_pct_worse=th.worse)
        row.put("thesis measured against", th.against, thesis_against=th.against.rstrip(" †"))
    row.ci("fraction of DP best", "fraction_of_best", eval_values(g, "fraction_of_best"), 3,
           plain_if_constant=True)
    row.ci("max tuples", "tuples_max", field_values(g, "tuples_max"), 0, plain_if_constant=True)
    row.ci("wall time (s)", "wall_time_s", field_values(g, "wall_time_s"), 2)


# ------------------------------------------------------------------------------ 4.2's claims
ORDER_SETTINGS = tuple((t.batch_size, t.extra) for t in THESIS_4_2
                       if t.min_samples == 6 and t.extra is not None)
"""Table 4.2's rows (its Sridharan-Tesauro settings): smaller batches with more extra
iterations, thesis order worst first."""


def _mean_fraction(runs: Sequence[Run]) -> float | None:
    vals = eval_values(runs, "fraction_of_best")
    return float(np.mean(vals)) if vals else None


def _verdict(holds: bool | None) -> str:
    return MISSING if holds is None else "true" if holds else "false"


def table_4_2_claims(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """Table 4.2's three qualitative claims (thesis 4.1.5), each judged true or false under
    every batch protocol from the groups' mean fractions of the DP best."""
    title = TITLE["table4_2_claims"]
    problems: list[Problem] = []
    batch = usable(_table_4_2_runs(runs), ["fraction_of_best"], "Table 4.2's claims",
                   problems)
    if not batch and not problems:
        return None
    moving = [r for r in _seller_4_1_runs(runs) if r.approx == "moving"
              and finite_number(r.eval.get("fraction_of_best")) is not None]

    def group(rs: Sequence[Run], ms: int, bs: int, extra: int) -> list[Run]:
        return [r for r in rs if (_int_setting(r, "approx.min_samples", 2),
                                  _int_setting(r, "approx.batch_size", 10201),
                                  _int_setting(r, "approx.extra_iterations", 0)) == (ms, bs, extra)]

    rows = []
    for proto, pruns in _by_sampling(batch).items():
        for ms in (6, 2):
            means = [_mean_fraction(group(pruns, ms, bs, ex)) for bs, ex in ORDER_SETTINGS]
            known = [m for m in means if m is not None]
            holds = (all(a < b for a, b in zip(known, known[1:], strict=False))
                     if len(known) == len(means) else None)
            row = Row()
            row.put("protocol", proto, protocol=proto)
            row.put("claim", f"441×46 < 2,601×10 < 10,201×10 (min_samples {ms})",
                    claim=f"order_min_samples_{ms}")
            row.put("holds", _verdict(holds), holds=holds)
            row.put("numbers", " / ".join(fmt_num(m, 3) for m in means) if known else MISSING,
                    numbers=[m for m in means])
            rows.append(row)
        settings = sorted({(_int_setting(r, "approx.batch_size", 10201),
                            _int_setting(r, "approx.extra_iterations", 0)) for r in pruns})
        pairs: list[tuple[int, int, float, float]] = []
        for bs, ex in settings:
            six = _mean_fraction(group(pruns, 6, bs, ex))
            two = _mean_fraction(group(pruns, 2, bs, ex))
            if six is not None and two is not None:
                pairs.append((bs, ex, six, two))
        below = all(six < two for _, _, six, two in pairs) if pairs else None
        row = Row()
        row.put("protocol", proto, protocol=proto)
        row.put("claim", "min_samples 6 below min_samples 2 for each batch setting",
                claim="stopping_rule")
        row.put("holds", _verdict(below), holds=below)
        row.put("numbers", "; ".join(f"{fmt_num(bs, 0)}×{ex}: {fmt_num(a, 3)} vs {fmt_num(b, 3)}"
                                     for bs, ex, a, b in pairs) or MISSING,
                numbers=[(bs, ex, a, b) for bs, ex, a, b in pairs])
        rows.append(row)
        same = [r for r in moving if _sampling(r) == proto]
        against, mp = (proto, same) if same else ("uniform", [r for r in moving
                                                              if _sampling(r) == "uniform"])
        mp_mean = _mean_fraction(mp)
        best = max((m for bs, ex in settings for ms in (2, 6)
                    if (m := _mean_fraction(group(pruns, ms, bs, ex))) is not None),
                   default=None)
        holds = None if mp_mean is None or best is None else best < mp_mean
        row = Row()
        row.put("protocol", proto, protocol=proto)
        row.put("claim", f"every batch setting below Moving Prototypes ({against})",
                claim="below_moving")
        row.put("holds", _verdict(holds), holds=holds)
        row.put("numbers", MISSING if holds is None else
                f"best batch {fmt_num(best, 3)} vs Moving Prototypes {fmt_num(mp_mean, 3)}",
                numbers=[best, mp_mean])
        rows.append(row)
    frame, data = frames(rows)
    notes = [
        "Claims from the thesis's 4.1.5 and Table 4.2, judged on the mean fraction of the DP "
        "best of each group of Table 4.2's runs (labelled table4_2 or table4_2_grid) under "
        "each batch protocol. — where a group the claim needs did not run.",
        "Moving Prototypes has no runs under the grid protocols (it learns on-line); there "
        "the batch learner is held to Moving Prototypes' uniform runs of Table 4.1.",
    ]
    return Table("table4_2_claims", title, frame, data, notes, batch, problems, left_columns=3)


# ------------------------------------------------------------------------------ sensitivity
TABLE_4_2_LABELS = tuple(experiment for experiment, _, _ in R.env_spec("seller").figures.apart)
"""The experiment labels of Table 4.2's batch runs (uniform batches, grid batches): the
experiments the seller's registry entry draws apart."""


def _table_4_2_runs(runs: Sequence[Run]) -> list[Run]:
    return [r for r in runs if r.env == "seller" and r.approx == "batch"
            and r.experiment in TABLE_4_2_LABELS and not r.capacity_study]


def _setting_label(r: Run) -> tuple[tuple[Any, ...], str]:
    """(order, label) of a Table 4.2 run's batch setting."""
    ms = _int_setting(r, "approx.min_samples", 2)
    bs = _int_setting(r, "approx.batch_size", 10201)
    extra = _int_setting(r, "approx.extra_iterations", 0)
    return ((1, ms, bs, extra), f"batch {fmt_num(bs, 0)} × {extra}, min_samples {ms}")


def sensitivity_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """Method x sampling protocol -> fraction of the DP best: Table 4.1's methods and Table
    4.2's batch settings, each under every protocol it ran with."""
    title = TITLE["sensitivity"]
    problems: list[Problem] = []
    picked = _seller_4_1_runs(runs) + _table_4_2_runs(runs)
    chosen = usable(picked, ["fraction_of_best"], "Sensitivity", problems)
    if not {_sampling(r) for r in chosen} - {"uniform"} and not problems:
        return None  # one protocol: Table 4.1 says it all
    protocols = list(_by_sampling(chosen))
    groups: dict[str, tuple[tuple[Any, ...], list[Run]]] = {}
    for r in chosen:
        if r.experiment in TABLE_4_2_LABELS:
            order, label = _setting_label(r)
        else:
            order, label = (0, _method_index(r.approx)), METHOD[r.approx]
        groups.setdefault(label, (order, []))[1].append(r)
    rows = []
    exact = False
    for label, (_, g) in sorted(groups.items(), key=lambda kv: kv[1][0]):
        row = Row()
        row.put("method", label, method=label)
        for proto in protocols:
            pg = [r for r in g if _sampling(r) == proto]
            exact |= _exact(pg, "fraction_of_best")
            row.ci(proto, proto, eval_values(pg, "fraction_of_best"), 3,
                   plain_if_constant=True)
            row.raw[f"{proto}_n_runs"] = len(pg)
        rows.append(row)
    frame, data = frames(rows)
    for proto in protocols:  # whole numbers, also where a method never ran the protocol
        data[f"{proto}_n_runs"] = data[f"{proto}_n_runs"].astype("Int64")
    notes = [
        "Runs: Table 4.1's seller runs (labelled table4_1 or unlabelled) and Table 4.2's "
        f"batch runs (table4_2, table4_2_grid), {len(chosen)} in all, by protocol.sampling.",
        f"Cells: eval.fraction_of_best, the greedy policy's 300-step profit over the DP "
        f"optimum; {CI_NOTE}. — where a method did not run under a protocol.",
    ]
    if exact:
        notes.append(DETERMINISTIC_NOTE)
    return Table("sensitivity", title, frame, data, notes, chosen, problems)


# ------------------------------------------------------------------------------ 10 cents
def seller_10cent_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """The seller at 10-cent prices (thesis 4.1.6: 1,001 prices, so 1,002,001 table
    entries): the explicit table beside Moving Prototypes with its capacity, on the same
    seeds and experiences (experiments/seller_10cent.yaml and seller_10cent_table.yaml)."""
    title = TITLE["seller_10cent"]
    problems: list[Problem] = []
    chosen = usable([r for r in runs if r.env == "seller" and r.experiment in CENT_EXPERIMENTS],
                    ["fraction_of_best"], "10-cent seller", problems)
    if not chosen and not problems:
        return None
    groups: dict[str, list[Run]] = {}
    for r in chosen:
        groups.setdefault(r.approx, []).append(r)
    ref = _table_reference(groups.get("table", []))
    scale = 1.0 / ref if ref and math.isfinite(ref) else math.nan
    rows, notes_groups = [], []
    for approx in sorted(groups, key=_method_index):
        g = groups[approx]
        row = Row()
        method_cells(row, approx, g)
        setting_cell(row, "capacity N", g, "approx.capacity", "capacity")
        fr = eval_values(g, "fraction_of_best")
        row.ci("fraction of DP best", "fraction_of_best", fr, 3, plain_if_constant=True)
        row.put("lowest seed", fmt_num(min(fr), 3) if fr else MISSING,
                fraction_of_best_min=min(fr) if fr else None)
        row.ci("normalised reward", "normalised_reward", eval_values(g, "profit"), 3,
               scale=scale, plain_if_constant=True)
        row.ci("max tuples", "tuples_max", field_values(g, "tuples_max"), 0,
               plain_if_constant=True)
        row.ci("experiences", "experiences", field_values(g, "experiences"), 0,
               plain_if_constant=True)
        row.ci("wall time (s)", "wall_time_s", field_values(g, "wall_time_s"), 2)
        rows.append(row)
        notes_groups += group_notes(METHOD.get(approx, approx), g)
    frame, data = frames(rows)
    notes = [
        f"Runs: seller runs labelled {' or '.join(CENT_EXPERIMENTS)} — "
        f"{counts_by(chosen, lambda r: METHOD.get(r.approx, r.approx))}.",
        f"Numbers are {CI_NOTE}.",
        TUNING_NOTE,
        "Fraction of DP best: the greedy policy's 300-step profit over the optimum by dynamic "
        "programming on the 10-cent model; normalised reward: over the explicit table's mean "
        "profit on the same runs. The thesis (4.1.6) argues the table would need 1,002,001 "
        "entries here and reports no run; these are ours.",
    ]
    notes += notes_groups
    return Table("seller_10cent", title, frame, data, notes, chosen, problems)

