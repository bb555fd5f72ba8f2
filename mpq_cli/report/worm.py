"""The worm's table (thesis 4.3): speed reached on +x, −x and the circle, steps, tuples and
wall time, per approximator; every worm run outside the capacity study (made with
:mod:`mpq_cli.report.kit`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mpq_cli.report.kit import (
    CI_NOTE,
    METHOD,
    MISSING,
    TUNING_NOTE,
    Row,
    Table,
    approx_order,
    counts_by,
    eval_values,
    field_values,
    frames,
    group_notes,
    method_cells,
    usable,
)
from mpq_cli.report.runs import Problem, Run, finite_number

__all__ = ["TITLE", "worm_table"]

TITLE = {"worm": "Worm (thesis 4.3) — speed reached, steps, tuples, wall time"}


def worm_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """The worm (thesis 4.3): speed reached on +x, −x and the circle, steps, tuples, time."""
    title = TITLE["worm"]
    problems: list[Problem] = []
    chosen = usable([r for r in runs if r.env == "worm" and not r.capacity_study], ["speed"],
                    "Worm table", problems)
    if not chosen and not problems:
        return None
    groups: dict[str, list[Run]] = {"moving": []}
    for r in chosen:
        groups.setdefault(r.approx, []).append(r)
    rows, notes_groups = [], []
    any_reference = False
    for approx in sorted(groups, key=approx_order):
        g = groups[approx]
        row = Row()
        method_cells(row, approx, g, key="approx")
        row.ci("steps", "experiences", field_values(g, "experiences"), 0,
               plain_if_constant=True)
        row.ci("speed (+x)", "speed", eval_values(g, "speed"), 4)
        refs = eval_values(g, "reference_speed")
        any_reference = any_reference or bool(refs)
        row.ci("reference speed (best fixed gait)", "reference_speed", refs, 4,
               plain_if_constant=True)
        ratios = [s / ref for r in g
                  if (s := finite_number(r.eval.get("speed"))) is not None
                  and (ref := finite_number(r.eval.get("reference_speed"))) is not None and ref > 0]
        row.ci("speed / reference", "speed_over_reference", ratios, 3)
        row.ci("speed (−x)", "speed_minus_x", eval_values(g, "speed_minus_x"), 4)
        row.ci("speed (circle)", "speed_circle", eval_values(g, "speed_circle"), 4)
        row.ci("max tuples", "tuples_max", field_values(g, "tuples_max"), 0)
        row.ci("wall time (s)", "wall_time_s", field_values(g, "wall_time_s"), 2)
        thesis = approx == "moving"
        row.put("thesis steps", "25,000" if thesis else MISSING,
                thesis_steps=25_000 if thesis else None)
        row.put("thesis wall time", "< 2 min" if thesis else MISSING,
                thesis_wall_time="< 2 min" if thesis else None)
        row.put("thesis tuples", "< 900" if thesis else MISSING,
                thesis_tuples="< 900" if thesis else None)
        rows.append(row)
        if g:
            notes_groups += group_notes(METHOD.get(approx, approx), g)
    frame, data = frames(rows)
    notes = [
        f"Runs: every worm run — {counts_by(chosen, lambda r: METHOD.get(r.approx, r.approx))}.",
        f"Numbers are {CI_NOTE}.",
        TUNING_NOTE,
        "Speed: the greedy policy's mean reward per step (displacement along the task's "
        "direction) from random start headings; −x and circle are the same trained agent "
        "judged on the thesis's other tasks.",
        "Reference speed: the best fixed gait per heading bin, found by exhaustive search "
        "(eval.reference_speed); speed / reference is taken per run, then averaged."
        + ("" if any_reference else " These runs record no reference speed."),
        "The thesis's worm is a Framsticks creature and reports no speed in comparable "
        "units, so only steps, wall time and memory have thesis columns (its wall time is "
        "its own machine's).",
    ]
    notes += notes_groups
    return Table("worm", title, frame, data, notes, chosen, problems)

