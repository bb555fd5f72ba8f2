"""The report's figures (README "Reproducing the thesis", docs/decisions.md D32), each
written as ``<out>/<name>.png`` (150 dpi)
and ``<out>/<name>.svg``.

Runs are grouped into *problems*: the environment, split by the settings its registry entry
names (``FigureSpec.split_by``: the pendulum's ``env.preset``, a gymnasium ``env.id``),
with the experiments it draws apart (Table 4.2's) in groups of their own; the group's slug
ends every figure name
(``seller``, ``pendulum_big``, ``worm``, ``gym_CartPole-v1``). Within a group, runs are
pooled into one *series* per approximator and configuration: runs whose ``approx``, ``env``
and ``agent`` sections (budget aside) agree, so a sweep over, say, ``approx.batch_size`` gives
one series per batch size, labelled by the keys that differ.

``learning_curves_<group>``
    the env's headline evaluation (seller ``fraction_of_best``, pendulum ``balance_steps``,
    worm ``speed``, gridworld and gym ``return``) against learning experiences, from
    ``summary.json``'s ``history``: mean over seeds and a 95% confidence band (the tables'
    percentile bootstrap of the mean over the seeds at each x; no band from fewer than
    :data:`MIN_BAND_SEEDS` seeds). A seed whose run
    ended earlier (a pendulum run stops when solved) carries its last evaluation forward to
    the longest run's end; before its first evaluation a seed does not count.
``tuples_<group>``
    tuples held (``/approx/stats`` ``tuples``) against experiences, one line per run, for at
    most :data:`MAX_MCAP_RUNS` runs (the lowest seeds) of each series.
``q_function_<group>``
    thesis figure 3.8 for the Moving Prototypes run with the lowest seed: Q reconstructed from
    its first, middle and last ``/approx/snapshot`` (:mod:`mpq_cli.report.snapshot`), the
    leaf boxes outlined and the prototypes dotted. A 2-D domain (seller: competitor price x
    own price) is drawn as it is; a domain with two state dimensions and actions (pendulum: angle x
    velocity x force) shows the max over the actions on the state plane, with the leaf boxes
    and prototypes projected onto it. Other domains get no heat map.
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
from mpq_cli.report.kit import Figure, legend, log_axis, new_figure, plain, save
from mpq_cli.report.progress import Progress
from mpq_cli.report.runs import Problem, Run, finite_number, flat_settings
from mpq_cli.report.snapshot import GRID_MAX, SnapshotQ, plane_axes, q_from_snapshot
from mpq_cli.report.stats import mean_ci_columns

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure as MplFigure

__all__ = ["HEADLINE", "MAX_MCAP_RUNS", "group_figures", "group_steps", "mean_curve"]

HEADLINE = {name: spec.headline for name, spec in R.ENVS.items()}
"""The evaluation each env's learning curve shows (its registered headline)."""

MAX_MCAP_RUNS = 5
"""Most runs per series whose ``run.mcap`` is read for one figure (the lowest seeds)."""

TRAJECTORY_TASKS = ("x", "minus_x", "circle")

_APPROX_ORDER = tuple(R.APPROXES)
_APPROX_COLOUR = {name: spec.colour for name, spec in R.APPROXES.items()}
_OTHER_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
_LINESTYLES = ("-", "--", ":", "-.")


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


