"""``mpq demo``: the thesis's walk-through of figures 3.9-3.13 on a live tree.

A 3 x 2 grid starts as one leaf with four prototypes; writing 4.9 at the lower-middle
point ruptures it into two leaves sharing two prototypes; two writes at existing
prototypes change values only; the last write makes the two leaves linear again, so
they merge and the two middle prototypes are freed.
"""

from __future__ import annotations

from collections.abc import Callable

from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
from mpq_cli.domain import Dim, Domain

STEPS: tuple[tuple[str, tuple[float, float], float], ...] = (
    ("figure 3.10: write 4.9 at the lower-middle point", (1.0, 0.0), 4.9),
    ("figure 3.11: write 4.9 at the upper-middle point", (1.0, 1.0), 4.9),
    ("figure 3.12: write 9.8 at the upper-right point", (2.0, 1.0), 9.8),
    ("figure 3.13: write 9.8 at the lower-right point", (2.0, 0.0), 9.8),
)


def walkthrough_tree() -> PrototypeTree:
    """The fresh tree of figure 3.9: a 3 x 2 grid, Q = 0, one leaf, four prototypes."""
    domain = Domain(state=[Dim("x", 0, 2, 1)], action=[Dim("y", 0, 1, 1)])
    return PrototypeTree(domain, THESIS_RULES, capacity=400, breaking_threshold=0.0,
                         merging_threshold=0.01, schedule="constant", merge_budget=8)


def render(tree: PrototypeTree) -> str:
    """The grid's values (top row = upper points), then the leaves and the counts."""
    grid = tree.grid_values()
    rows = []
    for y in range(grid.shape[1] - 1, -1, -1):
        rows.append("    " + " ".join(f"{grid[x, y]:5.2f}" for x in range(grid.shape[0])))
    leaves = ", ".join(f"[{lo[0]:g},{hi[0]:g}]x[{lo[1]:g},{hi[1]:g}]" for lo, hi in tree.leaves())
    rows.append(f"    {tree.n_leaves} leaves ({leaves}), {tree.n_prototypes} prototypes")
    return "\n".join(rows)


def run_demo(emit: Callable[[str], None] = print) -> PrototypeTree:
    tree = walkthrough_tree()
    emit("figure 3.9: the initial Q-function")
    emit(render(tree))
    for title, point, value in STEPS:
        tree.write(point, value)
        tree.check()
        emit(title)
        emit(render(tree))
    return tree
