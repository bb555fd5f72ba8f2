"""The report's kit: what every table and figure of ``mpq report`` is made with.

Tables: a :class:`Table` is two pandas DataFrames with one row per group of runs:
``frame``, the formatted cells (``mean [low, high]``: mean and 95% bootstrap CI over seeds,
:func:`mpq_cli.report.stats.mean_ci`) written as Markdown and LaTeX, and ``data``, the raw
numbers (``<quantity>_mean``, ``_low``, ``_high`` and ``n_runs`` columns) written as CSV. A
:class:`Row` fills both side by side, :func:`frames` makes the two DataFrames, and
:func:`write_table` is the one writer. The rest are the cells and notes several tables share
(the method, tuning and seeds cells, the settings a group's runs differ in, ...).

Figures: one visual language, :data:`STYLE` (an ``.mplstyle`` file that :func:`style`
applies while the report draws), a colour per method (the registry's ``ApproxSpec.colour``)
with :func:`shades` of it for the series of one method, and labels in words
(:func:`series_label`); :func:`new_figure` and :func:`save` (``<out>/<name>.png`` at
:data:`DPI`, ``<out>/<name>.svg``, without dates, so the same runs give the same files, and
``<out>/<name>.csv``: :class:`Plotted`, exactly the numbers drawn), :func:`legend`,
:func:`log_axis` and :func:`plain`. Matplotlib is driven through
:class:`matplotlib.figure.Figure` only (no pyplot, no backend state) and imported when a
figure is first drawn.

The tables and figures themselves live in one module per family (``seller``, ``pendulum``,
``worm``, ``capacity``, and ``figures`` for the figures of every group of runs), listed in
order by :mod:`mpq_cli.report.catalog`. This module imports none of them.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib.resources import as_file, files
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from mpq_cli import registry as R
from mpq_cli.report.runs import Problem, Run, finite_number, flat_settings
from mpq_cli.report.stats import N_RESAMPLES, fmt_ci, fmt_num, mean_ci

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure as MplFigure

__all__ = ["CI_NOTE", "DPI", "LEGEND_CHAR_INCHES", "LEGEND_ROW_INCHES", "LINESTYLES",
           "MAX_LISTED_RUNS", "METHOD", "MISSING", "PLOTTED_COLUMNS", "STYLE", "TUNING_NOTE",
           "TUNING_TEXT", "Figure", "Plotted", "Row", "Table", "approx_order", "counts_by",
           "differences", "eval_values", "field_values", "frames", "group_notes", "legend",
           "log_axis", "method_cells", "method_colour", "name_runs", "new_figure", "plain",
           "plural", "rel_path", "save", "series_label", "setting_cell", "setting_words", "shades",
           "style", "suptitle", "tex", "thousands", "tuning_cell", "usable", "write_table"]

MISSING = "—"
METHOD = {name: spec.label for name, spec in R.APPROXES.items()}
"""What the tables call each registered approximator."""

CI_NOTE = (f"mean [95% CI] over seeds: percentile bootstrap of the mean "
           f"({N_RESAMPLES:,} resamples, fixed seed); no interval from a single seed")


@dataclass
class Table:
    """One table of the report."""

    name: str
    """File stem (``table4_1``)."""
    title: str
    frame: pd.DataFrame
    """Formatted cells (strings): the Markdown and LaTeX table."""
    data: pd.DataFrame
    """Raw numbers: the CSV table."""
    notes: list[str] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)
    """The runs counted in this table."""
    problems: list[Problem] = field(default_factory=list)
    """Runs that matched the table but could not be counted in it (and why)."""
    left_columns: int = 1
    """Leading columns aligned left (the group labels); the rest align right."""
    banner: str = ""
    """A line above the table (a quick report's warning, :mod:`mpq_cli.report.quick`)."""
    listed: dict[str, list[str]] = field(default_factory=dict)
    """Lists of run directories its notes point to, by stem: written as
    ``<name>_<stem>.csv`` beside the table (:func:`name_runs`)."""

    def markdown(self, level: int = 2, heading: bool = True) -> str:
        """The table as Markdown: a heading, its banner, the table, its notes as a list."""
        parts = [f"{'#' * level} {self.title}\n"] if heading else []
        if self.banner:
            parts.append(f"{self.banner}\n")
        shown = self.frame.map(lambda s: str(s).replace("|", "\\|"))
        align = ["left" if i < self.left_columns else "right"
                 for i in range(len(shown.columns))]
        parts.append(shown.to_markdown(index=False, colalign=align, disable_numparse=True) + "\n")
        if self.notes:
            parts.append("\n".join(f"- {n}" for n in self.notes) + "\n")
        return "\n".join(parts)

    def latex(self) -> str:
        """The table as a LaTeX ``table`` (booktabs rules), its notes under the tabular."""
        shown = self.frame.map(lambda s: tex(str(s)))
        shown.columns = [tex(str(c)) for c in shown.columns]
        fmt = "".join("l" if i < self.left_columns else "r" for i in range(len(shown.columns)))
        caption = tex(self.title) + (" (quick runs)" if self.banner else "")
        body = shown.to_latex(index=False, escape=False, column_format=fmt,
                              caption=caption, label=f"tab:{self.name}")
        if self.banner:
            body = body.replace("\\begin{tabular}", "{\\footnotesize\\textbf{"
                                + tex(self.banner.replace("**", "")) + "}\\par}\n"
                                "\\begin{tabular}", 1)
        if self.notes:
            notes = "\n".join(f"\\par {tex(n)}" for n in self.notes)
            body = body.replace("\\end{table}",
                                f"\\smallskip\n{{\\footnotesize\n{notes}\\par}}\n\\end{{table}}")
        return (f"% {tex(self.title)}\n% written by mpq report; needs \\usepackage{{booktabs}}\n"
                + body)


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
        "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
        "^": r"\textasciicircum{}", "—": "---", "–": "--", "−": "$-$", "×": r"$\times$",
        "≥": r"$\geq$", "≤": r"$\leq$", "<": "$<$", ">": "$>$", "†": r"\textdagger{}",
        "≈": r"$\approx$", "`": ""}


