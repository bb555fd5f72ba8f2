"""The report's figures (README "Reproducing the thesis", docs/decisions.md D32 and D67),
each written as ``<out>/<name>.png`` (150 dpi), ``<out>/<name>.svg`` and ``<out>/<name>.csv``
(exactly what it draws, :class:`~mpq_cli.report.kit.Plotted`), in the report's one style
(:func:`~mpq_cli.report.kit.style`).

Runs are grouped into *problems*: the environment, split by the settings its registry entry
names (``FigureSpec.split_by``: the pendulum's ``env.preset``, a gymnasium ``env.id``),
with the experiments it draws apart (Table 4.2's) in groups of their own; the group's slug
ends every figure name
(``seller``, ``pendulum_big``, ``worm``, ``gym_CartPole-v1``). Within a group, runs are
pooled into one *series* per approximator and configuration: runs whose ``approx``, ``env``
and ``agent`` sections (budget aside) agree, so a sweep over, say, ``approx.batch_size`` gives
one series per batch size, labelled in words by the settings that differ. Each method keeps
its registered colour; its series take shades of it and line styles in turn; the settings
``FigureSpec.panel_by`` names (the seller's sampling protocol) get a panel each.

``learning_curves_<group>``
    the env's headline evaluation (seller ``fraction_of_best``, pendulum ``balance_steps``,
    worm ``speed``, gridworld and gym ``return``) against learning experiences, from
    ``summary.json``'s ``history``: mean over seeds and a 95% confidence band (the tables'
    percentile bootstrap of the mean over the seeds at each x; no band from fewer than
    :data:`MIN_BAND_SEEDS` seeds). A seed whose run ended earlier (a pendulum run stops when
    solved) carries its last evaluation forward to the longest run's end; before its first
    evaluation a seed does not count. A series evaluated once per seed (a batch tree) is a
    marker with its interval; series whose budget lies :data:`FAR_BUDGET` times beyond the
    others' (LSPI's samples) are drawn in a panel of their own; a curve identical to one
    drawn before it is dashed over it and says so.
``tuples_<group>``
    tuples held (``/approx/stats`` ``tuples``) against experiences, one line per run, for at
    most :data:`MAX_MCAP_RUNS` runs (the lowest seeds) of each series.
``q_function_<group>``
    thesis figure 3.8 for the Moving Prototypes run with the lowest seed: Q reconstructed from
    its first, middle and last ``/approx/snapshot`` (:mod:`mpq_cli.report.snapshot`), the
    leaf boxes outlined and the prototypes dotted, every panel on one colour scale (the
    seller's beside its true Q*), the axes in words with their units (``FigureSpec.dims``,
    ``value_label``). A 2-D domain (seller: competitor price x own price) is drawn as it
    is; a domain with two state dimensions and actions (pendulum: angle x velocity x force)
    shows the max over the actions on the state plane, with the leaf boxes and prototypes
    projected onto it. Other domains get no heat map.
``trajectories_<group>``
    worm only: the x/y paths of the final ``/eval`` message's ``trajectories`` ("x",
    "minus_x", "circle"), one panel per task, the lowest-seed run of each series.

Reading never executes anything: ``summary.json``/``config.yaml`` come parsed from
:mod:`mpq_cli.report.runs`, MCAP messages are JSON, and labels taken from configs are drawn as
plain text (no mathtext). A missing or unreadable ``run.mcap``, or one without the messages a
figure needs, is a :class:`~mpq_cli.report.runs.Problem` naming the run and the figures it was
left out of; the heat map and the trajectories then fall back to the next-lowest seed. A figure
without data is not written.

Matplotlib is driven through :class:`matplotlib.figure.Figure` only (no pyplot, no global
backend state), so figures can be made from any thread.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpq_cli import registry as R
from mpq_cli.log import TOPIC_EVAL, TOPIC_SNAPSHOT, TOPIC_STATS, read_messages
from mpq_cli.report.kit import (
    LEGEND_CHAR_INCHES,
    LEGEND_ROW_INCHES,
    LINESTYLES,
    Figure,
    Plotted,
    legend,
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
    thousands,
)
from mpq_cli.report.progress import Progress
from mpq_cli.report.runs import Problem, Run, finite_number, flat_settings
from mpq_cli.report.snapshot import SnapshotQ, plane_axes, q_from_snapshot
from mpq_cli.report.stats import mean_ci, mean_ci_columns

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure as MplFigure

__all__ = ["FAR_BUDGET", "HEADLINE", "LARGER_BUDGET", "MAX_MCAP_RUNS", "far_series",
           "group_figures", "group_of", "group_steps", "mean_curve"]

HEADLINE = {name: spec.headline for name, spec in R.ENVS.items()}
"""The evaluation each env's learning curve shows (its registered headline)."""

MAX_MCAP_RUNS = 5
"""Most runs per series whose ``run.mcap`` is read for one figure (the lowest seeds)."""

TRAJECTORY_TASKS = ("x", "minus_x", "circle")
_TASK_TITLES = {"x": "swim along +x", "minus_x": "swim along -x", "circle": "swim in a circle"}

_APPROX_ORDER = tuple(R.APPROXES)


# ----------------------------------------------------------------------------- statistics
MIN_BAND_SEEDS = 3
"""Fewest seeds a band is drawn from: with two, a bootstrap interval is only their range."""


@dataclass
class Curve:
    """A series' mean curve: at each ``x``, the mean of the seeds' values, the 95% band
    (``lo``, ``hi``: NaN with fewer than :data:`MIN_BAND_SEEDS` seeds) and ``n``, the seeds
    counted."""

    x: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n: np.ndarray


