"""``mpq report DIR [--out OUT]``: the thesis's tables and the figures from the runs under DIR.

Writes ``OUT/tables/<name>.{md,tex,csv}``, the figures under ``OUT/figures/`` (by
:func:`mpq_cli.report.catalog.make_figures`) and ``OUT/REPORT.md``, which embeds the Markdown
tables, links every table file and figure by relative path, counts the runs per environment
and approximator, and names every run left out of the numbers with why. OUT defaults to
``DIR/report``.

OUT holds this report's files only: the report is built in a new folder beside OUT
(``.OUT.<random>.tmp``) and moved into place once REPORT.md is written, the old OUT renamed
aside first and then removed; so a report that fails or is interrupted leaves the previous
one whole (and no temporary folder, unless it is killed outright), and the figures of runs
removed since are gone. An OUT that holds anything but a report's ``REPORT.md``,
``tables/`` and ``figures/`` is not replaced (exit 2). OUT and such temporary folders are
never searched for runs.

Exit codes: 0 the report is written; 1 nothing to report, or the report is incomplete: no
run at all under DIR (one line on stderr, nothing written), no usable run (every run found
is left out; REPORT.md lists them with why) or the figures failed (REPORT.md says why); 2
DIR is missing or not a directory, or OUT cannot be made or written, or holds other files
than a report's (one line on stderr; OUT is checked before anything is written).

Nothing from a result file is executed: runs are read by :func:`mpq_cli.report.runs.load_runs`
(JSON, safe YAML, the MCAP reader).
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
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
from mpq_cli.runlock import ClaimHeld, DirClaim

__all__ = ["EXIT_INCOMPLETE", "EXIT_OK", "EXIT_USAGE", "PROGRESS_MODES", "NoRunsError",
           "Progress", "ReportError", "ReportResult", "build_report", "report", "report_main"]

EXIT_OK = 0
EXIT_INCOMPLETE = 1
EXIT_USAGE = 2

REPORT = "REPORT.md"

PROVENANCE = "provenance.csv"
"""Beside REPORT.md when ``mpq reproduce`` made the runs: each run and the invocation that
made it."""

OWN = (REPORT, "tables", "figures", PROVENANCE)
"""What a report folder holds: an OUT that holds anything else is not replaced."""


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
    made_by: dict[Path, str] = field(default_factory=dict)
    """Each run ``mpq reproduce`` made: when the invocation that made it started."""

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


def _claim(dest: Path) -> DirClaim:
    """This report's claim on ``dest`` (``.<OUT>.claim`` beside it, since OUT itself is
    replaced whole): a second report into the same OUT is refused while this one runs."""
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        return DirClaim(dest.parent / f".{dest.name}.claim", "mpq report")
    except ClaimHeld as exc:
        raise ReportError(f"--out: {dest}: {exc}; wait for it, or choose another --out") \
            from None
    except OSError as exc:
        raise ReportError(f"--out: cannot make {dest.parent}: {_one_line(exc)}") from None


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
    if dest.is_dir():
        other = sorted(p.name for p in dest.iterdir() if p.name not in OWN)
        if other:
            shown = ", ".join(other[:5]) + (f" and {len(other) - 5} more" if len(other) > 5
                                            else "")
            raise ReportError(f"--out: {dest} holds files that are not a report's ({shown}); "
                              f"the report replaces its folder whole, so choose another "
                              f"--out or move them")


def _temporaries(dest: Path) -> list[Path]:
    """The folders a report into ``dest`` builds in or renames aside (``.<name>.*.tmp``,
    ``.<name>.*.old``), there now: left by a report killed outright."""
    if not dest.parent.is_dir():
        return []
    return [p for p in dest.parent.iterdir() if p.name.startswith(f".{dest.name}.")
            and p.suffix in (".tmp", ".old") and p.is_dir()]


def _sibling(dest: Path, suffix: str) -> Path:
    """A name beside ``dest`` that is not taken, ``.<name>.<random><suffix>``."""
    while True:
        p = dest.parent / f".{dest.name}.{secrets.token_hex(4)}{suffix}"
        if not os.path.lexists(p):
            return p


def _new_folder(dest: Path) -> Path:
    """A new empty folder beside ``dest`` to build the report in (made as ``mkdir`` makes
    one, so with the permissions OUT would have had)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    while True:
        p = _sibling(dest, ".tmp")
        try:
            p.mkdir()
            return p
        except FileExistsError:
            continue