def tex(s: str) -> str:
    """``s`` as LaTeX text: special characters escaped, the non-ASCII symbols the tables use
    as math or text commands (so pdflatex needs nothing beyond booktabs)."""
    return "".join(_TEX.get(ch, ch) for ch in s)


def write_table(table: Table, out_dir: str | Path) -> dict[str, Path]:
    """Write ``table`` as ``<out_dir>/<name>.md``, ``.tex`` and ``.csv``; the paths by
    format (``"md"``, ``"tex"``, ``"csv"``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"{table.name}.{ext}" for ext in ("md", "tex", "csv")}
    paths["md"].write_text(table.markdown(level=1))
    paths["tex"].write_text(table.latex())
    table.data.to_csv(paths["csv"], index=False)
    for stem, runs in table.listed.items():
        paths[stem] = out / f"{table.name}_{stem}.csv"
        pd.DataFrame({"run": runs}).to_csv(paths[stem], index=False)
    return paths


MAX_LISTED_RUNS = 3
"""Most run directories a note names in its text; more go to a CSV beside the table."""


def name_runs(runs: Sequence[Run], root: Path | None, table: str, stem: str,
              listed: dict[str, list[str]]) -> str:
    """How a note of table ``table`` points to ``runs``: their directories, up to
    :data:`MAX_LISTED_RUNS` of them, else the CSV that lists them (``<table>_<stem>.csv``,
    put in ``listed`` for :func:`write_table`)."""
    paths = [rel_path(r.path, root) for r in runs]
    if len(paths) <= MAX_LISTED_RUNS:
        return ", ".join(f"`{p}`" for p in paths)
    listed[stem] = paths
    return f"their directories are listed in `{table}_{stem}.csv`"


# ------------------------------------------------------------------------------ helpers
def rel_path(path: Path, root: Path | None) -> str:
    """``path`` relative to ``root`` as found under it (a run read through a symlink by
    the link's path), else as resolved, else as it is."""
    if root is not None:
        for p, r in ((path, root), (path.resolve(), root.resolve())):
            try:
                return p.relative_to(r).as_posix() or "."
            except ValueError:
                pass
    return path.as_posix()


class Row:
    """One table row: the formatted cells and the raw numbers, filled side by side."""

    def __init__(self) -> None:
        self.shown: dict[str, str] = {}
        self.raw: dict[str, Any] = {}

    def put(self, column: str, text: str, **raw: Any) -> None:
        self.shown[column] = text
        self.raw.update(raw)

    def ci(self, column: str, key: str, values: Iterable[Any], digits: int, *,
           scale: float = 1.0, shift: float = 0.0,
           plain_if_constant: bool = False) -> tuple[float, float, float]:
        """Mean and CI of ``values`` mapped by ``shift + scale * x`` (a decreasing map swaps
        the bounds): raw ``<key>_mean/_low/_high``, cell ``mean [low, high]``."""
        m, lo, hi = mean_ci(values)
        m, lo, hi = shift + scale * m, shift + scale * lo, shift + scale * hi
        if scale < 0:
            lo, hi = hi, lo
        self.raw.update({f"{key}_mean": m, f"{key}_low": lo, f"{key}_high": hi})
        if plain_if_constant and not math.isnan(lo) and lo == hi:
            self.shown[column] = fmt_num(m, digits)
        else:
            self.shown[column] = fmt_ci(m, lo, hi, digits)
        return m, lo, hi


_COUNTS = ("n_runs", "min_samples", "batch_size", "extra_iterations", "experiences", "balanced",
           "thesis_experiences", "thesis_steps")
"""Raw columns of whole numbers: integers in the CSV even where a row has none."""


def frames(rows: Sequence[Row]) -> tuple[pd.DataFrame, pd.DataFrame]:
    shown = pd.DataFrame([r.shown for r in rows]).fillna(MISSING)
    raw = pd.DataFrame([r.raw for r in rows])
    for c in _COUNTS:
        if c in raw.columns:
            raw[c] = raw[c].astype("Int64")
    return shown, raw


def eval_values(runs: Iterable[Run], key: str) -> list[float]:
    return [v for r in runs if (v := finite_number(r.eval.get(key))) is not None]


def field_values(runs: Iterable[Run], key: str) -> list[float]:
    return [v for r in runs if (v := finite_number(r.summary.get(key))) is not None]


def usable(runs: Iterable[Run], keys: Sequence[str], title: str,
           problems: list[Problem]) -> list[Run]:
    """The runs whose eval has a number for every key; the others become problems."""
    ok = []
    for r in runs:
        lacking = [k for k in keys if finite_number(r.eval.get(k)) is None]
        if lacking:
            problems.append(Problem(r.path, f"{title}: eval has no {', '.join(lacking)}"))
        else:
            ok.append(r)
    return ok


_IGNORED = ("seed", "logger.")


def differences(runs: Sequence[Run], skip: Sequence[str] = ()) -> str:
    """``"approx.batch_size (100, 150); agent.gamma (0.5, 0.7)"``: the resolved settings
    the runs of one group do not share (seed, logger and ``skip`` aside); "" if none."""
    if len(runs) < 2:
        return ""
    values: dict[str, set[str]] = {}
    flats = [flat_settings(r.config) for r in runs]
    keys = {k for f in flats for k in f}
    for k in sorted(keys):
        if k.startswith(_IGNORED) or k in skip:
            continue
        vs = {f.get(k, "(unset)") for f in flats}
        if len(vs) > 1:
            values[k] = vs
    parts = []
    for k, vs in list(values.items())[:6]:
        shown = sorted(vs)
        more = f", … {len(shown) - 4} more" if len(shown) > 4 else ""
        parts.append(f"{k} ({', '.join(shown[:4])}{more})")
    if len(values) > 6:
        parts.append(f"and {len(values) - 6} more settings")
    return "; ".join(parts)


def group_notes(label: str, runs: Sequence[Run], skip: Sequence[str] = ()) -> list[str]:
    notes = []
    diff = differences(runs, skip)
    if diff:
        notes.append(f"{label}: the runs differ in {diff}.")
    dup = sorted(s for s, c in Counter(r.seed for r in runs).items() if c > 1)
    if dup:
        notes.append(f"{label}: several runs share seed {', '.join(map(str, dup))} "
                     f"(each counts as one sample).")
    return notes


def plural(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"


def tuning_cell(runs: Sequence[Run]) -> str | None:
    """The per-problem settings file the runs composed (``conf/tuning/<env>_<approx>.yaml``,
    summary.json's ``tuning``): "none" where they composed none, several names where the
    group mixes them; None for no runs."""
    names = sorted({r.tuning or "none" for r in runs})
    return ", ".join(names) if names else None


def method_cells(row: Row, approx: str, g: Sequence[Run], key: str = "method") -> None:
    """The cells that start a method's row: its name (raw ``key``), the tuning file its runs
    composed and the number of seeds."""
    row.put("method", METHOD.get(approx, approx), **{key: approx})
    tuning = tuning_cell(g)
    row.put("tuning", tuning or MISSING, tuning=tuning)
    row.put("seeds", str(len(g)), n_runs=len(g))


def setting_cell(row: Row, column: str, g: Sequence[Run], key: str, raw_key: str) -> None:
    """A cell of the whole-number setting ``key`` the group's runs used: one value, or
    several joined (raw: the int, or the values joined by ";"; None where no run sets it)."""
    vals = sorted({int(v) for r in g if (v := finite_number(r.setting(key))) is not None})
    row.put(column, ", ".join(f"{v:,}" for v in vals) or MISSING,
            **{raw_key: vals[0] if len(vals) == 1 else ";".join(map(str, vals)) or None})


TUNING_TEXT = ("the per-problem settings file each group's runs composed "
               "(conf/tuning/<env>_<approx>.yaml, summary.json's tuning; \"none\": the "
               "method's defaults). docs/decisions.md D52 says what each one sets and why.")
"""What a tuning cell is (the capacity tables, with one note for every N, quote it)."""

TUNING_NOTE = f"Tuning: {TUNING_TEXT}"


def counts_by(runs: Sequence[Run], key: Callable[[Run], str]) -> str:
    """``"Moving Prototypes 5, explicit table 5"``: the runs counted by ``key``, in the order
    first met."""
    c = Counter(key(r) for r in runs)
    return ", ".join(f"{k} {v}" for k, v in c.items())


def approx_order(a: str) -> tuple[int, str]:
    """The pendulum's and worm's row order: Moving Prototypes, LSPI, then the rest by name."""
    return ({"moving": 0, "lspi": 1}.get(a, 2), a)


# ------------------------------------------------------------------------------ figures
DPI = 150


@dataclass
class Figure:
    """One figure of the report, written as PNG and SVG, with the CSV of what it draws."""

    name: str
    """File stem, e.g. ``learning_curves_seller``."""
    title: str
    caption: str
    """One sentence: what the figure shows (REPORT.md prints it under the figure)."""
    files: list[Path] = field(default_factory=list)
    """The written files (``<out>/<name>.png``, ``.svg`` and ``.csv``)."""


PLOTTED_COLUMNS = ("panel", "series", "method", "x", "mean", "low", "high", "seeds", "colour",
                   "style")
"""The columns of every figure's CSV, in order (a figure may add its own after them)."""


class Plotted:
    """What one figure draws, row by row: one row per drawn point of each series (its
    ``mean``, the 95% interval ``low``/``high`` where one is drawn, the ``seeds`` behind it),
    with the series' colour and line style, so the CSV beside the figure holds exactly its
    numbers and says which line is which."""

    def __init__(self) -> None:
        self.parts: list[pd.DataFrame] = []

    def add(self, series: str, method: str, x: Any, mean: Any, low: Any = math.nan,
            high: Any = math.nan, seeds: Any = 1, *, colour: Any = "", style: str = "",
            panel: str = "", **extra: Any) -> None:
        """Rows for the points ``x`` (a number or an array, the others broadcast to it)."""
        import numpy as np
        from matplotlib.colors import to_hex

        xs = np.atleast_1d(np.asarray(x, dtype=np.float64))
        cols: dict[str, Any] = {"panel": panel, "series": series, "method": method, "x": xs}
        for k, v in {"mean": mean, "low": low, "high": high, "seeds": seeds, **extra}.items():
            cols[k] = np.broadcast_to(np.asarray(v), xs.shape)
        cols.update(colour=to_hex(colour) if colour != "" else "", style=style)
        self.parts.append(pd.DataFrame(cols, index=range(len(xs))))

    def frame(self) -> pd.DataFrame:
        df = pd.concat(self.parts, ignore_index=True) if self.parts else pd.DataFrame()
        extra = [c for c in df.columns if c not in PLOTTED_COLUMNS]
        for c in PLOTTED_COLUMNS:
            if c not in df.columns:
                df[c] = math.nan
        if len(df):
            df["seeds"] = df["seeds"].astype("Int64")
        return df[[*PLOTTED_COLUMNS, *extra]]


LINESTYLES = ("-", "--", ":", "-.")
"""The line styles a method's configurations take in turn (their colours are shades)."""

STYLE = "mpq.mplstyle"
"""The report's matplotlib style, a file of this package: fonts, grid, spines, margins."""


@contextmanager
def style() -> Iterator[None]:
    """Draw in the report's style (:data:`STYLE`): matplotlib's rcParams from the file for
    the duration of the block (every figure is drawn and saved inside one)."""
    import matplotlib as mpl

    with as_file(files(__package__) / STYLE) as path, mpl.rc_context(fname=str(path)):
        yield


def method_colour(approx: str) -> str:
    """The colour of ``approx`` in every figure: its registered ``ApproxSpec.colour``
    (grey for a method the registry does not know)."""
    spec = R.APPROXES.get(approx)
    return spec.colour if spec is not None else "tab:gray"


def shades(colour: Any, n: int) -> list[tuple[float, float, float]]:
    """``n`` distinct shades of ``colour``, dark to light (the colour itself when ``n`` is
    1): the series of one method keep its hue and differ in lightness."""
    from matplotlib.colors import to_rgb

    base = to_rgb(colour)
    if n <= 1:
        return [base]
    out = []
    half = min(0.5, 0.2 * (n - 1))  # few series: shades near the colour; many: a wider span
    for k in range(n):
        t = -0.05 - half + 2 * half * k / (n - 1)  # below 0 mixes in black, above 0 white
        if t < 0:
            out.append(tuple(c * (1 + t) for c in base))
        else:
            out.append(tuple(c + (1 - c) * t for c in base))
    return out  # type: ignore[return-value]


_WORDS = {"online": "on-line", "offline": "off-line"}


def setting_words(key: str, value: Any) -> str:
    """One setting in words: ``approx.batch_size=100`` reads "batch size 100",
    ``protocol.sampling="uniform"`` reads "uniform sampling", a boolean "stop early" or
    "no stop early"."""
    name = key.rsplit(".", 1)[-1].replace("_", " ")
    if isinstance(value, bool):
        return name if value else f"no {name}"
    if isinstance(value, int | float):
        return f"{name} {value:,}" if isinstance(value, int) else f"{name} {value:g}"
    if value is None:
        return f"no {name}"
    text = str(value)
    return f"{_WORDS.get(text, text)} {name}"


def series_label(approx: str, settings: Sequence[str] = (), seeds: int | None = None) -> str:
    """A legend label in words: "Moving Prototypes · uniform sampling (10 seeds)"."""
    text = " · ".join([METHOD.get(approx, approx), *settings])
    if seeds is not None:
        text += f" ({plural(seeds, 'seed')})"
    return text


def new_figure(width: float, height: float) -> MplFigure:
    """A figure of ``width`` x ``height`` inches, laid out by matplotlib's constrained
    layout, on no global backend."""
    from matplotlib.figure import Figure as MplFigure

    return MplFigure(figsize=(width, height), layout="constrained")


def save(fig: MplFigure, out: Path, name: str, title: str, caption: str,
         plotted: Plotted | None = None) -> Figure:
    """Write ``fig`` as ``<out>/<name>.png`` (:data:`DPI`) and ``.svg``, neither with a date
    or software stamp, and ``plotted`` as ``<out>/<name>.csv``; return it as the report's
    :class:`Figure`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    files = [out / f"{name}.png", out / f"{name}.svg"]
    fig.savefig(files[0], dpi=DPI, metadata={"Software": None})
    fig.set_layout_engine("none")  # keep the laid-out positions: no second layout pass
    fig.savefig(files[1], metadata={"Date": None})
    if plotted is not None:
        files.append(out / f"{name}.csv")
        plotted.frame().to_csv(files[-1], index=False)
    return Figure(name, title, caption, files)


def log_axis(ax: Axes, which: str = "x") -> None:
    """``ax``'s ``which`` axis ("x" or "y") on a log scale that reads: major ticks at 1, 2 and
    5 times each power of ten, labelled as plain numbers (100, 200, 500, 1,000), and no
    minor labels, which collide on a short decade (``3x10^1 4x10^1``)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis = ax.xaxis if which == "x" else ax.yaxis
    (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}" if v >= 1 else f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def thousands(ax: Axes, which: str = "x") -> None:
    """``ax``'s ``which`` axis labelled as plain numbers with thousands separators
    (10,000 and 1,900,000, not 10000 or an offset ``1e6``)."""
    from matplotlib.ticker import FuncFormatter

    axis = ax.xaxis if which == "x" else ax.yaxis
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}" if abs(v) >= 1000
                                           else f"{v:g}"))