def mean_curve(series: Sequence[Sequence[tuple[float, float]]]) -> Curve:
    """Mean and 95% interval over ``series`` (one ``[(x, y), ...]`` per seed) at every x any
    of them has: the tables' percentile bootstrap of the mean (:mod:`mpq_cli.report.stats`),
    so a band stays within the values' range. Each seed counts from its first x on, with its
    latest value (carried forward past its last x to the longest run's end)."""
    parts = [sorted((float(x), float(y)) for x, y in s) for s in series if len(s)]
    if not parts:
        empty = np.zeros(0)
        return Curve(empty, empty, empty, empty, np.zeros(0, dtype=np.int64))
    xs = np.unique(np.concatenate([[p[0] for p in s] for s in parts]))
    table = np.full((len(parts), len(xs)), np.nan)
    for row, s in zip(table, parts, strict=True):
        sx = np.array([p[0] for p in s])
        sy = np.array([p[1] for p in s])
        k = np.searchsorted(sx, xs, side="right") - 1  # the latest evaluation at or before x
        ok = k >= 0
        row[ok] = sy[k[ok]]
    present = ~np.isnan(table)
    n = present.sum(axis=0)
    mean, lo, hi = (np.full(len(xs), np.nan) for _ in range(3))
    # the x's with the same seeds present share one bootstrap call (mean_ci_columns)
    masks, which = np.unique(present.T, axis=0, return_inverse=True)
    for g, mask in enumerate(masks):
        cols = np.flatnonzero(which.reshape(-1) == g)
        m, low, high = mean_ci_columns(table[np.ix_(mask, cols)])
        mean[cols] = m
        if mask.sum() >= MIN_BAND_SEEDS:
            lo[cols], hi[cols] = low, high
    return Curve(xs, mean, lo, hi, n.astype(np.int64))


# ------------------------------------------------------------------------------------ runs
def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("._") or "x"


def _figure_spec(env: str) -> R.FigureSpec:
    """What the registry says of ``env``'s figures (nothing special for an env it lacks)."""
    spec = R.ENVS.get(env)
    return spec.figures if spec is not None else R.FigureSpec()


def group_of(run: Run) -> tuple[str, str]:
    """(slug, title) of the problem a run belongs to (its figures' group, and the "Other
    problems" table's row): its env, split by the settings its
    registry entry names (``FigureSpec.split_by``); experiments it draws apart (Table 4.2's
    batch variants) get their own figures."""
    env = run.env
    spec = _figure_spec(env)
    for experiment, slug, title in spec.apart:
        if run.experiment == experiment:
            return slug, title
    for key in spec.split_by:
        value = run.setting(key)
        if value is not None:
            return f"{_slug(env)}_{_slug(str(value))}", f"{env} ({value})"
    return _slug(env), env


def _reference_value(ref: R.Reference, series: list[Series]) -> float | None:
    """Where ``ref``'s line goes for these series: its value, or the one value its setting
    has in every run (None when they differ, or it is no number)."""
    if ref.setting is None:
        return ref.value
    values = {r.setting(ref.setting) for s in series for r in s.runs}
    if len(values) == 1 and isinstance(v := values.pop(), int | float):
        return float(v)
    return None


def _section(run: Run, name: str, drop: Iterable[str] = ()) -> Any:
    sec = run.setting(name)
    if isinstance(sec, dict):
        sec = {k: v for k, v in sec.items() if k not in set(drop)}
    return sec


def _variant_key(run: Run) -> tuple[str, str]:
    sections = {"approx": _section(run, "approx"), "env": _section(run, "env"),
                "agent": _section(run, "agent", ("experiences",)),
                "protocol": _section(run, "protocol", ("experiences",))}
    return run.approx, json.dumps(sections, sort_keys=True, default=str)


@dataclass
class Series:
    """The runs of one approximator and configuration in a group, lowest seed first, with
    the colour and line style it has in every figure of the group, and the panel it is drawn
    in (``FigureSpec.panel_by``'s settings in words; "" where the figure has one panel)."""

    approx: str
    label: str
    """In words, without its seeds: "Moving Prototypes · batch size 100"."""
    runs: list[Run]
    colour: Any = "tab:blue"
    linestyle: str = "-"
    panel: str = ""

    def labelled(self, seeds: int | None) -> str:
        if seeds is None:
            return plain(self.label)
        return plain(f"{self.label} ({seeds} seed{'s' if seeds != 1 else ''})")


def _approx_rank(name: str) -> tuple[int, str]:
    return (_APPROX_ORDER.index(name) if name in _APPROX_ORDER else len(_APPROX_ORDER), name)


def _words(key: str, text: str | None) -> str:
    """A flat setting (JSON text, :func:`flat_settings`) in words."""
    try:
        value = json.loads(text) if text is not None else None
    except ValueError:
        value = text
    return setting_words(key, value)


def _series(runs: list[Run], panel_by: Sequence[str] = ()) -> list[Series]:
    """The group's runs pooled by approximator and configuration, labelled in words by the
    settings that differ, and split into panels by ``panel_by``'s. Each method keeps its
    colour; its configurations take shades of it and line styles in turn (the same in every
    panel), so no two series of a figure look alike."""
    by_key: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        by_key.setdefault(_variant_key(r), []).append(r)
    out: list[Series] = []
    methods = sorted({k[0] for k in by_key}, key=_approx_rank)
    for approx in methods:
        keys = sorted(k for k in by_key if k[0] == approx)
        flats = [flat_settings(json.loads(k[1])) for k in keys]
        names = sorted(set().union(*flats))
        differ = [n for n in names if len({f.get(n) for f in flats}) > 1]
        shown = [n for n in differ if n not in panel_by]
        # one method in the figure: its title names it, the labels say what differs
        labels = [" · ".join(_words(n, f.get(n)) for n in shown)
                  if len(methods) == 1 and shown
                  else series_label(approx, [_words(n, f.get(n)) for n in shown])
                  for f in flats]
        distinct = list(dict.fromkeys(labels))
        colours = shades(method_colour(approx), len(distinct))
        for key, flat, label in zip(keys, flats, labels, strict=True):
            j = distinct.index(label)
            if len(label) > LABEL_CHARS:
                label = label[:LABEL_CHARS - 3] + "..."
            panel = ", ".join(_words(n, flat.get(n)) for n in panel_by if n in flat)
            members = sorted(by_key[key], key=lambda r: (r.seed, str(r.path)))
            out.append(Series(approx, label, members, colours[j],
                              LINESTYLES[j % len(LINESTYLES)], panel))
    return out


