"""``mpq report DIR [--out OUT]``: the thesis's tables and the figures from the runs under DIR.

Writes ``OUT/tables/<name>.{md,tex,csv}``, the figures under ``OUT/figures/`` (by
:func:`mpq_cli.report.catalog.make_figures`) and ``OUT/REPORT.md``, which embeds the Markdown
tables, links every table file and figure by relative path, counts the runs per environment
and approximator, and names every run left out of the numbers with why. OUT defaults to
``DIR/report``.

Exit codes: 0 the report is written; 1 nothing to report, or the report is incomplete: no
run at all under DIR (one line on stderr, nothing written), no usable run (every run found
is left out; REPORT.md lists them with why) or the figures failed (REPORT.md says why); 2
DIR is missing or not a directory, or OUT cannot be made or written (one line on stderr;
OUT is checked before anything is written).

Nothing from a result file is executed: runs are read by :func:`mpq_cli.report.runs.load_runs`
(JSON, safe YAML, the MCAP reader).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mpq_cli.config import PROGRESS_MODES
from mpq_cli.report import catalog
from mpq_cli.report.catalog import TABLES, TableSpec, build_tables
from mpq_cli.report.kit import Figure, Table, rel_path, write_table
from mpq_cli.report.progress import Progress, check_mode
from mpq_cli.report.quick import BANNER, is_quick
from mpq_cli.report.runs import Problem, Run, load_runs
from mpq_cli.report.stats import N_RESAMPLES

__all__ = ["EXIT_INCOMPLETE", "EXIT_OK", "EXIT_USAGE", "PROGRESS_MODES", "NoRunsError",
           "Progress", "ReportError", "ReportResult", "build_report", "report", "report_main"]

EXIT_OK = 0
EXIT_INCOMPLETE = 1
EXIT_USAGE = 2

REPORT = "REPORT.md"


class ReportError(Exception):
    """The report cannot be made (DIR missing, OUT not writable): a one-line message."""


class NoRunsError(ReportError):
    """Nothing under DIR looks like a run (no ``summary.json``, ``run.mcap`` or
    ``config.yaml``): nothing is written."""


@dataclass
class ReportResult:
    """What :func:`build_report` wrote and found."""

    path: Path
    """``OUT/REPORT.md``."""
    runs: list[Run]
    problems: list[Problem]
    """Runs the loader left out of the numbers (and symlink loops it did not follow,
    ``Problem.run`` False)."""
    tables: list[Table]
    skipped: list[TableSpec]
    figures: list[Figure]
    figure_problems: list[Problem] = field(default_factory=list)
    figure_error: str | None = None
    """Why ``make_figures`` failed, if it raised."""
    table_files: dict[str, dict[str, Path]] = field(default_factory=dict)
    quick: bool = False
    """Whether the runs came from ``mpq reproduce --quick`` (:mod:`mpq_cli.report.quick`)."""

    @property
    def complete(self) -> bool:
        return bool(self.runs) and self.figure_error is None

    @property
    def left_out(self) -> list[Problem]:
        """The runs left out of the numbers (``problems`` but the symlink loops)."""
        return [p for p in self.problems if p.run]


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


def _check_out(dest: Path) -> None:
    """ReportError unless ``dest`` can be made (or written into), before anything is
    written: the check of ``mpq run``'s output directory, whose probe leaves nothing.
    The message names ``--out`` even for the default ``DIR/report``: it is the remedy."""
    from mpq_cli.app import check_output_dir
    from mpq_cli.config import ConfigError

    try:
        check_output_dir("--out", str(dest))
    except ConfigError as exc:
        raise ReportError(str(exc)) from None


def build_report(root: str | Path, out: str | Path | None = None,
                 progress: str = "auto") -> ReportResult:
    """Read the runs under ``root``, write the tables, figures and ``REPORT.md`` into
    ``out`` (default ``root/report``) and return what was written, with a progress bar on
    stderr as ``progress`` says (:class:`Progress`; the files do not depend on it). Raises
    :class:`ReportError` if ``root`` is not a directory or ``out`` cannot be written, and
    :class:`NoRunsError`, writing nothing, if nothing under ``root`` looks like a run."""
    check_mode(progress)  # a caller's mistake: before anything is read
    base = Path(root)
    if not base.exists():
        raise ReportError(f"{base}: no such directory")
    if not base.is_dir():
        raise ReportError(f"{base}: not a directory")
    dest = Path(out) if out is not None else base / "report"
    runs, problems = load_runs(base)
    if not runs and not any(p.run for p in problems):  # nothing that looks like a run:
        raise NoRunsError(f"no runs under {base} (no summary.json, run.mcap or config.yaml "
                          f"in it or below); nothing written")  # nothing to write, whatever OUT
    _check_out(dest)
    try:
        (dest / "tables").mkdir(parents=True, exist_ok=True)
        (dest / "figures").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{dest}: cannot write the report ({_one_line(exc)})") from None

    # steps of a second or two where they can be: the runs' summaries are read in one (0.1 s
    # for a quick reproduce's 54), each table and each figure is one, and each point of the
    # capacity oracle (2 s)
    bar = Progress(progress, 1 + len(TABLES) + catalog.figure_steps(runs))
    try:
        bar.done(1, f"{len(runs) + sum(p.run for p in problems)} runs read")
        return _write(base, dest, runs, problems, bar)
    finally:
        bar.close()


def _write(base: Path, dest: Path, runs: list[Run], problems: list[Problem],
           bar: Progress) -> ReportResult:
    """The tables, figures and REPORT.md of ``runs`` into ``dest`` (see build_report)."""
    tables, skipped = build_tables(runs, base, bar)
    result = ReportResult(dest / REPORT, runs, problems, tables, skipped, [],
                          quick=is_quick(base))
    for t in tables:
        t.banner = BANNER if result.quick else ""
    try:
        for t in tables:
            result.table_files[t.name] = write_table(t, dest / "tables")
        for spec in skipped:  # a table no run matches any more: no stale files beside it
            for ext in ("md", "tex", "csv"):
                (dest / "tables" / f"{spec.name}.{ext}").unlink(missing_ok=True)
    except OSError as exc:
        raise ReportError(f"{dest}: cannot write the tables ({_one_line(exc)})") from None

    try:
        figs, fig_problems = catalog.make_figures(runs, dest / "figures", bar)
        result.figures, result.figure_problems = list(figs), list(fig_problems)
    except Exception as exc:  # noqa: BLE001 - the tables stand without the figures
        result.figure_error = _one_line(exc)
    try:
        (dest / "figures").rmdir()  # only if empty: no figures, no directory
    except OSError:
        pass
    try:
        result.path.write_text(render(result, base))
    except OSError as exc:
        raise ReportError(f"{result.path}: cannot write ({_one_line(exc)})") from None
    return result


def report(root: str | Path, out: str | Path | None = None, progress: str = "auto") -> Path:
    """Write the report of the runs under ``root`` into ``out`` (default ``root/report``)
    and return the path of ``REPORT.md`` (see :func:`build_report`)."""
    return build_report(root, out, progress).path


# ------------------------------------------------------------------------------ REPORT.md
def _rel(path: Path, root: Path) -> str:
    return rel_path(path, root)


def _link(target: Path, start: Path) -> str:
    """``target`` relative to ``start``, as a Markdown link target (spaces escaped)."""
    rel = Path(os.path.relpath(target.resolve(), start.resolve())).as_posix()
    return rel.replace(" ", "%20")


def _cell(s: str) -> str:
    return " ".join(s.split()).replace("|", "\\|")


def _problem_rows(problems: Sequence[Problem], root: Path, what: str = "run") -> list[str]:
    rows = [f"| {what} | reason |", "|:--|:--|"]
    for p in problems:
        rows.append(f"| `{_cell(_rel(p.path, root)).replace('`', '')}` | {_cell(p.reason)} |")
    return rows


def render(result: ReportResult, root: Path) -> str:
    """The text of ``REPORT.md``."""
    out = result.path.parent
    runs = result.runs
    lines = ["# mpq report: quick runs" if result.quick else "# mpq report", ""]
    if result.quick:
        lines += [BANNER, ""]
    lines.append(f"Runs under `{root}`: {len(runs)} counted, {len(result.left_out)} left out "
                 f"of the numbers (listed at the end).")
    lines.append("")
    if not runs:
        lines += ["**No usable runs were found under this directory**, so there are no tables "
                  "or figures. A run is a directory with a `summary.json` whose status is "
                  "`complete` (written by `mpq run`).", ""]
    else:
        lines += [f"Numbers are means over seeds with 95% confidence intervals, `mean [low, "
                  f"high]`: percentile bootstrap of the mean ({N_RESAMPLES:,} resamples, "
                  f"fixed seed, so the report is deterministic); a single seed gets no "
                  f"interval. The thesis's own numbers stand in the *thesis* columns.", ""]
        lines += ["## Runs counted", "", "| env | approx | runs | experiments |",
                  "|:--|:--|--:|:--|"]
        by: dict[tuple[str, str], list[Run]] = {}
        for r in runs:
            by.setdefault((r.env, r.approx), []).append(r)
        for (env, approx), g in sorted(by.items()):
            exp = Counter(r.experiment or "(unlabelled)" for r in g)
            lines.append(f"| {env} | {approx} | {len(g)} | "
                         f"{', '.join(f'{k} ({v})' for k, v in sorted(exp.items()))} |")
        lines.append("")
        in_table = {r.path for t in result.tables for r in t.runs}
        spare = [r for r in runs if r.path not in in_table]
        if spare:
            c = Counter((r.env, r.approx, r.experiment or "(unlabelled)") for r in spare)
            lines += [f"{len(spare)} counted run(s) are in no table: "
                      + ", ".join(f"{e}/{a} [{x}] × {n}" for (e, a, x), n in sorted(c.items()))
                      + ".", ""]

    lines += ["## Tables", ""]
    built = {t.name: t for t in result.tables}
    for spec in TABLES:
        if spec.name in built:
            files = result.table_files.get(spec.name, {})
            links = " · ".join(f"[{label}]({_link(files[ext], out)})"
                               for ext, label in (("md", "Markdown"), ("tex", "LaTeX"),
                                                  ("csv", "CSV")) if ext in files)
            lines.append(f"- {spec.title}: {links}")
        else:
            lines.append(f"- {spec.title}: no runs")
    lines.append("")
    for t in result.tables:
        files = result.table_files.get(t.name, {})
        lines.append(t.markdown(level=3).rstrip("\n"))
        if files:
            lines += ["", "Files: " + ", ".join(f"[{p.name}]({_link(p, out)})"
                                                for p in files.values())]
        lines.append("")

    lines += ["## Figures", ""]
    if result.figure_error is not None:
        lines += [f"**The figures could not be made** ({_cell(result.figure_error)}); the "
                  f"tables above do not depend on them.", ""]
    elif not result.figures:
        lines += ["No figures: these runs allow none.", ""]
    for fig in result.figures:
        fig_files = [Path(f) for f in fig.files]
        lines += [f"### {fig.title}", ""]
        image = next((f for f in fig_files if f.suffix.lower() == ".png"), None) or \
            next((f for f in fig_files if f.suffix.lower() in (".svg", ".jpg", ".jpeg")), None)
        if image is not None:
            lines += [f"![{fig.title}]({_link(image, out)})", ""]
        text = fig.caption.strip()
        if fig_files:
            text += (" " if text else "") + "Files: " + ", ".join(
                f"[{f.name}]({_link(f, out)})" for f in fig_files) + "."
        if text:
            lines += [text, ""]

    lines += ["## Left out of the numbers", ""]
    if result.left_out:
        lines += ["Runs that could not be read, did not finish or have no headline result; "
                  "none of their numbers are in the tables or figures.", ""]
        lines += _problem_rows(result.left_out, root) + [""]
    else:
        lines += ["No run under the directory was left out.", ""]
    loops = [p for p in result.problems if not p.run]
    if loops:
        lines += ["Symlinks not followed:", ""]
        lines += _problem_rows(loops, root, "link") + [""]
    table_problems = [(t, p) for t in result.tables for p in t.problems]
    if table_problems:
        lines += ["Runs read but left out of one table:", ""]
        lines += _problem_rows([p for _, p in table_problems], root) + [""]
    if result.figure_problems:
        lines += ["Runs or MCAP files the figures could not use:", ""]
        lines += _problem_rows(result.figure_problems, root) + [""]
    return "\n".join(lines).rstrip("\n") + "\n"


# ------------------------------------------------------------------------------ command line
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mpq report",
        description="Rebuild the thesis's tables and figures from the runs under DIR: "
        "OUT/REPORT.md, OUT/tables/*.{md,tex,csv}, OUT/figures/.")
    p.add_argument("dir", metavar="DIR", help="a directory of runs (searched recursively)")
    p.add_argument("--out", metavar="OUT", default=None,
                   help="where to write the report (default: DIR/report)")
    return p


def report_main(argv: Sequence[str] | None = None) -> int:
    """``mpq report DIR [--out OUT]``; the exit code (module docstring)."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        result = build_report(args.dir, args.out)
    except NoRunsError as exc:  # not a usage error: the directory is there, and empty
        sys.stderr.write(f"mpq report: {exc}\n")
        return EXIT_INCOMPLETE
    except ReportError as exc:
        sys.stderr.write(f"mpq report: error: {exc}\n")
        return EXIT_USAGE
    print(f"wrote {result.path}: {len(result.runs)} runs, {len(result.tables)} tables, "
          f"{len(result.figures)} figures; {len(result.left_out)} runs left out")
    if not result.runs:
        sys.stderr.write(f"mpq report: no usable runs under {args.dir} (REPORT.md says so)\n")
        return EXIT_INCOMPLETE
    if result.figure_error is not None:
        sys.stderr.write(f"mpq report: the figures failed ({result.figure_error}); "
                         f"the tables are written\n")
        return EXIT_INCOMPLETE
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(report_main())
