"""The explicit table, on the thesis's worked example of section 2.2 (figures 2.1-2.8)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpq_cli.approx.base import Approximator
from mpq_cli.approx.table import QTable, TableConfig
from mpq_cli.domain import Dim, Domain

# The 5 x 4 bridge grid of figure 2.2: cells 1..20 row by row from the top; arriving in a
# border cell is driving into the water (-8) except cell 10, the bridge (+8); both end the
# episode (figure 2.3). Actions N, S, W, E.
N, S, W, E = 0, 1, 2, 3
MOVES = {N: (-1, 0), S: (1, 0), W: (0, -1), E: (0, 1)}
INTERIOR = (7, 8, 9, 12, 13, 14)


def step(cell: int, action: int) -> tuple[int, float, bool]:
    row, col = divmod(cell - 1, 5)
    dr, dc = MOVES[action]
    nxt = (row + dr) * 5 + (col + dc) + 1
    if nxt == 10:
        return nxt, 8.0, True
    r2, c2 = divmod(nxt - 1, 5)
    if r2 in (0, 3) or c2 in (0, 4):
        return nxt, -8.0, True
    return nxt, 0.0, False


def bridge_table() -> QTable:
    dom = Domain(state=[Dim("cell", 1, 20, 1)], action=[Dim("move", 0, 3, 1)])
    return QTable(dom, alpha=1.0, gamma=0.5)


def table_by_cell(t: QTable) -> np.ndarray:
    return t.q  # rows: cells 1..20, columns: N S W E


def test_is_an_approximator_with_cells_plus_one_tuples():
    t = bridge_table()
    assert isinstance(t, Approximator)
    assert t.tuples == 20 * 4 + 1


def test_thesis_episode_leaves_q7_north_at_minus_8():
    t = bridge_table()
    for cell, action in ((12, E), (13, N), (8, W), (7, N)):
        nxt, r, done = step(cell, action)
        t.learn([cell], [action], r, [nxt], done)
    want = np.zeros((20, 4))
    want[7 - 1, N] = -8.0
    np.testing.assert_array_equal(table_by_cell(t), want)


def test_many_episodes_reach_figure_2_8():
    t = bridge_table()
    for _ in range(10):  # sweeps over every interior state-action pair converge (alpha = 1)
        for cell in INTERIOR:
            for action in (N, S, W, E):
                nxt, r, done = step(cell, action)
                t.learn([cell], [action], r, [nxt], done)
    fig_2_8 = {  # cell: (N, S, W, E)
        7: (-8, 0.5, -8, 2), 8: (-8, 1, 1, 4), 9: (-8, 2, 2, 8),
        12: (1, -8, -8, 1), 13: (2, -8, 0.5, 2), 14: (4, -8, 1, -8),
    }
    for cell, row in fig_2_8.items():
        np.testing.assert_allclose(table_by_cell(t)[cell - 1], row, err_msg=f"cell {cell}")
    # the policy of figure 2.10: East along the middle row, North from the bottom row
    assert t.greedy([7]) == ((3.0,), 2.0)
    assert t.greedy([12]) == ((0.0,), 1.0)  # N and E tie at 1: the lowest index wins
    assert t.greedy([14]) == ((0.0,), 4.0)


def test_update_rule_with_alpha_and_terminal():
    dom = Domain(state=[Dim("s", 0, 2, 1)], action=[Dim("a", 0, 1, 1)])
    t = QTable(dom, TableConfig(initial_value=1.0), alpha=0.5, gamma=0.9)
    up = t.learn([0], [1], 2.0, [1], False)  # target 2 + 0.9 * 1 = 2.9; Q = 1 + 0.5 * 1.9
    assert up.delta == pytest.approx(0.95)
    assert t.value([0], [1]) == pytest.approx(1.95)
    t.learn([2], [0], 3.0, [1], True)  # terminal: no future value
    assert t.value([2], [0]) == pytest.approx(1.0 + 0.5 * (3.0 - 1.0))


def test_out_of_range_points_are_clipped_and_counted():
    dom = Domain(state=[Dim("s", 0, 2, 1)], action=[Dim("a", 0, 1, 1)])
    t = QTable(dom, alpha=1.0, gamma=0.0)
    t.learn([5], [0], 1.0, [-1], False)
    assert t.clipped == 2
    assert t.value([2], [0]) == 1.0


def test_snapshot_is_json():
    t = bridge_table()
    snap = json.loads(json.dumps(t.snapshot()))
    assert snap["approx"] == "table" and snap["shape"] == [20, 4] and snap["tuples"] == 81


@pytest.mark.parametrize("kwargs, match", [({"alpha": 0.0}, "alpha"), ({"gamma": -0.1}, "gamma")])
def test_bad_parameters_raise(kwargs, match):
    dom = Domain(state=[Dim("s", 0, 2, 1)], action=[Dim("a", 0, 1, 1)])
    with pytest.raises(ValueError, match=match):
        QTable(dom, **kwargs)