class _Logs:
    """Reads runs' MCAP topics once each and collects why a run could not be used."""

    def __init__(self) -> None:
        self.cache: dict[Path, dict[str, list[dict[str, Any]]]] = {}
        self.errors: dict[Path, str] = {}
        self.left_out: dict[tuple[Path, str], set[str]] = {}

    def read(self, run: Run, topics: set[str]) -> dict[str, list[dict[str, Any]]] | None:
        """The run's messages on ``topics``; None (after noting why) if unreadable."""
        if run.path in self.errors:
            return None
        have = self.cache.setdefault(run.path, {})
        need = topics - set(have)
        if need:
            path = run.mcap
            if path is None:
                self.errors[run.path] = "no run.mcap"
                return None
            try:
                msgs, err = read_messages(path, need)
            except Exception as exc:  # noqa: BLE001 - whatever the damage, the run is a Problem
                msgs, err = {}, f"{path.name}: {type(exc).__name__}: {exc}"
            if err is not None:
                self.errors[run.path] = f"run.mcap is unreadable ({err})"
                return None
            have.update({t: [m for m in msgs.get(t, []) if isinstance(m, dict)] for t in need})
        return {t: have[t] for t in topics}

    def fail(self, run: Run, figure: str, reason: str | None = None) -> None:
        why = reason if reason is not None else self.errors.get(run.path, "unusable")
        self.left_out.setdefault((run.path, why), set()).add(figure)

    def problems(self) -> list[Problem]:
        return [Problem(path, f"{why}; left out of figure{'s' if len(figs) > 1 else ''} "
                              f"{', '.join(sorted(figs))}")
                for (path, why), figs in sorted(self.left_out.items(),
                                                key=lambda kv: (str(kv[0][0]), kv[0][1]))]


LABEL_CHARS = 110
"""Longest series label (Table 4.2's variants differ in four settings: batch size, extra
iterations, stopping rule, protocol)."""


# ------------------------------------------------------------------------ learning curves
def _history(run: Run, metric: str) -> list[tuple[float, float]]:
    hist = run.summary.get("history")
    points = []
    for h in hist if isinstance(hist, list) else []:
        if not isinstance(h, dict):
            continue
        x, y = finite_number(h.get("index")), finite_number(h.get(metric))
        if x is not None and y is not None:
            points.append((x, y))
    return points


FAR_BUDGET = 20.0
"""Where the series' last evaluations, in order, jump by this factor or more (LSPI's
samples beside on-line learners' experiences), the series beyond the jump are drawn in a
panel of their own, so that the others keep the figure's width."""


def far_series(ends: Sequence[float]) -> np.ndarray:
    """Which series go to the :data:`LARGER_BUDGET` panel, by their last evaluations
    ``ends``: those beyond the largest jump between consecutive ends, if it is
    :data:`FAR_BUDGET` or more."""
    e = np.asarray(ends, dtype=np.float64)
    far = np.zeros(len(e), dtype=bool)
    ordered = np.sort(e[e > 0])
    if len(ordered) < 2:
        return far
    ratios = ordered[1:] / ordered[:-1]
    k = int(np.argmax(ratios))
    if ratios[k] >= FAR_BUDGET:
        far = e >= ordered[k + 1]
    return far

LARGER_BUDGET = "larger budget"
"""The title of the panel of the series :data:`FAR_BUDGET` puts apart."""

_MARKERS = {"-": "o", "--": "s", ":": "D", "-.": "^"}
"""The marker of a series drawn as one point, by its line style."""

_OVERLAY = (0, (3, 3))
"""The dash of a curve identical to one drawn before it: the one below shows through."""


class _Drawn:
    """What one panel has drawn so far, to find the series a new one would hide."""

    def __init__(self) -> None:
        self._lines: list[tuple[tuple[np.ndarray, ...], str]] = []

    def twin(self, label: str, *arrays: Any) -> str | None:
        """The label of another series drawn before with exactly these ``arrays`` (its x and
        y, or its path), or None; the new one is recorded as drawn."""
        new = tuple(np.asarray(a, dtype=np.float64) for a in arrays)
        found = next((other for old, other in self._lines if other != label
                      and len(old) == len(new)
                      and all(np.array_equal(o, n) for o, n in zip(old, new, strict=True))),
                     None)
        self._lines.append((new, label))
        return found


def _style_name(linestyle: Any) -> str:
    return {"-": "solid", "--": "dashed", ":": "dotted", "-.": "dashdot"}.get(
        linestyle, "overlaid dashes") if isinstance(linestyle, str) else "overlaid dashes"


def _title(title: str) -> str:
    return title[:1].upper() + title[1:]


def _methods(series: Iterable[Series]) -> str:
    names = list(dict.fromkeys(R.APPROXES[s.approx].label if s.approx in R.APPROXES
                               else s.approx for s in series))
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _seed_range(counts: Sequence[int]) -> str:
    lo, hi = min(counts), max(counts)
    each = " each" if len(counts) > 1 else ""
    if lo == hi:
        return f"{lo} seed{'s' if lo != 1 else ''}{each}"
    return f"{lo}-{hi} seeds"


def _panel_axes(fig: MplFigure, titles: Sequence[str], narrow_last: bool) -> list[Axes]:
    """One axes per panel, side by side on one y axis (a last "larger budget" panel
    narrower)."""
    n = len(titles)
    if n == 1:
        axes = [fig.add_subplot()]
        thousands(axes[0])
        return axes
    ratios = [3.0] * n
    if narrow_last:
        ratios[-1] = 1.2
    grid = fig.add_gridspec(1, n, width_ratios=ratios)
    axes = [fig.add_subplot(grid[0, 0])]
    axes += [fig.add_subplot(grid[0, k], sharey=axes[0]) for k in range(1, n)]
    for ax in axes[1:]:
        ax.tick_params(labelleft=False)
    for ax in axes:
        thousands(ax)
    return axes


