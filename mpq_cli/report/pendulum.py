"""The pendulum's table (thesis 4.2.3): experiences used and steps balanced, Moving
Prototypes against LSPI, per state-space preset (``env.preset``); every pendulum run outside
the capacity study (made with :mod:`mpq_cli.report.kit`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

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
    setting_cell,
    usable,
)
from mpq_cli.report.runs import Problem, Run, finite_number

__all__ = ["PRESETS", "THESIS_PENDULUM", "TITLE", "pendulum_table"]

TITLE = {"pendulum": "Pendulum (thesis 4.2.3) — experiences used and steps balanced"}

PRESETS = ("big", "medium", "small")
"""The pendulum's state-space presets (``env.preset``), the thesis's experiments 1-3 in order
(the capacity study's pendulum table sorts by them too)."""
THESIS_PENDULUM: dict[tuple[str, str], tuple[str, str, str]] = {
    ("big", "moving"): ("216", "balanced indefinitely", "< 200"),
    ("medium", "moving"): ("324", "balanced indefinitely", "< 200"),
    ("small", "moving"): ("216", "balanced indefinitely", "< 200"),
    ("big", "lspi"): ("1,902,621", "26 steps", MISSING),
    ("medium", "lspi"): ("183,618", "170 steps", MISSING),
    ("small", "lspi"): ("648", "balanced indefinitely", MISSING),
}
_EXPERIMENT_NO = {"big": 1, "medium": 2, "small": 3}


def pendulum_table(runs: Sequence[Run], root: Path | None = None) -> Table | None:
    """The pendulum experiments (thesis 4.2.3): experiences used and steps balanced,
    Moving Prototypes against LSPI, per state-space preset."""
    title = TITLE["pendulum"]
    problems: list[Problem] = []
    chosen = usable([r for r in runs if r.env == "pendulum" and not r.capacity_study],
                    ["balance_steps"], "Pendulum table", problems)
    if not chosen and not problems:
        return None
    groups: dict[tuple[str, str], list[Run]] = {k: [] for k in THESIS_PENDULUM}
    for r in chosen:
        groups.setdefault((str(r.setting("env.preset", "?")), r.approx), []).append(r)

    def order(k: tuple[str, str]) -> tuple[Any, ...]:
        p = k[0]
        return (PRESETS.index(p) if p in PRESETS else len(PRESETS), p, *approx_order(k[1]))

    rows, notes_groups = [], []
    for key in sorted(groups, key=order):
        preset, approx = key
        g = groups[key]
        row = Row()
        n = _EXPERIMENT_NO.get(preset)
        row.put("experiment", f"{n} ({preset})" if n else preset, preset=preset)
        method_cells(row, approx, g, key="approx")
        row.ci("experiences / samples", "experiences", field_values(g, "experiences"), 0,
               plain_if_constant=True)
        solved = [r for r in g if finite_number(r.eval.get("solved_after")) is not None]
        row.put("balanced", f"{len(solved)} of {len(g)}" if g else MISSING,
                balanced=len(solved))
        row.ci("solved after (experiences)", "solved_after",
               eval_values(solved, "solved_after"), 0, plain_if_constant=True)
        row.ci("balance steps", "balance_steps", eval_values(g, "balance_steps"), 1)
        setting_cell(row, "eval cap (steps)", g, "protocol.eval_cap", "eval_cap")
        row.ci("max tuples", "tuples_max", field_values(g, "tuples_max"), 0)
        row.ci("wall time (s)", "wall_time_s", field_values(g, "wall_time_s"), 2)
        th = THESIS_PENDULUM.get(key, (MISSING, MISSING, MISSING))
        row.put("thesis experiences", th[0], thesis_experiences=_thesis_int(th[0]))
        row.put("thesis result", th[1], thesis_result=th[1] if th[1] != MISSING else None)
        row.put("thesis tuples", th[2], thesis_tuples=th[2] if th[2] != MISSING else None)
        rows.append(row)
        if g:
            notes_groups += group_notes(f"{preset} / {METHOD.get(approx, approx)}", g,
                                        skip=("agent.experiences",
                                              # a key of runs made before it was dropped
                                              "protocol.experiences"))
    frame, data = frames(rows)
    notes = [
        f"Runs: every pendulum run — {counts_by(chosen, lambda r: METHOD.get(r.approx, r.approx))}"
        ".",
        f"Numbers are {CI_NOTE}.",
        TUNING_NOTE,
        "Balanced: runs whose greedy policy kept every evaluation episode up to the eval cap "
        "(eval.solved_after set); solved after: the experiences they used, over those runs "
        "only. Balance steps: mean steps of the last evaluation over all runs (at most the "
        "cap). The thesis's \"indefinitely\" is our cap; its \"time units\" are read as steps.",
        "Moving Prototypes learn in rounds of 108 experiences and stop once balanced; LSPI is "
        "given a fixed number of samples (the thesis's count, or agent.experiences; "
        "protocol.mode=once), fitted once and evaluated once.",
        "Thesis tuples < 200: one sample plus about 170 prototypes (4.2.4.2).",
        "Rows with 0 seeds are thesis experiments no run here reproduces.",
    ]
    notes += notes_groups
    return Table("pendulum", title, frame, data, notes, chosen, problems, left_columns=2)


def _thesis_int(s: str) -> int | None:
    try:
        return int(s.replace(",", ""))
    except ValueError:
        return None