def _group(run: Run) -> tuple[str, str]:
    """(slug, title) of the problem a run belongs to: its env, split by the settings its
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
    """The runs of one approximator and configuration in a group, lowest seed first."""

    approx: str
    label: str
    runs: list[Run]
    colour: str = "tab:blue"
    linestyle: str = "-"


def _approx_rank(name: str) -> tuple[int, str]:
    return (_APPROX_ORDER.index(name) if name in _APPROX_ORDER else len(_APPROX_ORDER), name)


def _series(runs: list[Run]) -> list[Series]:
    """The group's runs pooled by approximator and configuration, labelled by what differs."""
    by_key: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        by_key.setdefault(_variant_key(r), []).append(r)
    out: list[Series] = []
    others = iter(_OTHER_COLOURS * 10)
    for approx in sorted({k[0] for k in by_key}, key=_approx_rank):
        keys = sorted(k for k in by_key if k[0] == approx)
        flats = [flat_settings(json.loads(k[1])) for k in keys]
        names = sorted(set().union(*flats))
        differ = [n for n in names if len({f.get(n) for f in flats}) > 1]
        colour = _APPROX_COLOUR.get(approx) or next(others)
        for j, (key, flat) in enumerate(zip(keys, flats, strict=True)):
            label = approx
            if differ:
                parts = [f"{n}={flat.get(n, '-')}" for n in differ]
                text = ", ".join(parts)
                cut = text if len(text) <= LABEL_CHARS else text[:LABEL_CHARS - 3] + "..."
                label = f"{approx} ({cut})"
            members = sorted(by_key[key], key=lambda r: (r.seed, str(r.path)))
            out.append(Series(approx, label, members, colour,
                              _LINESTYLES[j % len(_LINESTYLES)]))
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


LABEL_CHARS = 120
"""Longest list of differing settings a series label shows (Table 4.2's variants differ in
four: batch size, extra iterations, stopping rule, protocol)."""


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


def _learning_curves(slug: str, title: str, env: str, series: list[Series], out: Path,
                     problems: list[Problem]) -> Figure | None:
    metric = HEADLINE.get(env)
    if metric is None:
        return None
    name = f"learning_curves_{slug}"
    fig = new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    drawn = 0
    counts = []
    for s in series:
        per_seed = []
        for r in s.runs:
            pts = _history(r, metric)
            if pts:
                per_seed.append(pts)
            else:
                problems.append(Problem(r.path, f"summary.json history has no {metric}; left "
                                                f"out of figure {name}"))
        if not per_seed:
            continue
        c = mean_curve(per_seed)
        label = plain(f"{s.label} (n={len(per_seed)})")
        marker = "o" if len(c.x) <= 30 else None
        ax.plot(c.x, c.mean, color=s.colour, linestyle=s.linestyle, marker=marker,
                markersize=3, label=label)
        if np.any(np.isfinite(c.lo)):
            ax.fill_between(c.x, c.lo, c.hi, color=s.colour, alpha=0.2, linewidth=0)
        drawn += 1
        counts.append(f"{s.label}: {len(per_seed)}")
    if not drawn:
        return None
    ref = _figure_spec(env).reference
    line = _reference_value(ref, series) if ref is not None else None
    if line is not None:
        ax.axhline(line, color="0.5", linestyle=":", linewidth=1)
    ax.set_xlabel("learning experiences")
    ax.set_ylabel(plain(_figure_spec(env).headline_label or metric))
    ax.set_title(plain(f"{title}: {metric}"))
    ax.grid(alpha=0.3)
    legend(ax)
    caption = (f"{metric} of the greedy policy against learning experiences ({title}), from "
               f"each run's summary.json history: mean over seeds (seeds per series: "
               f"{'; '.join(counts)}), shaded the 95% confidence interval of the mean "
               f"(the tables' percentile bootstrap over the seeds at each x; none from fewer "
               f"than {MIN_BAND_SEEDS} seeds). A run that stopped earlier (a pendulum run "
               f"stops when solved) carries its last evaluation forward to the longest run's "
               f"end.")
    if ref is not None:
        caption += f" Dotted: {ref.caption}."
    return save(fig, out, name, f"Learning curves, {title}", caption)


# ----------------------------------------------------------------------------------- tuples
def _tuples(slug: str, title: str, series: list[Series], out: Path,
            logs: _Logs) -> Figure | None:
    name = f"tuples_{slug}"
    fig = new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    lows: list[float] = []
    highs: list[float] = []
    counts = []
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
            ys = [pts[x] for x in xs]
            ax.plot(xs, ys, color=s.colour, linestyle=s.linestyle, linewidth=1.2, alpha=0.8,
                    label=plain(s.label) if used == 0 else None)
            lows.append(min(ys))
            highs.append(max(ys))
            used += 1
        if used:
            counts.append(f"{s.label}: {used}")
    if not counts:
        return None
    if min(lows) > 0 and max(highs) / min(lows) > 10:
        log_axis(ax, "y")
    ax.set_xlabel("learning experiences")
    ax.set_ylabel("tuples held")
    ax.set_title(plain(f"{title}: tuples held"))
    ax.grid(alpha=0.3)
    legend(ax)
    caption = (f"Tuples held (prototypes plus the experience in hand for Moving Prototypes; "
               f"table entries, stored experiences or samples for the baselines) against "
               f"learning experiences ({title}), from run.mcap's /approx/stats; one line per "
               f"run, for the {MAX_MCAP_RUNS} lowest seeds of each series at most (runs "
               f"drawn: {'; '.join(counts)}).")
    return save(fig, out, name, f"Tuples held over time, {title}", caption)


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