def _figure_legend(fig: MplFigure, axes: Sequence[Axes]) -> None:
    """One legend below every panel, each label once, in as many columns as fit the
    figure's width (the figure grows by the rows it needs)."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, h)
    if not seen:
        return
    longest = max(map(len, seen)) * LEGEND_CHAR_INCHES + 0.6
    ncols = max(1, min(len(seen), int(fig.get_figwidth() // longest)))
    rows = -(-len(seen) // ncols)
    fig.set_figheight(fig.get_figheight() + LEGEND_ROW_INCHES * rows)
    fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncols=ncols)


def _learning_curves(slug: str, title: str, env: str, series: list[Series], out: Path,
                     problems: list[Problem]) -> Figure | None:
    metric = HEADLINE.get(env)
    if metric is None:
        return None
    name = f"learning_curves_{slug}"
    spec = _figure_spec(env)
    drawn: list[tuple[Series, list[list[tuple[float, float]]], Curve]] = []
    for s in series:
        per_seed = []
        for r in s.runs:
            pts = _history(r, metric)
            if pts:
                per_seed.append(pts)
            else:
                problems.append(Problem(r.path, f"summary.json history has no {metric}; left "
                                                f"out of figure {name}"))
        if per_seed:
            drawn.append((s, per_seed, mean_curve(per_seed)))
    if not drawn:
        return None
    far = far_series([float(c.x[-1]) for _, _, c in drawn])
    panels: dict[str, list[tuple[Series, list[list[tuple[float, float]]], Curve]]] = {}
    for d, f in zip(drawn, far, strict=True):
        if not f:
            panels.setdefault(d[0].panel, []).append(d)
    order = sorted(panels)
    if far.any():
        order.append(LARGER_BUDGET)
        panels[LARGER_BUDGET] = [d for d, f in zip(drawn, far, strict=True) if f]
    paneled = any(p for p in order if p != LARGER_BUDGET)
    width = 6.4 if len(order) == 1 else 3.4 * len(order) + 1.0
    fig = new_figure(width, 4.2 + (1.0 if paneled else 0.0))
    axes = _panel_axes(fig, order, narrow_last=bool(far.any()))
    plotted = Plotted()
    ref = spec.reference
    line = _reference_value(ref, series) if ref is not None else None
    for ax, panel in zip(axes, order, strict=True):
        members = panels[panel]
        drawn_here = _Drawn()
        for s, per_seed, c in members:
            label = s.labelled(None if paneled else len(per_seed))
            if all(len(p) == 1 for p in per_seed):  # evaluated once: a marker and its CI
                ys = [p[0][1] for p in per_seed]
                x = float(np.mean([p[0][0] for p in per_seed]))
                m, lo, hi = mean_ci(ys)
                if len(ys) < MIN_BAND_SEEDS:
                    lo = hi = math.nan
                marker = _MARKERS.get(s.linestyle, "o")
                yerr = None if math.isnan(lo) else [[m - lo], [hi - m]]
                ax.errorbar([x], [m], yerr=yerr, color=s.colour, marker=marker,
                            markersize=6, linestyle="none", label=label, zorder=3)
                plotted.add(s.label, s.approx, x, m, lo, hi, len(ys), colour=s.colour,
                            style=f"marker {marker}", panel=panel)
                continue
            linestyle: Any = s.linestyle
            twin = drawn_here.twin(s.label, c.x, c.mean)
            if twin is not None:  # it would hide the one drawn before it
                linestyle = _OVERLAY
                if not paneled:  # (one figure legend keeps each label once)
                    label = f"{label}, identical to {twin}"
            dots = "o" if len(c.x) <= 30 else None
            ax.plot(c.x, c.mean, color=s.colour, linestyle=linestyle, marker=dots,
                    markersize=3, label=label)
            if np.any(np.isfinite(c.lo)):
                ax.fill_between(c.x, c.lo, c.hi, color=s.colour, alpha=0.18, linewidth=0)
            plotted.add(s.label, s.approx, c.x, c.mean, c.lo, c.hi, c.n, colour=s.colour,
                        style=_style_name(linestyle), panel=panel)
        if line is not None and ref is not None:
            ax.axhline(line, color="0.4", linestyle=":", linewidth=1,
                       label=plain(ref.caption))
        ax.set_xlabel("learning experiences")
        if paneled or len(order) > 1:
            seeds = _seed_range([len(p) for _, p, _ in members])
            ax.set_title(plain(f"{panel} ({seeds})") if paneled or panel == LARGER_BUDGET
                         else plain(panel), fontsize="medium", fontweight="normal")
    axes[0].set_ylabel(plain(spec.headline_label or metric))
    suptitle(fig, f"{_title(title)}: learning curves of {_methods(series)}")
    if paneled:
        _figure_legend(fig, axes)
    else:
        for ax in axes:
            legend(ax)
    caption = (f"{_title(spec.headline_label or metric)} of the greedy policy against "
               f"learning experiences ({title}): the mean over seeds with its 95% bootstrap "
               f"interval (shaded, from {MIN_BAND_SEEDS} seeds up; a run that stopped early "
               f"carries its last evaluation forward; a learner evaluated once is a marker "
               f"with its interval"
               + (", and those whose budget is over "
                  f"{FAR_BUDGET:g} times the others' have their own panel" if far.any()
                  else "")
               + ").")
    return save(fig, out, name, f"Learning curves, {title}", caption, plotted)


# ----------------------------------------------------------------------------------- tuples
def _tuples(slug: str, title: str, series: list[Series], out: Path,
            logs: _Logs) -> Figure | None:
    name = f"tuples_{slug}"
    lines: list[tuple[Series, Run, list[float], list[float]]] = []
    for s in series:
        used = 0
        for r in s.runs:
            if used >= MAX_MCAP_RUNS:
                break
            msgs = logs.read(r, {TOPIC_STATS})
            if msgs is None:
                logs.fail(r, name)
                continue
            pts: dict[float, float] = {}
            for m in msgs[TOPIC_STATS]:
                x, y = finite_number(m.get("index")), finite_number(m.get("tuples"))
                if x is not None and y is not None:
                    pts[x] = y  # the last message at an index wins
            if not pts:
                logs.fail(r, name, "no /approx/stats messages with tuples in run.mcap")
                continue
            xs = sorted(pts)
            lines.append((s, r, xs, [pts[x] for x in xs]))
            used += 1
    if not lines:
        return None
    order = sorted({s.panel for s, _, _, _ in lines})
    paneled = len(order) > 1 or order != [""]
    fig = new_figure(6.4 if len(order) == 1 else 3.4 * len(order) + 1.0,
                     4.2 + (1.0 if paneled else 0.0))
    axes = _panel_axes(fig, order, narrow_last=False)
    plotted = Plotted()
    for ax, panel in zip(axes, order, strict=True):
        drawn_here = _Drawn()
        labelled: set[str] = set()
        for s, r, xs, ys in lines:
            if s.panel != panel:
                continue
            runs = min(len(s.runs), MAX_MCAP_RUNS)
            label = (s.labelled(None) if paneled else
                     plain(f"{s.label} ({runs} run{'s' if runs > 1 else ''})"))
            label_now = label if s.label not in labelled else None
            labelled.add(s.label)
            linestyle: Any = s.linestyle
            twin = drawn_here.twin(s.label, xs, ys)
            if twin is not None:  # the same line as another series': both must show
                linestyle = _OVERLAY
                if label_now and not paneled:
                    label_now = f"{label_now}, identical to {twin}"
            ax.plot(xs, ys, color=s.colour, linestyle=linestyle, linewidth=1.2, alpha=0.85,
                    label=label_now)
            plotted.add(s.label, s.approx, xs, ys, seeds=1, colour=s.colour,
                        style=_style_name(linestyle), panel=panel, seed=r.seed)
        ax.set_xlabel("learning experiences")
        if paneled:
            ax.set_title(plain(panel), fontsize="medium", fontweight="normal")
    lows = [min(ys) for _, _, _, ys in lines]
    highs = [max(ys) for _, _, _, ys in lines]
    if min(lows) > 0 and max(highs) / min(lows) > 10:
        log_axis(axes[0], "y")
    axes[0].set_ylabel("tuples held (prototypes, table entries or samples)")
    suptitle(fig, f"{_title(title)}: memory held by {_methods(series)}")
    if paneled:
        _figure_legend(fig, axes)
    else:
        legend(axes[0])
    caption = (f"Tuples held against learning experiences ({title}), from run.mcap's "
               f"/approx/stats, one line per run for the {MAX_MCAP_RUNS} lowest seeds of "
               f"each series.")
    return save(fig, out, name, f"Tuples held over time, {title}", caption, plotted)


# --------------------------------------------------------------------------------- Q maps
def _moments(snaps: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """First, middle and last snapshot (by index; the last message at an index wins)."""
    by_index: dict[int, dict[str, Any]] = {}
    for m in snaps:
        i = m.get("index")
        if isinstance(i, int) and not isinstance(i, bool):
            by_index[i] = m
    keys = sorted(by_index)
    if not keys:
        return []
    picks = sorted({0, len(keys) // 2, len(keys) - 1})
    return [by_index[keys[k]] for k in picks]


def _plane_values(q: SnapshotQ, axes: list[np.ndarray]) -> np.ndarray:
    """Q on the heat map's plane (the max over the action points when d > 2)."""
    values = q.grid(axes)
    if q.d > 2:
        values = np.max(values.reshape(len(axes[0]), len(axes[1]), -1), axis=2)
    return values