def _replace(dest: Path, new: Path) -> None:
    """``new`` in place of ``dest``: the old folder renamed aside, the new one renamed in,
    then the old one removed (two renames in one folder: the old report stands until the
    new one is whole)."""
    old = None
    if os.path.lexists(dest):
        old = _sibling(dest, ".old")
        os.replace(dest, old)
    try:
        os.replace(new, dest)
    except BaseException:  # an error, or interrupted between the two renames
        if old is not None and not os.path.lexists(dest):
            os.replace(old, dest)  # the old report back where it was
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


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
    if dest.is_symlink():  # the link stays, and leads to the new report
        dest = dest.resolve()
    here = base.resolve()  # OUT is not searched, unless DIR is in it (then it is refused)
    runs, problems = load_runs(base, skip=[p for p in (dest, *_temporaries(dest))
                                           if not here.is_relative_to(p.resolve())])
    if not runs and not any(p.run for p in problems):  # nothing that looks like a run:
        raise NoRunsError(f"no runs under {base} (no summary.json, run.mcap or config.yaml "
                          f"in it or below); nothing written")  # nothing to write, whatever OUT
    _check_out(dest)  # before the claim makes OUT's folder
    with _claim(dest):  # one report into OUT at a time
        _check_out(dest)  # again: another report may have finished into it meanwhile
        try:
            build = _new_folder(dest)
        except OSError as exc:
            raise ReportError(f"{dest}: cannot write the report ({_one_line(exc)})") from None

        # steps of a second or two where they can be: the runs' summaries are read in one (0.1 s
        # for a quick reproduce's 54), each table and each figure is one, and each point of the
        # capacity oracle (2 s)
        bar = Progress(progress, 1 + len(TABLES) + catalog.figure_steps(runs))
        try:
            bar.done(1, f"{len(runs) + sum(p.run for p in problems)} runs read")
            result = _write(base, build, runs, problems, bar)
            try:
                _replace(dest, build)
            except OSError as exc:
                raise ReportError(f"{dest}: cannot write the report ({_one_line(exc)})") from None
            return _moved(result, build, dest)
        finally:
            bar.close()
            shutil.rmtree(build, ignore_errors=True)  # gone already unless the report failed


def _moved(result: ReportResult, build: Path, dest: Path) -> ReportResult:
    """``result`` with the paths of what it wrote into ``build`` now under ``dest``."""
    def at(p: Path) -> Path:
        return dest / Path(p).relative_to(build)

    result.path = at(result.path)
    result.table_files = {k: {ext: at(f) for ext, f in files.items()}
                          for k, files in result.table_files.items()}
    for fig in result.figures:
        fig.files = [at(f) for f in fig.files]
    return result


def _write(base: Path, dest: Path, runs: list[Run], problems: list[Problem],
           bar: Progress) -> ReportResult:
    """The tables, figures and REPORT.md of ``runs`` into ``dest``, a new folder (see
    build_report)."""
    catalog.start_beside(runs)  # the capacity oracle's 8 s, on another core beside the tables
    tables, skipped = build_tables(runs, base, bar)
    result = ReportResult(dest / REPORT, runs, problems, tables, skipped, [],
                          quick=is_quick(base), made_by=_made_by(runs))
    for t in tables:
        t.banner = BANNER if result.quick else ""
    try:
        (dest / "tables").mkdir()
        (dest / "figures").mkdir()
        for t in tables:
            result.table_files[t.name] = write_table(t, dest / "tables")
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
        write_provenance(runs, result.made_by, base, dest)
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


def _made_by(runs: Sequence[Run]) -> dict[Path, str]:
    """Each run that ``mpq reproduce`` made: when the invocation that made it started."""
    from mpq_cli.resume import job_record

    out = {}
    for r in runs:
        record = job_record(r.path)
        if record is not None and record.get("invocation"):
            out[r.path] = str(record["invocation"])
    return out


def write_provenance(runs: Sequence[Run], made: dict[Path, str], root: Path,
                     dest: Path) -> None:
    """:data:`PROVENANCE` into ``dest``, if any run has a record of its invocation
    (``made``: :func:`_made_by`)."""
    import pandas as pd

    if not made:
        return
    latest = max(made.values())
    pd.DataFrame([{"run": _rel(r.path, root), "experiment": r.experiment or "",
                   "invocation": made[r.path], "earlier": made[r.path] != latest}
                  for r in runs if r.path in made]).to_csv(dest / PROVENANCE, index=False)


def _provenance(runs: Sequence[Run], made: dict[Path, str], out: Path) -> list[str]:
    """REPORT.md's lines on which ``mpq reproduce`` invocation made the runs (``made``:
    :func:`_made_by`; none if no run says)."""
    if not made:
        return []
    latest = max(made.values())
    counts = Counter((r.experiment or "(unlabelled)", made[r.path]) for r in runs
                     if r.path in made)
    earlier = sum(v != latest for v in made.values())
    lines = ["## Which invocation made the runs", "",
             f"`mpq reproduce` runs again only the jobs that are missing, failed, killed or "
             f"stale (another config, or another version of the code); a finished run stays. "
             f"Of these runs, {len(made) - earlier} were made by the latest invocation "
             f"({latest}) and {earlier} came from an earlier one. Each run's: "
             f"[{PROVENANCE}]({_link(out / PROVENANCE, out)}).", "",
             "| experiment | invocation | runs |", "|:--|:--|--:|"]
    for (experiment, when), n in sorted(counts.items()):
        lines.append(f"| {experiment} | {when}{'' if when == latest else ' (earlier)'} | {n} |")
    return [*lines, ""]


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
        lines += _provenance(runs, result.made_by, out)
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
