"""The table of every other problem: each registered environment that has no table family
of its own (the grid world, gymnasium ids, a plugin's environments), its headline result
per method, with the experiences, tuples and wall time (made with
:mod:`mpq_cli.report.kit`). What a problem is judged by comes from its registration
(``EnvSpec.headline`` and ``FigureSpec.headline_label``), so a new environment is in this
table without a line here."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mpq_cli import registry as R
from mpq_cli.report.figures import group_of
from mpq_cli.report.kit import (
    CI_NOTE,
    METHOD,
    TUNING_NOTE,
    Row,
    Table,
    approx_order,
    counts_by,
    eval_values,
    field_values,
    frames,
    method_cells,
    usable,
)
from mpq_cli.report.runs import Problem, Run

__all__ = ["TITLE", "problems_table"]

TITLE = {"problems": "Other problems — each one's headline result, steps, tuples, wall time"}

OWN_TABLES = ("seller", "pendulum", "worm")
"""The environments whose runs the thesis's tables hold (seller.py, pendulum.py, worm.py)."""


def problems_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """Every run of an environment outside :data:`OWN_TABLES` (and the capacity study)."""
    title = TITLE["problems"]
    problems: list[Problem] = []
    groups: dict[tuple[str, str], list[Run]] = {}
    chosen: list[Run] = []
    for r in runs:
        if r.env in OWN_TABLES or r.capacity_study or r.env not in R.ENVS:
            continue
        headline = R.ENVS[r.env].headline
        if usable([r], [headline], title, problems):
            chosen.append(r)
            groups.setdefault((group_of(r)[1], r.approx), []).append(r)
    if not chosen and not problems:
        return None
    rows = []
    for problem, approx in sorted(groups, key=lambda k: (k[0], approx_order(k[1]))):
        g = groups[problem, approx]
        spec = R.ENVS[g[0].env]
        row = Row()
        row.put("problem", problem, problem=problem)
        method_cells(row, approx, g, key="approx")
        row.put("result", spec.figures.headline_label or spec.headline,
                result=spec.headline)
        row.ci("value", "value", eval_values(g, spec.headline), 4)
        row.ci("steps", "experiences", field_values(g, "experiences"), 0,
               plain_if_constant=True)
        row.ci("max tuples", "tuples_max", field_values(g, "tuples_max"), 0)
        row.ci("wall time (s)", "wall_time_s", field_values(g, "wall_time_s"), 2)
        rows.append(row)
    frame, data = frames(rows)
    notes = [
        f"Runs: every run of a problem without a table of its own — "
        f"{counts_by(chosen, lambda r: METHOD.get(r.approx, r.approx))}.",
        f"Numbers are {CI_NOTE}.",
        TUNING_NOTE,
        "Value: the problem's headline result at the end of the run (its registration's "
        "EnvSpec.headline, named in the result column).",
    ]
    return Table("problems", title, frame, data, notes, chosen, problems)