def _scale(*grids: np.ndarray) -> tuple[float, float]:
    """One colour range for every grid (their finite values' min and max)."""
    finite = np.concatenate([g[np.isfinite(g)] for g in grids])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if vmax - vmin < 1e-12:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    return vmin, vmax


def _extent(q: SnapshotQ, axes: list[np.ndarray]) -> tuple[float, float, float, float]:
    xs, ys = q.coords(0, axes[0]), q.coords(1, axes[1])

    def half(c: np.ndarray, dim: int) -> float:
        return float((c[-1] - c[0]) / (len(c) - 1) / 2) if len(c) > 1 else float(
            q.resolution[dim] / 2)

    hx, hy = half(xs, 0), half(ys, 1)
    return xs[0] - hx, xs[-1] + hx, ys[0] - hy, ys[-1] + hy


def _oracle_q(run: Run, q: SnapshotQ, axes: list[np.ndarray]) -> np.ndarray | None:
    """The true Q (``FigureSpec.oracle_q``: the seller's by value iteration on the run's
    market at its gamma) at the heat map's points, or None when the env has none, or the
    run has no usable gamma."""
    oracle = _figure_spec(run.env).oracle_q
    gamma = finite_number(run.setting("agent.gamma"))
    if oracle is None or q.d != 2 or gamma is None or not 0.0 <= gamma < 1.0:
        return None
    env = run.setting("env")
    qstar = oracle(env if isinstance(env, dict) else {}, gamma)
    index = [np.rint((q.coords(i, axes[i]) - qstar.low) / qstar.step).astype(int)
             for i in (0, 1)]
    shape = qstar.values.shape
    if any(ix.min() < 0 or ix.max() >= shape[i] for i, ix in enumerate(index)):
        return None  # the tree's domain is not the oracle's grid
    return qstar.values[np.ix_(index[0], index[1])]


def _dim_label(spec: R.FigureSpec, name: str) -> str:
    return plain(spec.dims.get(name, name.replace("_", " ")))


def _draw_leaves(ax: Axes, q: SnapshotQ) -> list[tuple[float, float, float, float]]:
    """The snapshot's leaf boxes on the plane (outlines) and its prototypes (dots); returns
    the boxes drawn, as (x0, y0, x1, y1)."""
    from matplotlib.collections import PolyCollection

    lo = q.coords(0, q.leaf_lo[:, 0]), q.coords(1, q.leaf_lo[:, 1])
    hi = q.coords(0, q.leaf_hi[:, 0]), q.coords(1, q.leaf_hi[:, 1])
    boxes = sorted({(float(a), float(b), float(c), float(e))
                    for a, b, c, e in zip(lo[0], lo[1], hi[0], hi[1], strict=True)})
    ax.add_collection(PolyCollection(
        [[(x0, y0), (x1, y0), (x1, y1), (x0, y1)] for x0, y0, x1, y1 in boxes],
        facecolors="none", edgecolors="black", linewidths=0.5))
    pts = np.unique(q.points[:, :2], axis=0)
    ax.scatter(pts[:, 0], pts[:, 1], s=7, c="white", edgecolors="black", linewidths=0.4,
               zorder=3, clip_on=False)
    return boxes