def _qmap_panel(fig: MplFigure, ax: Axes, q: SnapshotQ, axes: list[np.ndarray],
                index: int, scale: tuple[float, float] | None = None) -> None:
    from matplotlib.collections import PolyCollection

    values = _plane_values(q, axes)
    vmin, vmax = scale if scale is not None else _scale(values)
    x0, x1, y0, y1 = _extent(q, axes)
    im = ax.imshow(values.T, origin="lower", aspect="auto", interpolation="nearest",
                   extent=(x0, x1, y0, y1), cmap="viridis", vmin=vmin, vmax=vmax)
    fig.colorbar(im, ax=ax, shrink=0.85,
                 label="max over actions of Q" if q.d > 2 else "Q")
    lo = q.coords(0, q.leaf_lo[:, 0]), q.coords(1, q.leaf_lo[:, 1])
    hi = q.coords(0, q.leaf_hi[:, 0]), q.coords(1, q.leaf_hi[:, 1])
    boxes = sorted({(a, b, c, e) for a, b, c, e in zip(lo[0], lo[1], hi[0], hi[1],
                                                         strict=True)})
    ax.add_collection(PolyCollection(
        [[(x0, y0), (x1, y0), (x1, y1), (x0, y1)] for x0, y0, x1, y1 in boxes],
        facecolors="none", edgecolors="black", linewidths=0.5))
    pts = np.unique(q.points[:, :2], axis=0)
    ax.scatter(pts[:, 0], pts[:, 1], s=7, c="white", edgecolors="black", linewidths=0.4,
               zorder=3, clip_on=False)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel(plain(q.names[0]))
    ax.set_ylabel(plain(q.names[1]))
    ax.set_title(f"experience index {index}\n{len(boxes)} leaves, {len(q.values)} prototypes",
                 fontsize="medium")