TITLE_CHARS_PER_INCH = 10.5
"""About how many characters of a figure's title fit in an inch of its width."""


def suptitle(fig: MplFigure, text: str) -> None:
    """The figure's title, drawn as plain text and wrapped to the figure's width."""
    import textwrap

    fig.suptitle(plain(textwrap.fill(text, int(fig.get_figwidth() * TITLE_CHARS_PER_INCH))))


def plain(text: str) -> str:
    """Text drawn as it is (matplotlib would read ``$...$`` as mathtext)."""
    return text.replace("$", r"\$")


LEGEND_INSIDE = 4
"""Most legend entries drawn inside the axes; more go to the right of them, off the data."""
LEGEND_ROW_INCHES = 0.2
LEGEND_CHAR_INCHES = 0.065
"""About the height of one legend row and the width of one label character ("small")."""


def legend(ax: Axes) -> None:
    """The legend of ``ax``: inside the axes up to :data:`LEGEND_INSIDE` entries, beside
    them (the figure widened to keep the axes' width) beyond."""
    handles, labels = ax.get_legend_handles_labels()
    if len(handles) > LEGEND_INSIDE:
        # beside the axes, in as many columns as its height needs, the figure widened by
        # about the legend's width so that the axes keep theirs
        from matplotlib.figure import Figure as _MplFigure

        fig = ax.get_figure()
        ncol = 1
        if isinstance(fig, _MplFigure):
            rows = max(1, int((fig.get_figheight() - 0.8) / LEGEND_ROW_INCHES))
            ncol = -(-len(handles) // rows)
            fig.set_figwidth(fig.get_figwidth()
                             + ncol * (0.6 + LEGEND_CHAR_INCHES * max(map(len, labels))))
        ax.legend(fontsize="small", frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  ncol=ncol)
    elif handles:
        ax.legend(fontsize="small", frameon=False)