def _heat_panel(ax: Axes, q: SnapshotQ, axes: list[np.ndarray], grid: np.ndarray,
                scale: tuple[float, float], spec: R.FigureSpec, leaves: bool
                ) -> tuple[Any, list[tuple[float, float, float, float]]]:
    """``grid`` (values at the plane's points) as a heat map on ``scale``, with the
    snapshot's leaf boxes and prototypes over it when ``leaves``; the image and the boxes
    drawn (none without ``leaves``)."""
    x0, x1, y0, y1 = _extent(q, axes)
    im = ax.imshow(grid.T, origin="lower", aspect="auto", interpolation="nearest",
                   extent=(x0, x1, y0, y1), cmap="viridis", vmin=scale[0], vmax=scale[1])
    boxes = []
    if leaves:
        boxes = _draw_leaves(ax, q)
        ax.set_xlim(x0, x1)  # the prototypes' dots are not clipped: keep the plane's extent
        ax.set_ylim(y0, y1)
    ax.grid(False)
    ax.set_xlabel(_dim_label(spec, q.names[0]))
    ax.set_ylabel(_dim_label(spec, q.names[1]))
    return im, boxes


def _qmap_panel(ax: Axes, q: SnapshotQ, axes: list[np.ndarray], index: int,
                scale: tuple[float, float], spec: R.FigureSpec, plotted: Plotted) -> Any:
    values = _plane_values(q, axes)
    im, boxes = _heat_panel(ax, q, axes, values, scale, spec, leaves=True)
    panel = f"experience index {index}"
    ax.set_title(f"{panel}\n{len(boxes)} leaves, {len(q.values)} prototypes",
                 fontsize="medium", fontweight="normal")
    xs, ys = q.coords(0, axes[0]), q.coords(1, axes[1])
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    plotted.add("learned Q", "moving", gx.ravel(), values.ravel(), panel=panel,
                y=gy.ravel(), leaves=len(boxes), prototypes=len(q.values))
    return im


def _qstar_panel(ax: Axes, q: SnapshotQ, axes: list[np.ndarray], qstar: np.ndarray,
                 scale: tuple[float, float], gamma: float, spec: R.FigureSpec,
                 plotted: Plotted) -> None:
    _heat_panel(ax, q, axes, qstar, scale, spec, leaves=False)
    ax.set_title(f"Q* by value iteration\n(gamma {gamma:g}, the known model)",
                 fontsize="medium", fontweight="normal")
    xs, ys = q.coords(0, axes[0]), q.coords(1, axes[1])
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    plotted.add("Q*", "oracle", gx.ravel(), qstar.ravel(), panel="Q*", y=gy.ravel())


def _q_function(slug: str, title: str, series: list[Series], out: Path,
                logs: _Logs) -> Figure | None:
    name = f"q_function_{slug}"
    drawn = {name for name, spec in R.APPROXES.items() if spec.tree_snapshot}
    candidates = sorted((r for s in series if s.approx in drawn for r in s.runs),
                        key=lambda r: (r.seed, str(r.path)))
    for r in candidates[:MAX_MCAP_RUNS]:
        msgs = logs.read(r, {TOPIC_SNAPSHOT})
        if msgs is None:
            logs.fail(r, name)
            continue
        snaps = [m for m in msgs[TOPIC_SNAPSHOT] if m.get("approx") == r.approx]
        moments = _moments(snaps)
        if not moments:
            logs.fail(r, name, f"no {R.approx_spec(r.approx).label} snapshot on /approx/snapshot "
                               f"in run.mcap")
            continue
        try:
            qs = [q_from_snapshot(m) for m in moments]
        except ValueError as exc:
            logs.fail(r, name, f"an /approx/snapshot message is unusable ({exc})")
            continue
        grids = [plane_axes(q) for q in qs]
        if any(g is None for g in grids):
            return None  # no plane to draw this domain on
        spec = _figure_spec(r.env)
        planes = [(q, g) for q, g in zip(qs, grids, strict=True) if g is not None]
        qstar = _oracle_q(r, *planes[-1])
        panels = len(qs) + (qstar is not None)
        # one colour scale for every panel, so that a colour means one value in the figure
        scale = _scale(*([qstar] if qstar is not None else []),
                       *(_plane_values(q, g) for q, g in planes))
        fig = new_figure(4.0 * panels + 1.0, 4.4)
        plotted = Plotted()
        axs = [fig.add_subplot(1, panels, k + 1) for k in range(panels)]
        ims = [_qmap_panel(ax, q, g, int(m["index"]), scale, spec, plotted)
               for ax, (q, g), m in zip(axs, planes, moments, strict=False)]
        if qstar is not None:
            _qstar_panel(axs[-1], *planes[-1], qstar, scale, float(r.setting("agent.gamma")),
                         spec, plotted)
        q0 = qs[-1]
        fig.colorbar(ims[-1], ax=axs, shrink=0.85, label=plain(
            f"max over actions of {spec.value_label}" if q0.d > 2 else spec.value_label))
        sampling = r.setting("protocol.sampling")
        suptitle(fig, f"{_title(title)}: Q of Moving Prototypes as it learns, seed {r.seed}"
                  + (f", {sampling} sampling" if sampling else "")
                  + (", beside the true Q*" if qstar is not None else ""))
        reduced = (f"the max over the {math.prod(q0.shape[2:])} actions on the "
                   f"{q0.names[0]} x {q0.names[1]} plane" if q0.d > 2 else "")
        caption = (f"The Moving Prototypes Q-function of the lowest-seed run ({title}, seed "
                   f"{r.seed}) at experience index "
                   f"{', '.join(str(m['index']) for m in moments)}"
                   + (f" ({reduced})" if reduced else "")
                   + ", with its leaf boxes and prototypes, on one colour scale"
                   + (" with the true Q* of value iteration" if qstar is not None else "")
                   + " (thesis figure 3.8).")
        return save(fig, out, name, f"Q-function with leaf boxes and prototypes, {title}",
                    caption, plotted)
    return None


