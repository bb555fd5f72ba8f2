"""The report's catalog: every table and figure of ``mpq report``, in the order the report
builds them and REPORT.md lists them. :mod:`mpq_cli.report.main` iterates it; a new table is
a builder in its family's module and a line in :data:`TABLES`, a new kind of figure a line
in :data:`FIGURES`.

The families: :mod:`~mpq_cli.report.seller` (Tables 4.1 and 4.2, Table 4.2's claims, the
sampling protocols' sensitivity, the 10-cent seller), :mod:`~mpq_cli.report.pendulum`,
:mod:`~mpq_cli.report.worm`, :mod:`~mpq_cli.report.capacity` (the capacity study's two
tables and its figure), :mod:`~mpq_cli.report.problems` (every other registered problem's
headline) and :mod:`~mpq_cli.report.figures` (the learning curves, tuples, Q maps and
trajectories of every group of runs), all made with :mod:`~mpq_cli.report.kit`. The capacity
study's runs (``Run.capacity_study``) count in its own tables and figure only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mpq_cli.report import capacity, figures, pendulum, problems, seller, worm
from mpq_cli.report.kit import Figure, Table
from mpq_cli.report.progress import Progress
from mpq_cli.report.runs import Problem, Run

__all__ = ["FIGURES", "TABLES", "FigureSpec", "TableSpec", "build_tables", "figure_steps",
           "make_figures", "start_beside"]


@dataclass(frozen=True)
class TableSpec:
    """One table of the report: its file stem, its title and its builder (None: no run
    matches, and REPORT.md lists the table as "no runs")."""

    name: str
    title: str
    build: Callable[[Sequence[Run], Path | None], Table | None]


TABLES = (
    TableSpec("table4_1", seller.TITLE["table4_1"], seller.table_4_1),
    TableSpec("table4_2", seller.TITLE["table4_2"], seller.table_4_2),
    TableSpec("table4_2_claims", seller.TITLE["table4_2_claims"], seller.table_4_2_claims),
    TableSpec("sensitivity", seller.TITLE["sensitivity"], seller.sensitivity_table),
    TableSpec("pendulum", pendulum.TITLE["pendulum"], pendulum.pendulum_table),
    TableSpec("worm", worm.TITLE["worm"], worm.worm_table),
    TableSpec("capacity_seller", capacity.TITLE["capacity_seller"],
              capacity.capacity_seller_table),
    TableSpec("capacity_pendulum", capacity.TITLE["capacity_pendulum"],
              capacity.capacity_pendulum_table),
    TableSpec("seller_10cent", seller.TITLE["seller_10cent"], seller.seller_10cent_table),
    TableSpec("problems", problems.TITLE["problems"], problems.problems_table),
)
"""The tables, in the report's order."""


@dataclass(frozen=True)
class FigureSpec:
    """One kind of figure: ``draw(runs, out, progress)`` writes the figures it allows into
    ``out`` and returns them with the runs it could not use; ``steps(runs)`` is how many
    steps it tells ``progress`` of (the report bar's share)."""

    name: str
    draw: Callable[[list[Run], Path, Progress | None], tuple[list[Figure], list[Problem]]]
    steps: Callable[[list[Run]], int]


def _capacity_figures(runs: list[Run], out: Path, progress: Progress | None = None
                      ) -> tuple[list[Figure], list[Problem]]:
    if not any(r.capacity_study for r in runs):
        return [], []
    out.mkdir(parents=True, exist_ok=True)
    fig = capacity.capacity_figure(runs, out, progress)
    return ([] if fig is None else [fig]), []


FIGURES = (
    FigureSpec("groups", figures.group_figures, figures.group_steps),
    FigureSpec("capacity", _capacity_figures, capacity.capacity_steps),
)
"""The figures, in the report's order: every group of runs' (sorted by slug), then the
capacity study's."""


def build_tables(runs: Sequence[Run], root: Path | None = None,
                 progress: Progress | None = None) -> tuple[list[Table], list[TableSpec]]:
    """Every table the runs allow, and the specs of those no run matched (skipped).
    ``progress`` (the report's bar) is told of each table before it is built."""
    built, skipped = [], []
    for spec in TABLES:
        if progress is not None:
            progress.step(spec.name)
        t = spec.build(runs, root)
        if t is None:
            skipped.append(spec)
        else:
            built.append(t)
    return built, skipped


def start_beside(runs: list[Run]) -> None:
    """Start what a figure needs that depends on no table, in a process of its own, before
    the tables are made: the capacity oracle (:func:`capacity.oracle_beside`)."""
    capacity.oracle_beside(runs)


def figure_steps(runs: list[Run]) -> int:
    """The steps :func:`make_figures` tells its ``progress`` of (the report bar's total)."""
    return sum(spec.steps(runs) for spec in FIGURES)


def make_figures(runs: list[Run], out: Path, progress: Progress | None = None
                 ) -> tuple[list[Figure], list[Problem]]:
    """Write every figure the runs allow into ``out``; the figures, and the runs (or MCAP
    files) that could not be used, with why. ``progress`` (the report's bar) is told of
    each figure before it is drawn (:func:`figure_steps` of them)."""
    out = Path(out)
    made: list[Figure] = []
    problems: list[Problem] = []
    for spec in FIGURES:
        figs, probs = spec.draw(runs, out, progress)
        made += figs
        problems += probs
    return made, problems