def _qstar_panel(fig: MplFigure, ax: Axes, q: SnapshotQ, axes: list[np.ndarray],
                 qstar: np.ndarray, scale: tuple[float, float], gamma: float) -> None:
    x0, x1, y0, y1 = _extent(q, axes)
    im = ax.imshow(qstar.T, origin="lower", aspect="auto", interpolation="nearest",
                   extent=(x0, x1, y0, y1), cmap="viridis", vmin=scale[0], vmax=scale[1])
    fig.colorbar(im, ax=ax, shrink=0.85, label="Q*")
    ax.set_xlabel(plain(q.names[0]))
    ax.set_ylabel(plain(q.names[1]))
    ax.set_title(f"Q* by value iteration\n(gamma {gamma:g}, the known model)",
                 fontsize="medium")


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
        planes = [(q, g) for q, g in zip(qs, grids, strict=True) if g is not None]
        qstar = _oracle_q(r, *planes[-1])
        panels = len(qs) + (qstar is not None)
        scale = None
        if qstar is not None:  # one colour scale, so the learned panels read against Q*
            scale = _scale(qstar, *(_plane_values(q, g) for q, g in planes))
        fig = new_figure(4.6 * panels, 4.4)
        for k, ((q, g), m) in enumerate(zip(planes, moments, strict=True)):
            _qmap_panel(fig, fig.add_subplot(1, panels, k + 1), q, g, int(m["index"]), scale)
        if qstar is not None and scale is not None:
            gamma = float(r.setting("agent.gamma"))
            _qstar_panel(fig, fig.add_subplot(1, panels, panels), *planes[-1], qstar, scale,
                         gamma)
        sampling = r.setting("protocol.sampling")
        fig.suptitle(plain(f"{title}: Q of Moving Prototypes, seed {r.seed}"
                           + (f", {sampling} sampling" if sampling else "")))
        q0 = qs[-1]
        reduced = (f"the max over the {math.prod(q0.shape[2:])} action values of Q at each "
                   f"point of the {q0.names[0]} x {q0.names[1]} plane, with the leaf boxes and "
                   f"prototypes projected onto it" if q0.d > 2
                   else f"Q over {q0.names[0]} x {q0.names[1]}")
        which = {1: "its only /approx/snapshot", 2: "its first and last /approx/snapshot",
                 3: "its first, middle and last /approx/snapshot"}[len(moments)]
        caption = (f"The Moving Prototypes Q-function of run {r.path.name} ({title}, seed "
                   f"{r.seed}) at {len(moments)} moment{'s' if len(moments) > 1 else ''} "
                   f"({which}, at experience index "
                   f"{', '.join(str(m['index']) for m in moments)}), as in "
                   f"thesis figure 3.8: {reduced}. Colour: Q reconstructed from the snapshot "
                   f"(each grid point takes the multilinear interpolation of the corner "
                   f"prototypes of the leaf box that holds it; every grid point, or {GRID_MAX} "
                   f"evenly spaced per axis), "
                   + ("on one colour scale with the last panel, the true Q* from value "
                      "iteration on the known market at the run's gamma, so that a colour "
                      "differing from Q*'s at the same point is an error of the learned Q; "
                      if qstar is not None else "on each panel's own scale; ")
                   + "lines: the leaf boxes; dots: the prototypes.")
        return save(fig, out, name, f"Q-function with leaf boxes and prototypes, {title}",
                    caption)
    return None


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
    for k, task in enumerate(tasks):
        ax = fig.add_subplot(1, len(tasks), k + 1)
        for s, r, paths in chosen:
            p = paths.get(task)
            if p is None:
                continue
            ax.plot(p[:, 0], p[:, 1], color=s.colour, linestyle=s.linestyle, linewidth=1.2,
                    label=plain(f"{s.label}, seed {r.seed}"))
            ax.plot(p[0, 0], p[0, 1], marker="o", color=s.colour, markeredgecolor="black",
                    markersize=6, linestyle="none")
            ax.plot(p[-1, 0], p[-1, 1], marker="s", color=s.colour, markersize=4,
                    linestyle="none")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(plain(task))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.grid(alpha=0.3)
        if k == 0:
            legend(ax)
    fig.suptitle(plain(f"{title}: greedy trajectories after learning"))
    caption = (f"The worm's path (x, y) under the greedy policy after learning ({title}), one "
               f"panel per task ({', '.join(tasks)}), from the final /eval message of the "
               f"lowest-seed run of each series; circle: start, square: end; equal aspect.")
    return save(fig, out, name, f"Worm trajectories, {title}", caption)


# ------------------------------------------------------------------------------------ entry
def _groups(runs: list[Run]) -> dict[str, tuple[str, str, list[Run]]]:
    """The runs each set of figures is drawn from, by slug: (title, env, runs)."""
    groups: dict[str, tuple[str, str, list[Run]]] = {}
    for r in runs:
        if r.own_table:  # the capacity study has a figure of its own (capacity.py), and the
            continue  # 10-cent seller's runs log nothing to draw (experiments/seller_10cent.yaml)
        slug, title = _group(r)
        groups.setdefault(slug, (title, r.env, []))[2].append(r)
    return groups


def _draws(env: str) -> tuple[str, ...]:
    """The figures of one group, in the order they are drawn."""
    return ("learning_curves", "tuples", "q_function") + (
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
    for slug in sorted(groups):
        title, env, members = groups[slug]
        series = _series(members)
        for name in _draws(env):
            if progress is not None:
                progress.step(f"{name}_{slug}")
            if name == "learning_curves":
                fig = _learning_curves(slug, title, env, series, out, problems)
            elif name == "tuples":
                fig = _tuples(slug, title, series, out, logs)
            elif name == "q_function":
                fig = _q_function(slug, title, series, out, logs)
            else:
                fig = _trajectories(slug, title, series, out, logs)
            if fig is not None:
                figures.append(fig)
    return figures, problems + logs.problems()