# -------------------------------------------------------------------------------- partitions
MAX_PARTITIONS = 4
"""Most configurations the partitions figure sets side by side."""


def _partitions(slug: str, title: str, series: list[Series], out: Path,
                logs: _Logs) -> Figure | None:
    """Where each configuration of a tree learner put its cuts: the final partition of its
    lowest-seed run drawn over the true Q*, one panel per configuration on one colour scale
    (one structural rule beside another: docs/decisions.md D69). Configurations are
    compared within one panel (the seller's sampling protocol), the first that has two or
    more; None if none has, or the env has no oracle Q on a 2-D domain."""
    name = f"partitions_{slug}"
    drawn = {n for n, spec in R.APPROXES.items() if spec.tree_snapshot}
    by_panel: dict[str, list[Series]] = {}
    for s in series:
        if s.approx in drawn:
            by_panel.setdefault(s.panel, []).append(s)
    trees = next((v for _, v in sorted(by_panel.items()) if len(v) >= 2), [])
    if not trees or _figure_spec(trees[0].runs[0].env).oracle_q is None:
        return None
    picks = []
    for s in trees[:MAX_PARTITIONS]:
        for r in s.runs[:MAX_MCAP_RUNS]:
            msgs = logs.read(r, {TOPIC_SNAPSHOT})
            if msgs is None:
                logs.fail(r, name)
                continue
            last = _moments([m for m in msgs[TOPIC_SNAPSHOT] if m.get("approx") == r.approx])
            if not last:
                logs.fail(r, name, f"no {R.approx_spec(r.approx).label} snapshot on "
                                   f"/approx/snapshot in run.mcap")
                continue
            try:
                q = q_from_snapshot(last[-1])
            except ValueError as exc:
                logs.fail(r, name, f"an /approx/snapshot message is unusable ({exc})")
                continue
            axes = plane_axes(q)
            qstar = _oracle_q(r, q, axes) if axes is not None else None
            if axes is None or qstar is None:
                return None  # no 2-D domain, or not the oracle's grid
            picks.append((s, r, q, axes, qstar, int(last[-1]["index"])))
            break
    if len(picks) < 2:
        return None
    spec = _figure_spec(picks[0][1].env)
    scale = _scale(*(p[4] for p in picks))
    fig = new_figure(4.2 * len(picks) + 1.0, 4.8)
    plotted = Plotted()
    axs = [fig.add_subplot(1, len(picks), k + 1) for k in range(len(picks))]
    im = None
    for ax, (s, r, q, axes, qstar, index) in zip(axs, picks, strict=True):
        im, boxes = _heat_panel(ax, q, axes, qstar, scale, spec, leaves=True)
        headline = finite_number(r.eval.get(HEADLINE[r.env])) if HEADLINE.get(r.env) else None
        result = f", {HEADLINE[r.env].replace('_', ' ')} {headline:.3f}" if headline is not None \
            else ""
        ax.set_title(plain(f"{s.label}\nseed {r.seed}: {len(boxes)} leaves, "
                           f"{len(q.values)} prototypes{result}"),
                     fontsize="medium", fontweight="normal")
        panel = f"{s.label}, seed {r.seed}, experience index {index}"
        b = np.array(boxes)
        plotted.add("leaf box", s.approx, b[:, 0], b[:, 1], colour=s.colour, panel=panel,
                    x_high=b[:, 2], y_high=b[:, 3], prototypes=len(q.values))
    assert im is not None
    fig.colorbar(im, ax=axs, shrink=0.85, label=plain(f"Q* ({spec.value_label})"))
    where = f", {trees[0].panel}" if trees[0].panel else ""
    suptitle(fig, f"{_title(title)}{where}: where each configuration cut, over the true Q*")
    caption = ("The final partition (leaf boxes and prototypes) of the lowest-seed run of each "
               f"configuration ({title}), drawn over the true Q* of value iteration on one "
               "colour scale, so that the cuts can be read against Q*'s cliffs. The CSV "
               "lists each leaf box: x, mean (its low corner), x_high, y_high.")
    return save(fig, out, name, f"Partitions over Q*, {title}", caption, plotted)


# ------------------------------------------------------------------------------ trajectories
def _paths(msgs: list[dict[str, Any]]) -> dict[str, np.ndarray] | None:
    for m in reversed(msgs):
        trajs = m.get("trajectories")
        if m.get("final") is True and isinstance(trajs, dict):
            out = {}
            for task, path in trajs.items():
                try:
                    a = np.array(path, dtype=np.float64)
                except (TypeError, ValueError):
                    continue
                if a.ndim == 2 and a.shape[1] == 2 and len(a) and np.all(np.isfinite(a)):
                    out[str(task)] = a
            return out or None
    return None


def _trajectories(slug: str, title: str, series: list[Series], out: Path,
                  logs: _Logs) -> Figure | None:
    name = f"trajectories_{slug}"
    chosen: list[tuple[Series, Run, dict[str, np.ndarray]]] = []
    for s in series:
        for r in s.runs[:MAX_MCAP_RUNS]:
            msgs = logs.read(r, {TOPIC_EVAL})
            if msgs is None:
                logs.fail(r, name)
                continue
            paths = _paths(msgs[TOPIC_EVAL])
            if paths is None:
                logs.fail(r, name, "no final /eval message with trajectories in run.mcap")
                continue
            chosen.append((s, r, paths))
            break
    if not chosen:
        return None
    present = {t for _, _, p in chosen for t in p}
    tasks = [t for t in TRAJECTORY_TASKS if t in present] + sorted(present -
                                                                   set(TRAJECTORY_TASKS))
    fig = new_figure(4.2 * len(tasks), 4.4)
    plotted = Plotted()
    for k, task in enumerate(tasks):
        ax = fig.add_subplot(1, len(tasks), k + 1)
        drawn_here = _Drawn()
        for s, r, paths in chosen:
            p = paths.get(task)
            if p is None:
                continue
            linestyle: Any = s.linestyle
            label = plain(f"{s.label}, seed {r.seed}")
            twin = drawn_here.twin(s.label, p)
            if twin is not None:  # the same path as another series': both must show
                linestyle = _OVERLAY
                label += plain(f", identical to {twin}")
            ax.plot(p[:, 0], p[:, 1], color=s.colour, linestyle=linestyle, linewidth=1.2,
                    label=label)
            ax.plot(p[0, 0], p[0, 1], marker="o", color=s.colour, markeredgecolor="black",
                    markersize=6, linestyle="none")
            ax.plot(p[-1, 0], p[-1, 1], marker="s", color=s.colour, markersize=4,
                    linestyle="none")
            plotted.add(s.label, s.approx, p[:, 0], p[:, 1], seeds=1, colour=s.colour,
                        style=_style_name(linestyle), panel=task, seed=r.seed,
                        step=np.arange(len(p)))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(plain(_TASK_TITLES.get(task, task)), fontsize="medium",
                     fontweight="normal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if k == 0:
            legend(ax)
    suptitle(fig, f"{_title(title)}: greedy paths after learning, by "
                   f"{_methods(s for s, _, _ in chosen)}")
    caption = (f"The worm's path under the greedy policy after learning ({title}), one panel "
               f"per task, from the final /eval message of each series' lowest-seed run "
               f"(circle: start, square: end).")
    return save(fig, out, name, f"Worm trajectories, {title}", caption, plotted)


# ------------------------------------------------------------------------------------ entry
def _groups(runs: list[Run]) -> dict[str, tuple[str, str, list[Run]]]:
    """The runs each set of figures is drawn from, by slug: (title, env, runs)."""
    groups: dict[str, tuple[str, str, list[Run]]] = {}
    for r in runs:
        if r.own_table:  # the capacity study has a figure of its own (capacity.py), and the
            continue  # 10-cent seller's runs log nothing to draw (experiments/seller_10cent.yaml)
        slug, title = group_of(r)
        groups.setdefault(slug, (title, r.env, []))[2].append(r)
    return groups


def _draws(env: str) -> tuple[str, ...]:
    """The figures of one group, in the order they are drawn."""
    return ("learning_curves", "tuples", "q_function", "partitions") + (
        ("trajectories",) if _figure_spec(env).trajectories else ())


def group_steps(runs: list[Run]) -> int:
    """The steps :func:`group_figures` tells its ``progress`` of."""
    return sum(len(_draws(env)) for _, env, _ in _groups(runs).values())


def group_figures(runs: list[Run], out: Path, progress: Progress | None = None
                  ) -> tuple[list[Figure], list[Problem]]:
    """Write the figures of every group of runs (the capacity study's runs aside) into
    ``out``; the figures, and the runs (or MCAP files) that could not be used, with why.
    ``progress`` (the report's bar) is told of each figure before it is drawn
    (:func:`group_steps` of them)."""
    out = Path(out)
    groups = _groups(runs)
    figures: list[Figure] = []
    problems: list[Problem] = []
    logs = _Logs()
    if groups:
        out.mkdir(parents=True, exist_ok=True)
    with style():
        if not _drawn_beside(groups, out, progress, figures, problems, logs):
            _draw_groups(groups, out, progress, figures, problems, logs)
    return figures, problems + logs.problems()


_FORKED: dict[str, Any] = {}
"""What the forked drawing processes of :func:`_drawn_beside` read: set before they fork."""


def _group_in_fork(slug: str) -> tuple[list[Figure], list[Problem],
                                       dict[tuple[Path, str], set[str]], dict[Path, str]]:
    """One group's figures, drawn in a forked process: the figures, the problems, and what
    its :class:`_Logs` left out and could not read."""
    figures: list[Figure] = []
    problems: list[Problem] = []
    logs = _Logs()
    _draw_groups({slug: _FORKED["groups"][slug]}, _FORKED["out"], None, figures, problems,
                 logs)
    return figures, problems, logs.left_out, logs.errors


def _drawn_beside(groups: dict[str, tuple[str, str, list[Run]]], out: Path,
                  progress: Progress | None, figures: list[Figure], problems: list[Problem],
                  logs: _Logs) -> bool:
    """Draw the groups' figures in forked processes, one per core this process may use (the
    costliest groups first), and collect them in the order :func:`_draw_groups` makes them:
    the same files, the same figures and problems. Rendering is most of a full report's
    time (matplotlib, on one core). False where there is one core or fork is not the
    default (macOS, Windows): then they are drawn here."""
    import multiprocessing as mp
    import sys
    from concurrent.futures import ProcessPoolExecutor

    from mpq_cli.workers import usable_cores

    workers = min(usable_cores(), len(groups))
    if workers < 2 or not sys.platform.startswith("linux"):
        return False
    slugs = sorted(groups)
    cost = {slug: len(groups[slug][2]) * len(_draws(groups[slug][1])) for slug in slugs}
    _FORKED.update(groups=groups, out=out)
    try:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
            futures = {slug: pool.submit(_group_in_fork, slug)
                       for slug in sorted(slugs, key=lambda g: (-cost[g], g))}
            for slug in slugs:
                figs, probs, left_out, errors = futures[slug].result()
                if progress is not None:
                    for name in _draws(groups[slug][1]):
                        progress.step(f"{name}_{slug}")
                figures += figs
                problems += probs
                for key, names in left_out.items():
                    logs.left_out.setdefault(key, set()).update(names)
                logs.errors.update(errors)
    finally:
        _FORKED.clear()
    return True


def _draw_groups(groups: dict[str, tuple[str, str, list[Run]]], out: Path,
                 progress: Progress | None, figures: list[Figure], problems: list[Problem],
                 logs: _Logs) -> None:
    for slug in sorted(groups):
        title, env, members = groups[slug]
        series = _series(members, _figure_spec(env).panel_by)
        for name in _draws(env):
            if progress is not None:
                progress.step(f"{name}_{slug}")
            if name == "learning_curves":
                fig = _learning_curves(slug, title, env, series, out, problems)
            elif name == "tuples":
                fig = _tuples(slug, title, series, out, logs)
            elif name == "q_function":
                fig = _q_function(slug, title, series, out, logs)
            elif name == "partitions":
                fig = _partitions(slug, title, series, out, logs)
            else:
                fig = _trajectories(slug, title, series, out, logs)
            if fig is not None:
                figures.append(fig)
