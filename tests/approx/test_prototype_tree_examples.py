"""Worked examples of the Moving Prototypes tree (thesis ch. 3; README "The approximator").

Every scenario here is built by hand, so the expected leaves, prototype counts and Q values are
derived from the mechanism, not recorded from a run.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from mpq_cli.approx.prototype_tree import THESIS_RULES, InvariantError, PrototypeTree
from mpq_cli.domain import Dim, Domain

TOL = 1e-9


# ------------------------------------------------------------------------------------ helpers
def grid_points(domain: Domain) -> list[tuple[float, ...]]:
    return [tuple(float(c) for c in p) for p in itertools.product(*(d.grid() for d in domain.dims))]


def q_table(tree: PrototypeTree) -> dict[tuple[float, ...], float]:
    return {p: tree.value(p) for p in grid_points(tree.domain)}


def assert_q(tree: PrototypeTree, expected: dict[tuple[float, ...], float]) -> None:
    got = q_table(tree)
    assert set(got) == set(expected)
    for p, want in expected.items():
        assert got[p] == pytest.approx(want, abs=TOL), f"Q{p} = {got[p]}, expected {want}"


def boxes(tree: PrototypeTree) -> set[tuple[tuple[float, ...], tuple[float, ...]]]:
    return set(tree.leaves())


def proto_points(tree: PrototypeTree) -> set[tuple[float, ...]]:
    return {p for p, _ in tree.prototypes()}


def set_prototype(tree: PrototypeTree, point: tuple[float, ...], value: float) -> None:
    """Write at a point that is a corner of the leaf owning it: only that value may change."""
    leaves_before = tree.leaves()
    tree.write(point, value)
    assert tree.leaves() == leaves_before, f"writing {point} restructured the tree"
    assert tree.value(point) == pytest.approx(value, abs=TOL)
    tree.check()


def frozen(tree: PrototypeTree) -> tuple:
    """Everything observable about the tree's structure and values (not its counters)."""
    return (tree.leaves(), sorted(tree.prototypes()), tree.grid_values().tolist(),
            tree.n_prototypes, tree.n_leaves)


def make_tree(domain: Domain, **kwargs) -> PrototypeTree:
    """A tree with the constant schedule unless a test asks otherwise (the default may change)."""
    kwargs.setdefault("schedule", "constant")
    return PrototypeTree(domain, THESIS_RULES, **kwargs)


def walkthrough_domain() -> Domain:
    return Domain(state=[Dim("x", 0, 2, 1)], action=[Dim("y", 0, 1, 1)])


def square(n: int) -> Domain:
    return Domain(state=[Dim("x", 0, n, 1)], action=[Dim("y", 0, n, 1)])


# ---------------------------------------------------------------- thesis figures 3.9 - 3.13
def test_thesis_walkthrough_figures_3_9_to_3_13():
    tree = PrototypeTree(walkthrough_domain(), THESIS_RULES, capacity=400, breaking_threshold=0.0,
                         merging_threshold=0.01, schedule="constant", merge_budget=8)
    q = {p: 0.0 for p in grid_points(tree.domain)}

    # Fig. 3.9: one leaf, a prototype at each of its 4 corners, Q = 0 everywhere.
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (1, 4)
    assert proto_points(tree) == {(0.0, 0.0), (2.0, 0.0), (0.0, 1.0), (2.0, 1.0)}
    assert_q(tree, q)

    # Fig. 3.10: 4.9 at the lower-middle point ruptures the leaf at x = 1 (y is on an edge).
    assert tree.write((1, 0), 4.9) is True
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    assert boxes(tree) == {((0.0, 0.0), (1.0, 1.0)), ((1.0, 0.0), (2.0, 1.0))}
    q[(1.0, 0.0)] = 4.9  # the new upper-middle prototype takes the interpolated 0
    assert_q(tree, q)

    # Fig. 3.11: 4.9 at the upper-middle point, now a prototype: its value changes, no rupture.
    tree.write((1, 1), 4.9)
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    q[(1.0, 1.0)] = 4.9
    assert_q(tree, q)

    # Fig. 3.12: 9.8 at the upper-right corner: again only a value changes.
    tree.write((2, 1), 9.8)
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    q[(2.0, 1.0)] = 9.8
    assert_q(tree, q)
    assert tree.stats["ruptures"] == 1 and tree.stats["merges"] == 0

    # Fig. 3.13: 9.8 at the lower-right corner makes the middle prototypes redundant (4.9 is
    # the midpoint of 0 and 9.8): the two siblings collapse and two prototypes are freed.
    tree.write((2, 0), 9.8)
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (1, 4)
    assert boxes(tree) == {((0.0, 0.0), (2.0, 1.0))}
    assert proto_points(tree) == {(0.0, 0.0), (2.0, 0.0), (0.0, 1.0), (2.0, 1.0)}
    q[(2.0, 0.0)] = 9.8
    assert_q(tree, q)
    assert tree.stats["sibling_merges"] == 1
    assert tree.stats["nonsibling_merges"] == 0


def test_walkthrough_does_not_merge_when_deviation_exceeds_threshold():
    # Same as fig. 3.13 but the lower-right value misses linearity by 0.02 > m_th = 0.01.
    tree = make_tree(walkthrough_domain(), capacity=400, merging_threshold=0.01,
                     merge_budget=8)
    for p, v in (((1, 0), 4.9), ((1, 1), 4.9), ((2, 1), 9.8), ((2, 0), 9.84)):
        tree.write(p, v)
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    assert tree.value((2, 0)) == pytest.approx(9.84, abs=TOL)
    assert tree.value((1, 0)) == pytest.approx(4.9, abs=TOL)


# ------------------------------------------------------------------------------ ruptures
def test_write_strictly_inside_in_both_dims_makes_full_cross():
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    tree.write((1, 3), 2.0)
    tree.check()
    assert tree.n_leaves == 4
    assert tree.n_prototypes == 9  # the 3 x 3 points of the cross
    assert boxes(tree) == {((0.0, 0.0), (1.0, 3.0)), ((0.0, 3.0), (1.0, 4.0)),
                           ((1.0, 0.0), (4.0, 3.0)), ((1.0, 3.0), (4.0, 4.0))}
    assert proto_points(tree) == set(itertools.product((0.0, 1.0, 4.0), (0.0, 3.0, 4.0)))
    assert tree.value((1, 3)) == pytest.approx(2.0, abs=TOL)
    assert tree.stats["ruptures"] == 1


def test_write_on_an_edge_splits_only_the_inner_dimension():
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    tree.write((4, 1), -3.0)  # x is on the leaf's upper edge, y strictly inside
    tree.check()
    assert tree.n_leaves == 2
    assert tree.n_prototypes == 6
    assert boxes(tree) == {((0.0, 0.0), (4.0, 1.0)), ((0.0, 1.0), (4.0, 4.0))}
    assert tree.value((4, 1)) == pytest.approx(-3.0, abs=TOL)
    assert tree.value((0, 1)) == pytest.approx(0.0, abs=TOL)


def test_write_at_a_corner_changes_one_value_only():
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    tree.write((4, 4), 8.0)
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (1, 4)
    assert tree.stats["ruptures"] == 0 and tree.stats["corner_updates"] == 1
    # Q is the bilinear interpolation of the corners (0, 0, 0, 8).
    for p in grid_points(tree.domain):
        assert tree.value(p) == pytest.approx(8.0 * p[0] / 4 * p[1] / 4, abs=TOL)


def test_full_cross_in_three_dimensions():
    dom = Domain(state=[Dim("a", 0, 2, 1), Dim("b", 0, 2, 1)], action=[Dim("c", 0, 2, 1)])
    tree = make_tree(dom, capacity=400, merge_budget=0)
    tree.write((1, 1, 1), 1.0)
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (8, 27)

    tree2 = make_tree(dom, capacity=400, merge_budget=0)
    tree2.write((1, 2, 1), 1.0)  # on the upper face in b: 3 x 2 x 3 cross points, 4 leaves
    tree2.check()
    assert (tree2.n_leaves, tree2.n_prototypes) == (4, 18)
    assert all(lo[1] == 0.0 and hi[1] == 2.0 for lo, hi in tree2.leaves())


def test_rupture_new_prototypes_take_interpolated_values():
    # Make Q = x + 2y on the root leaf, then rupture: Q must stay x + 2y away from p.
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    for p in ((4, 0), (0, 4), (4, 4)):
        set_prototype(tree, p, p[0] + 2.0 * p[1])
    tree.write((1, 2), 100.0)
    tree.check()
    assert tree.n_leaves == 4
    for p, v in tree.prototypes():
        want = 100.0 if p == (1.0, 2.0) else p[0] + 2.0 * p[1]
        assert v == pytest.approx(want, abs=TOL), p
    # On the domain's boundary lines the interpolation does not involve (1, 2): still x + 2y.
    for p in grid_points(tree.domain):
        if p[0] in (0.0, 4.0) or p[1] in (0.0, 4.0):
            assert tree.value(p) == pytest.approx(p[0] + 2.0 * p[1], abs=TOL), p


def test_rupture_shares_existing_prototypes_and_keeps_their_values():
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    tree.write((2, 2), 1.0)  # cross: 9 prototypes, leaves of 2 x 2
    tree.write((1, 2), 5.0)  # lower edge of the leaf [0,2]x[2,4]: adds (1,2) and (1,4)
    tree.check()
    assert tree.n_prototypes == 11
    # (1, 1) is strictly inside [0,2]x[0,2]; its cross has 5 new points, but (1, 2) exists.
    tree.write((1, 1), -2.0)
    tree.check()
    assert tree.n_prototypes == 15
    assert tree.value((1, 2)) == pytest.approx(5.0, abs=TOL)
    assert dict(tree.prototypes())[(1.0, 2.0)] == pytest.approx(5.0, abs=TOL)
    assert tree.value((1, 1)) == pytest.approx(-2.0, abs=TOL)
    assert tree.n_leaves == 4 + 1 + 3


def test_rupture_leaves_q_unchanged_outside_the_leaves_around_the_point():
    dom = Domain(state=[Dim("x", 0, 6, 1)], action=[Dim("y", 0, 6, 1)])
    tree = make_tree(dom, capacity=400, merge_budget=0)
    tree.write((3, 3), 4.0)
    tree.write((5, 1), -1.0)
    tree.write((1, 5), 2.5)
    before = q_table(tree)
    tree.write((4, 4), 7.0)  # ruptures [3,6]x[3,6] only
    tree.check()
    after = q_table(tree)
    for p in before:
        if not (3 <= p[0] <= 6 and 3 <= p[1] <= 6):
            assert after[p] == before[p], p
    assert after[(4.0, 4.0)] == pytest.approx(7.0, abs=TOL)


def test_update_below_breaking_threshold_changes_nothing():
    tree = make_tree(square(4), capacity=400, breaking_threshold=0.5, merge_budget=8)
    assert tree.adjust((1, 1), 0.5) is False
    assert tree.adjust((1, 1), -0.25) is False
    assert (tree.n_leaves, tree.n_prototypes) == (1, 4)
    assert np.all(tree.grid_values() == 0.0)
    assert tree.stats["updates_below_threshold"] == 2
    assert tree.adjust((1, 1), 0.75) is True
    assert tree.value((1, 1)) == pytest.approx(0.75, abs=TOL)


def test_adjust_adds_delta_to_the_current_value():
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    tree.write((4, 4), 8.0)
    q0 = tree.value((2, 2))
    assert q0 == pytest.approx(2.0)
    tree.adjust((2, 2), 1.5)
    assert tree.value((2, 2)) == pytest.approx(3.5, abs=TOL)
    tree.adjust((2, 2), -0.5)  # now a corner: only its value moves
    assert tree.value((2, 2)) == pytest.approx(3.0, abs=TOL)
    assert tree.n_leaves == 4


# -------------------------------------------------------------------- non-sibling merging
def test_nonsibling_leaves_merge_after_centre_rupture():
    dom = square(2)
    tree = make_tree(dom, capacity=400, merging_threshold=0.01, merge_budget=0)
    tree.write((1, 1), 4.0)
    tree.check()
    # The cross splits x at 1 first, then each half at y = 1: lower-left [0,1]x[0,1] and
    # lower-right [1,2]x[0,1] share a face but have different parents.
    assert boxes(tree) == {((0.0, 0.0), (1.0, 1.0)), ((0.0, 1.0), (1.0, 2.0)),
                           ((1.0, 0.0), (2.0, 1.0)), ((1.0, 1.0), (2.0, 2.0))}
    # Rows (y = 0, 1, 2): 0 1 2 | 3 4 5 | 0 9 0. The two bottom rows are linear in x, so the
    # bottom leaves can merge; the top row is not, and no column is linear in y, so no
    # other pair (both sibling pairs, the top pair) is within the threshold.
    rows = {0: (0.0, 1.0, 2.0), 1: (3.0, 4.0, 5.0), 2: (0.0, 9.0, 0.0)}
    for y, row in rows.items():
        for x, v in enumerate(row):
            set_prototype(tree, (x, y), v)
    expected = {(float(x), float(y)): v for y, row in rows.items() for x, v in enumerate(row)}
    assert_q(tree, expected)
    assert tree.stats["merges"] == 0

    merges = tree.merge_pass(8)
    tree.check()
    assert merges == 1
    assert tree.stats["nonsibling_merges"] == 1
    assert tree.stats["sibling_merges"] == 0
    assert tree.n_leaves == 3
    assert tree.n_prototypes == 8  # (1, 0) is freed; (1, 1) is still a corner of the top leaves
    assert boxes(tree) == {((0.0, 0.0), (2.0, 1.0)), ((0.0, 1.0), (1.0, 2.0)),
                           ((1.0, 1.0), (2.0, 2.0))}
    assert (1.0, 0.0) not in proto_points(tree)
    assert_q(tree, expected)  # the merged prototypes were exactly linear


def test_nonsibling_merge_reached_through_an_update():
    # Same layout, merging on: the write that makes the bottom rows linear triggers the merge.
    tree = make_tree(square(2), capacity=400, merging_threshold=0.01, merge_budget=8)
    tree.write((1, 1), 4.0)
    for p, v in (((1, 2), 9.0), ((2, 0), 2.0), ((0, 1), 3.0), ((2, 1), 5.0)):
        tree.write(p, v)
        tree.check()
    assert tree.n_leaves == 4 and tree.stats["merges"] == 0
    tree.write((1, 0), 1.0)  # (1,0) = mean of 0 and 2, (1,1) = 4 = mean of 3 and 5
    tree.check()
    assert tree.stats["nonsibling_merges"] == 1
    assert tree.n_leaves == 3
    assert tree.value((1, 0)) == pytest.approx(1.0, abs=TOL)
    assert tree.value((1, 1)) == pytest.approx(4.0, abs=TOL)


def _pinwheel_candidate() -> PrototypeTree:
    """A tree on the 4 x 4 grid 0..3 whose leaves are

        a = [0,1]x[0,1]   P4 = [0,1]x[1,3]   b = [1,2]x[0,1]   C = [1,2]x[1,2]
        P2 = [2,3]x[0,2]  P3 = [1,3]x[2,3]

    built by three ruptures and two non-sibling merges. a and b share a face, but a u b with
    P2, P3, P4 and C is the pinwheel of thesis fig. 3.16: no guillotine cut of the root exists.
    Q is x^2 + y^2 at the prototypes except where a merge had to be made possible, so every
    merge deviation but the intended one is >= 0.5.
    """
    tree = make_tree(square(3), capacity=100, merging_threshold=0.01, merge_budget=0)
    tree.write((1, 1), 1.0)
    tree.write((2, 2), 0.0)
    tree.write((2, 0), 7.0)
    assert tree.n_leaves == 8
    for p, _ in tree.prototypes():
        set_prototype(tree, p, p[0] ** 2 + p[1] ** 2)
    assert tree.merge_pass(20) == 0  # a quadratic never passes: every deviation is >= 1

    # e = [2,3]x[0,1] and g = [2,3]x[1,2] (different parents) -> P2.
    set_prototype(tree, (2, 1), 6.0)
    set_prototype(tree, (3, 1), 11.0)
    assert tree.merge_pass(20) == 1
    # f = [1,2]x[2,3] and h = [2,3]x[2,3] -> P3 (again not siblings after the rebuild).
    set_prototype(tree, (2, 2), 9.0)
    set_prototype(tree, (2, 3), 14.0)
    assert tree.merge_pass(20) == 1
    tree.check()
    assert tree.stats["nonsibling_merges"] == 2
    assert boxes(tree) == {((0.0, 0.0), (1.0, 1.0)), ((0.0, 1.0), (1.0, 3.0)),
                           ((1.0, 0.0), (2.0, 1.0)), ((1.0, 1.0), (2.0, 2.0)),
                           ((2.0, 0.0), (3.0, 2.0)), ((1.0, 2.0), (3.0, 3.0))}
    return tree


def test_impossible_nonsibling_merge_leaves_tree_untouched():
    tree = _pinwheel_candidate()
    assert tree.stats["rebuild_failures"] == 0
    # Make a and b exactly mergeable: (1,0) = mean(Q(0,0), Q(2,0)) = 2 and
    # (1,1) = mean(Q(0,1), Q(2,1)) = 3.5. a-P4 (dev 2) and b-C (dev 0.5 at (2,1)) still fail.
    set_prototype(tree, (1, 0), 2.0)
    set_prototype(tree, (1, 1), 3.5)
    before = frozen(tree)
    stats_before = tree.stats
    merges = tree.merge_pass(20)
    tree.check()
    assert merges == 0
    assert frozen(tree) == before
    assert tree.stats["rebuild_failures"] > 0
    assert tree.stats["merges"] == stats_before["merges"]
    assert tree.stats["nonsibling_merges"] == stats_before["nonsibling_merges"]


def test_pinwheel_pieces_merge_once_the_pinwheel_is_broken():
    # Control for the test above: with P3 cut back into f and h the same a-b merge is legal.
    tree = make_tree(square(3), capacity=100, merging_threshold=0.01, merge_budget=0)
    tree.write((1, 1), 1.0)
    tree.write((2, 2), 0.0)
    tree.write((2, 0), 7.0)
    for p, _ in tree.prototypes():
        set_prototype(tree, p, p[0] ** 2 + p[1] ** 2)
    set_prototype(tree, (2, 1), 6.0)
    set_prototype(tree, (3, 1), 11.0)
    assert tree.merge_pass(20) == 1  # P2 only
    # (2,2) = 8.5 keeps b-C (dev 0.25 at (2,1)) and f-h (dev 0.5 at (2,2)) apart.
    set_prototype(tree, (2, 2), 8.5)
    assert tree.merge_pass(20) == 0
    set_prototype(tree, (1, 0), 2.0)
    set_prototype(tree, (1, 1), 3.5)
    assert tree.merge_pass(20) == 1
    tree.check()
    assert ((0.0, 0.0), (2.0, 1.0)) in boxes(tree)
    assert tree.stats["nonsibling_merges"] == 2
    assert tree.stats["rebuild_failures"] == 0


# ------------------------------------------------------------------------------- capacity
def test_capacity_of_one_leaf_falls_back_to_spreading():
    tree = make_tree(square(4), capacity=4, merge_budget=0)
    points = [(1, 1), (3, 2), (2, 0), (4, 3), (1, 1), (0, 2), (2, 2)]
    for k, p in enumerate(points):
        v = (-1.0) ** k * (k + 1.5)
        tree.write(p, v)
        tree.check()
        assert tree.n_prototypes == 4 and tree.n_leaves == 1
        assert tree.value(p) == pytest.approx(v, abs=TOL)
    assert tree.stats["fallback_spreads"] == len(points)
    assert tree.stats["ruptures"] == 0


def test_capacity_allows_edge_rupture_but_not_full_cross():
    tree = make_tree(square(4), capacity=6, merge_budget=0)
    tree.write((2, 0), 1.0)  # needs 2 new prototypes: fits exactly
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    assert tree.stats["fallback_spreads"] == 0
    tree.write((1, 3), -4.0)  # needs a cross of 5 new points: spreads instead
    tree.check()
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    assert tree.stats["fallback_spreads"] == 1
    assert tree.value((1, 3)) == pytest.approx(-4.0, abs=TOL)
    # Only the corners of the owning leaf [0,2]x[0,4] moved; the other leaf's own are intact.
    assert tree.value((4, 0)) == 0.0 and tree.value((4, 4)) == 0.0


def test_spread_moves_q_by_delta_in_proportion_to_weights():
    tree = make_tree(square(4), capacity=4, merge_budget=0)
    tree.adjust((1, 0), 3.0)  # weights (3/4, 1/4, 0, 0) on corners (0,0), (4,0), (0,4), (4,4)
    # corner changes are delta * w / sum(w^2) = 3 * w / (10/16)
    assert tree.value((0, 0)) == pytest.approx(3.0 * 0.75 / 0.625, abs=TOL)
    assert tree.value((4, 0)) == pytest.approx(3.0 * 0.25 / 0.625, abs=TOL)
    assert tree.value((0, 4)) == pytest.approx(0.0, abs=TOL)
    assert tree.value((4, 4)) == pytest.approx(0.0, abs=TOL)
    assert tree.value((1, 0)) == pytest.approx(3.0, abs=TOL)


def test_many_writes_never_exceed_capacity():
    dom = Domain(state=[Dim("x", -1, 2, 0.5)], action=[Dim("y", 0, 3, 1)])
    for capacity in (4, 5, 6, 9):
        tree = make_tree(dom, capacity=capacity, merge_budget=0)
        pts = grid_points(dom)
        for k in range(60):
            p = pts[(7 * k + 3) % len(pts)]
            v = float((k * 37) % 11) - 5.0
            tree.write(p, v)
            tree.check()
            assert tree.n_prototypes <= capacity
            assert tree.value(p) == pytest.approx(v, abs=TOL)
        assert tree.stats["fallback_spreads"] > 0
        assert tree.stats["max_prototypes"] <= capacity


def test_full_tree_merges_to_make_room_before_rupturing():
    # Rising schedule: m_th = 0.01 (1 + fill / (1 - fill + 1e-3)) is ~0.03 at fill 4/6 and ~10
    # when the tree is full, so the leaves made by the first write merge only when the second
    # write needs room.
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=6, merging_threshold=0.01, schedule="rising",
                     merge_budget=8)
    tree.write((2, 0), 5.0)
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    m_th_full = tree.thresholds[1]
    assert m_th_full > 5.0
    tree.write((1, 0), 20.0)
    tree.check()
    assert tree.stats["merges"] >= 1
    assert tree.stats["fallback_spreads"] == 0
    assert tree.stats["ruptures"] == 2
    assert boxes(tree) == {((0.0, 0.0), (1.0, 1.0)), ((1.0, 0.0), (4.0, 1.0))}
    assert tree.n_prototypes <= 6
    # The merge moved Q(1, 0) from 2.5 to 0 first; the rupture must still reach the target
    # Q_before + delta = 20 (D11; regression: it used to give 17.5).
    assert tree.value((1, 0)) == pytest.approx(20.0, abs=TOL)


def test_spread_fallback_leaves_the_hull_and_convex_does_not():
    # weights (0.9, 0.1) on the corners along x at (0.9, 0): spread moves (0, 0) by
    # 0.9 / 0.82 = 1.10 delta, beyond the only target written; convex moves each corner
    # towards the target by its weight and stays inside [0, target]
    dom = Domain(state=[Dim("x", 0, 10, 1)], action=[Dim("y", 0, 1, 1)])
    spread = make_tree(dom, capacity=4, merge_budget=0)
    convex = make_tree(dom, capacity=4, merge_budget=0, fallback="convex")
    for tree in (spread, convex):
        tree.write((1, 0), 1.0)
        tree.check()
        assert tree.stats["fallback_spreads"] == 1
    assert spread.value((1, 0)) == pytest.approx(1.0, abs=TOL)
    assert spread.value((0, 0)) == pytest.approx(0.9 / 0.82, abs=TOL)  # > 1: outside the hull
    assert convex.value((0, 0)) == pytest.approx(0.9, abs=TOL)
    assert convex.value((10, 0)) == pytest.approx(0.1, abs=TOL)
    assert convex.value((1, 0)) == pytest.approx(0.82, abs=TOL)  # part of the way
    assert all(0.0 <= v <= 1.0 for v in q_table(convex).values())


def test_the_count_rule_averages_what_a_prototype_was_asked_to_be():
    # x in 0..4, y in {0, 1}, one leaf: an update at (1, 0) has weights 3/4 on (0, 0) and
    # 1/4 on (4, 0). Fresh corners have taken nothing, so each moves by its whole share
    # (w / w): Q(1, 0) reaches the target at once. The same update again finds each corner's
    # visit weight doubled and moves Q by half the error: the prototypes average the two
    # targets instead of taking the last one
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=4, merge_budget=0, fallback="counts")
    tree.write((1, 0), 8.0)
    assert tree.stats["fallback_spreads"] == 1
    assert tree.value((1, 0)) == pytest.approx(8.0, abs=TOL)
    assert tree.value((0, 0)) == pytest.approx(8.0, abs=TOL)
    assert tree.value((4, 0)) == pytest.approx(8.0, abs=TOL)
    counts = tree._arrays.pc[tree._arrays.prc > 0]
    assert sorted(counts.tolist()) == pytest.approx([0.0, 0.0, 0.25, 0.75])
    tree.write((1, 0), 0.0)  # error -8 at (1, 0); each corner moves by (w / 2w) * -8
    assert tree.value((1, 0)) == pytest.approx(4.0, abs=TOL)
    assert tree.value((0, 0)) == pytest.approx(4.0, abs=TOL)
    assert tree.value((0, 1)) == pytest.approx(0.0, abs=TOL)  # weight 0: untouched
    # an update at a corner writes it exactly and counts one whole visit there
    tree.write((0, 0), 2.0)
    assert tree.value((0, 0)) == pytest.approx(2.0, abs=TOL)
    t = tree._arrays
    at_origin = np.flatnonzero((t.pp == [0, 0]).all(axis=1) & (t.prc > 0))
    assert t.pc[at_origin].tolist() == pytest.approx([2.5])
    tree.check()


def test_the_count_rule_moves_a_well_visited_corner_less_than_a_fresh_one():
    # after four updates at (0, 0) the corner there has visit weight 4; an update at (2, 0),
    # halfway, moves it by (1/2) / 4.5 of the error and the fresh corner (4, 0) by its whole
    # share (1/2) / (1/2)
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=4, merge_budget=0, fallback="counts")
    for value in (1.0, 2.0, 3.0, 0.0):  # four updates at the corner itself
        tree.write((0, 0), value)
    tree.write((2, 0), 9.0)  # Q(2, 0) was 0: error 9
    assert tree.value((0, 0)) == pytest.approx(9.0 * 0.5 / 4.5, abs=TOL)
    assert tree.value((4, 0)) == pytest.approx(9.0, abs=TOL)
    tree.check()


def make_full_two_leaf_tree(**kwargs) -> PrototypeTree:
    """x in 0..8, y in {0, 1}, N = 6: one rupture at (2, 0) = 5 fills the tree."""
    dom = Domain(state=[Dim("x", 0, 8, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=6, merging_threshold=0.01, merge_budget=8, **kwargs)
    tree.write((2, 0), 5.0)
    assert (tree.n_leaves, tree.n_prototypes) == (2, 6)
    return tree


def test_global_make_room_merges_the_cheapest_pair_when_it_costs_less_than_the_update():
    # the only pair costs 5 (Q(2, 0) drops to 0); a write worth 10 pays for it
    tree = make_full_two_leaf_tree(make_room="global")
    tree.write((6, 0), 10.0)
    tree.check()
    assert tree.stats["room_merges"] == 1 and tree.stats["fallback_spreads"] == 0
    assert boxes(tree) == {((0.0, 0.0), (6.0, 1.0)), ((6.0, 0.0), (8.0, 1.0))}
    assert tree.value((6, 0)) == pytest.approx(10.0, abs=TOL)
    assert tree.value((2, 0)) == pytest.approx(10.0 * 2 / 6, abs=TOL)


def test_global_make_room_keeps_detail_worth_more_than_the_update():
    # a write worth 1 does not pay for losing the 5 at (2, 0): it falls back instead
    tree = make_full_two_leaf_tree(make_room="global")
    tree.write((6, 0), 1.0)
    tree.check()
    assert tree.stats["room_merges"] == 0 and tree.stats["fallback_spreads"] == 1
    assert boxes(tree) == {((0.0, 0.0), (2.0, 1.0)), ((2.0, 0.0), (8.0, 1.0))}
    # the local pass (m_th = 0.01) cannot merge either
    local = make_full_two_leaf_tree()
    local.write((6, 0), 10.0)
    assert local.stats["merges"] == 0 and local.stats["fallback_spreads"] == 1


@pytest.mark.parametrize("fallback", ["counts", "average"])
@pytest.mark.parametrize("guard", [False, True])
def test_guard_max_keeps_an_update_elsewhere_from_making_a_corner_greedy(fallback: str,
                                                                         guard: bool):
    # one leaf over 3 x 3 points; every update is small, so it moves the corners by the rule
    dom = Domain(state=[Dim("x", 0, 2, 1)], action=[Dim("y", 0, 2, 1)])
    tree = make_tree(dom, capacity=20, breaking_threshold=1e6, small_updates="adjust",
                     fallback=fallback, merge_budget=0, guard_max=guard)
    tree.write((0, 0), 10.0)  # a corner: exact, and the greedy action at x = 0
    assert tree.max_over_actions((0,)) == ((0.0,), pytest.approx(10.0))
    tree.write((1, 1), 100.0)  # the middle: a quarter of the weight at each corner
    tree.check()
    if guard:  # no corner rises past its state's max before the update: 10 at x = 0, 0 at 2
        assert tree.max_over_actions((0,)) == ((0.0,), pytest.approx(10.0))
        assert tree.value((0, 2)) == pytest.approx(10.0) and tree.value((2, 2)) == 0.0
    else:  # the far corner (0, 2) takes the sample's whole share and the greedy action
        action, best = tree.max_over_actions((0,))
        assert action == (2.0,) and best > 10.0


def test_policy_criterion_merges_detail_below_the_max_over_actions():
    # y = 1 is worth 10 everywhere; a bump of 1 at (2, 0) never reaches the max at x = 2, so
    # under the policy criterion it costs nothing to merge away, under the value criterion 1
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    trees = {}
    for criterion in ("value", "policy"):
        tree = make_tree(dom, capacity=20, merging_threshold=0.01, merge_budget=0,
                         criterion=criterion)
        tree.write((2, 0), 1.0)  # first, while it is the max at x = 2
        tree.write((0, 1), 10.0)
        tree.write((4, 1), 10.0)
        tree.write((2, 1), 10.0)
        assert tree.n_leaves == 2
        tree.merge_pass(8)
        tree.check()
        trees[criterion] = tree
    assert trees["value"].n_leaves == 2
    assert trees["value"].value((2, 0)) == pytest.approx(1.0, abs=TOL)
    assert trees["policy"].n_leaves == 1
    assert trees["policy"].value((2, 0)) == pytest.approx(0.0, abs=TOL)
    for tree in trees.values():  # the greedy policy is the same
        assert all(tree.max_over_actions((x,)) == ((1.0,), pytest.approx(10.0))
                   for x in range(5))


@pytest.mark.parametrize("margin", [0.0, 8.0])
def test_policy_gain_skips_updates_that_stay_below_the_max(margin: float):
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=20, breaking_threshold=0.5, gain_criterion="policy",
                     policy_margin=margin)
    tree.write((0, 1), 10.0)
    tree.write((4, 1), 10.0)
    # 3 stays 7 below the max 10 at x = 2: it gains nothing unless the margin covers that
    assert tree.adjust((2, 0), 3.0) is (margin > 7.0)
    before = tree.stats["ruptures"]
    assert tree.adjust((2, 0), 9.8 - tree.value((2, 0)))  # within 0.2 of the max: all of
    assert tree.value((2, 0)) == pytest.approx(9.8, abs=TOL)  # |delta| counts
    assert tree.stats["ruptures"] == before + (margin <= 7.0)


def test_the_value_gain_counts_an_update_far_below_the_max():
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=20, breaking_threshold=0.5, criterion="policy",
                     merge_budget=0)  # (which would merge the 3 away: it costs no policy)
    tree.write((0, 1), 10.0)
    tree.write((4, 1), 10.0)
    assert tree.adjust((2, 0), 3.0)  # the merge criterion alone leaves the gain |delta|
    assert tree.value((2, 0)) == pytest.approx(3.0, abs=TOL)


def test_halving_rupture_splits_the_leaf_in_the_middle_then_moves_q_to_its_target():
    dom = Domain(state=[Dim("x", 0, 8, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=20, merge_budget=0, rupture="halve")
    tree.write((1, 0), 4.0)  # x = 1 is inside [0, 8]: split at 4; y = 0 is an edge
    tree.check()
    assert boxes(tree) == {((0.0, 0.0), (4.0, 1.0)), ((4.0, 0.0), (8.0, 1.0))}
    assert tree.stats["ruptures"] == 1 and tree.n_prototypes == 6
    # (1, 0) is inside [0, 4]: the spread rule puts it on target through that leaf's corners
    assert tree.value((1, 0)) == pytest.approx(4.0, abs=TOL)
    assert tree.value((0, 0)) == pytest.approx(4.0 * 0.75 / 0.625, abs=TOL)
    assert tree.value((4, 0)) == pytest.approx(4.0 * 0.25 / 0.625, abs=TOL)
    assert tree.value((8, 0)) == 0.0 and tree.value((4, 1)) == 0.0
    tree.write((4, 1), -2.0)  # a corner now: exact, no rupture
    assert tree.stats["ruptures"] == 1
    assert tree.value((4, 1)) == pytest.approx(-2.0, abs=TOL)


def test_bisecting_rupture_cuts_only_the_widest_dimension_in_the_middle():
    dom = Domain(state=[Dim("x", 0, 8, 1)], action=[Dim("y", 0, 4, 1)])
    tree = make_tree(dom, capacity=20, merge_budget=0, rupture="bisect")
    tree.write((1, 1), 4.0)  # inside both; both span the whole domain: the tie goes to x
    tree.check()
    assert boxes(tree) == {((0.0, 0.0), (4.0, 4.0)), ((4.0, 0.0), (8.0, 4.0))}
    assert tree.stats["ruptures"] == 1 and tree.n_prototypes == 6  # one cut: 2 new
    assert tree.value((1, 1)) == pytest.approx(4.0, abs=TOL)  # spread in [0, 4] x [0, 4]
    assert tree.value((8, 0)) == 0.0 and tree.value((8, 4)) == 0.0
    tree.write((5, 1), 1.0)  # in [4, 8] x [0, 4]: x spans 1/2 of its domain, y all of it
    tree.check()
    assert ((4.0, 0.0), (8.0, 2.0)) in boxes(tree) and ((4.0, 2.0), (8.0, 4.0)) in boxes(tree)
    assert tree.value((5, 1)) == pytest.approx(1.0, abs=TOL)


def test_a_coarse_rupture_keeps_a_prototype_already_on_its_cut():
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 2, 1)])
    tree = make_tree(dom, capacity=40, merge_budget=0, rupture="bisect")
    tree.write((1, 1), 4.0)  # the root is cut at x = 2
    tree.write((1, 1), 6.0)  # the left leaf is cut at y = 1: (2, 1) hangs on the right leaf
    left = [tree.value((x, y)) for x in (0, 1) for y in (0, 1, 2)]
    # the prototype at (2, 1) holds 6, the right leaf's interpolation there is 4
    assert dict(tree.prototypes())[(2.0, 1.0)] == pytest.approx(6.0, abs=TOL)
    assert tree.value((2, 1)) == pytest.approx(4.0, abs=TOL)
    tree.write((4, 1), 1.0)  # the right leaf is cut at y = 1, through (2, 1); then (4, 1)
    tree.check()  # is a corner and gets exactly 1, and nothing left of x = 2 moves
    assert [tree.value((x, y)) for x in (0, 1) for y in (0, 1, 2)] == pytest.approx(left)
    assert dict(tree.prototypes())[(2.0, 1.0)] == pytest.approx(6.0, abs=TOL)
    assert tree.value((4, 1)) == pytest.approx(1.0, abs=TOL)


def test_bisecting_also_cuts_a_categorical_dimension_at_the_point():
    dom = Domain(state=[Dim("x", 0, 2, 1)], action=[Dim("code", 0, 4, 1, categorical=True)])
    tree = make_tree(dom, capacity=40, merge_budget=0, rupture="bisect")
    tree.write((0, 3), 5.0)  # x = 0 is an edge, the code is inside: cut at 3, not at 2
    tree.check()
    assert boxes(tree) == {((0.0, 0.0), (2.0, 3.0)), ((0.0, 3.0), (2.0, 4.0))}
    assert tree.value((0, 3)) == pytest.approx(5.0, abs=TOL)  # now a corner: exact
    assert tree.value((0, 2)) == pytest.approx(5.0 * 2 / 3, abs=TOL)
    tree.write((1, 1), 2.0)  # x halved at 1 (the one ordered cut), the code cut at 1 too
    tree.check()
    assert ((0.0, 0.0), (1.0, 1.0)) in boxes(tree) and ((1.0, 1.0), (2.0, 3.0)) in boxes(tree)
    assert tree.value((1, 1)) == pytest.approx(2.0, abs=TOL)


def test_a_small_update_never_interpolates_between_categories():
    dom = Domain(state=[Dim("x", 0, 2, 1)], action=[Dim("code", 0, 4, 1, categorical=True)])
    tree = make_tree(dom, capacity=40, merge_budget=0, breaking_threshold=1.0,
                     small_updates="adjust", rupture="bisect")
    assert tree.adjust((0, 2), 0.5)  # below b_th, but code 2 shares a leaf with 0 and 4
    assert tree.stats["ruptures"] == 1 and tree.stats["small_adjusts"] == 0
    assert tree.value((0, 2)) == pytest.approx(0.5, abs=TOL)
    assert tree.adjust((1, 2), 0.5)  # code 2 is now a face of its leaf: only x is inside
    assert tree.stats["ruptures"] == 1 and tree.stats["small_adjusts"] == 1
    tree.check()


def test_with_rupture_evidence_2_a_leaf_ruptures_on_its_second_large_update():
    dom = Domain(state=[Dim("x", 0, 8, 1)], action=[Dim("y", 0, 4, 1)])
    tree = make_tree(dom, capacity=40, merge_budget=0, rupture="bisect", rupture_evidence=2)
    assert tree.write((2, 1), 4.0)  # the root's first large update: convex, no rupture
    tree.check()
    assert tree.stats["ruptures"] == 0 and tree.stats["evidence_waits"] == 1
    # each corner moved towards 4 by its weight: Q(x) = 4 * sum of the squared weights
    w = np.array([0.75 * 0.75, 0.25 * 0.75, 0.75 * 0.25, 0.25 * 0.25])
    assert tree.value((2, 1)) == pytest.approx(4.0 * (w**2).sum(), abs=TOL)
    assert tree.value((0, 0)) == pytest.approx(4.0 * w[0], abs=TOL)
    assert tree.value((8, 4)) == pytest.approx(4.0 * w[3], abs=TOL)
    assert tree.write((2, 1), 4.0)  # the second: the root is cut at x = 4, then exact
    tree.check()
    assert tree.stats["ruptures"] == 1 and tree.stats["evidence_waits"] == 1
    assert boxes(tree) == {((0.0, 0.0), (4.0, 4.0)), ((4.0, 0.0), (8.0, 4.0))}
    assert tree.value((2, 1)) == pytest.approx(4.0, abs=TOL)
    assert tree.write((1, 3), -1.0)  # the new leaf counts afresh: its first waits
    assert tree.stats["ruptures"] == 1 and tree.stats["evidence_waits"] == 2


def test_a_merged_leaf_gathers_its_rupture_evidence_afresh():
    dom = Domain(state=[Dim("x", 0, 8, 1)], action=[Dim("y", 0, 4, 1)])
    tree = make_tree(dom, capacity=40, merge_budget=0, merging_threshold=100.0,
                     rupture="bisect", rupture_evidence=2)
    tree.write((2, 1), 4.0)
    tree.write((2, 1), 4.0)  # ruptured
    tree.write((6, 1), 1.0)  # the right leaf's first large update waits
    assert tree.stats["ruptures"] == 1 and tree.stats["evidence_waits"] == 2
    assert tree.merge_pass(16) == 1 and tree.n_leaves == 1  # everything within m_th
    tree.write((6, 1), 3.0)  # had the right leaf's count survived, this would rupture
    tree.check()
    assert tree.stats["ruptures"] == 1 and tree.stats["evidence_waits"] == 3


def test_rupture_evidence_never_interpolates_between_categories():
    dom = Domain(state=[Dim("x", 0, 2, 1)], action=[Dim("code", 0, 4, 1, categorical=True)])
    tree = make_tree(dom, capacity=40, merge_budget=0, rupture="bisect", rupture_evidence=3)
    assert tree.write((0, 2), 5.0)  # code 2 is inside the root: separate it now
    assert tree.stats["ruptures"] == 1 and tree.stats["evidence_waits"] == 0
    assert tree.value((0, 2)) == pytest.approx(5.0, abs=TOL)
    tree.check()


def test_halving_cuts_a_categorical_dimension_at_the_point():
    dom = Domain(state=[Dim("x", 0, 8, 1)], action=[Dim("code", 0, 4, 1, categorical=True)])
    tree = make_tree(dom, capacity=40, merge_budget=0, rupture="halve")
    tree.write((1, 3), 5.0)  # x halved at 4; the code cut at 3 itself, never at its middle
    tree.check()
    assert boxes(tree) == {((0.0, 0.0), (4.0, 3.0)), ((0.0, 3.0), (4.0, 4.0)),
                           ((4.0, 0.0), (8.0, 3.0)), ((4.0, 3.0), (8.0, 4.0))}
    assert tree.value((1, 3)) == pytest.approx(5.0, abs=TOL)


def test_range_scale_makes_thresholds_fractions_of_the_values_written():
    tree = make_tree(walkthrough_domain(), capacity=16, breaking_threshold=0.1,
                     merging_threshold=0.01, threshold_scale="range", initial_value=2.0)
    assert tree.thresholds == (0.0, 0.0)  # nothing but the initial value yet
    tree.write((1, 0), 12.0)
    assert tree.thresholds == pytest.approx((1.0, 0.1))
    tree.write((2, 0), -8.0)
    assert tree.thresholds == pytest.approx((2.0, 0.2))


def test_small_updates_adjust_the_corners_by_the_fallback_rule_instead_of_rupturing():
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=20, breaking_threshold=1.0, small_updates="adjust")
    assert tree.adjust((1, 0), 0.5)  # below b_th: no rupture; spread puts Q(1, 0) on target
    tree.check()
    assert tree.n_leaves == 1 and tree.stats["small_adjusts"] == 1
    assert tree.value((1, 0)) == pytest.approx(0.5, abs=TOL)
    assert tree.value((0, 0)) == pytest.approx(0.5 * 0.75 / 0.625, abs=TOL)
    assert tree.value((4, 0)) == pytest.approx(0.5 * 0.25 / 0.625, abs=TOL)
    assert tree.adjust((1, 0), 2.0)  # above b_th: a rupture
    assert tree.n_leaves == 2
    convex = make_tree(dom, capacity=20, breaking_threshold=1.0, small_updates="adjust",
                       fallback="convex")
    assert convex.adjust((1, 0), 0.5)  # each corner moves towards 0.5 by its weight
    assert convex.n_leaves == 1
    assert convex.value((0, 0)) == pytest.approx(0.75 * 0.5, abs=TOL)
    assert convex.value((4, 0)) == pytest.approx(0.25 * 0.5, abs=TOL)


# ---------------------------------------------------------------------- max over actions
def test_max_over_actions_finds_the_best_action_and_breaks_ties_low():
    dom = Domain(state=[Dim("s", 0, 2, 1)], action=[Dim("a", 0, 4, 1), Dim("b", -1, 1, 1)])
    tree = make_tree(dom, capacity=400, merge_budget=0)
    # Q == 0 everywhere: every action ties, the first one (lowest flat index) wins.
    assert tree.max_over_actions((1,)) == ((0.0, -1.0), 0.0)
    tree.write((1, 2, 0), 3.0)
    assert tree.max_over_actions((1,)) == ((2.0, 0.0), pytest.approx(3.0))
    tree.write((1, 4, 1), 3.0)  # a tie with a higher flat index
    action, v = tree.max_over_actions((1,))
    assert action == (2.0, 0.0) and v == pytest.approx(3.0)
    tree.write((1, 0, -1), 3.0)  # a tie with a lower flat index
    action, v = tree.max_over_actions((1,))
    assert action == (0.0, -1.0) and v == pytest.approx(3.0)
    # At s = 0 the best is an interpolated value.
    action, v = tree.max_over_actions((0,))
    row = [tree.value((0.0,) + tuple(a)) for a in dom.action_grid()]
    assert v == pytest.approx(max(row), abs=TOL)
    assert tree.value((0.0,) + action) == v


def test_max_over_actions_ties_across_leaves_go_to_the_lowest_action():
    dom = Domain(state=[Dim("s", 0, 2, 1)], action=[Dim("a", 0, 4, 1)])
    tree = make_tree(dom, capacity=400, merge_budget=0)
    tree.write((2, 2), 3.0)  # splits the action range at 2
    tree.write((2, 0), 3.0)
    tree.write((2, 4), 3.0)  # Q(2, a) = 3 for every a, over two leaves
    assert tree.n_leaves == 2
    assert tree.max_over_actions((2,)) == ((0.0,), 3.0)
    tree.write((2, 0), 2.0)  # now a = 2 (the upper leaf's low end) is the first maximiser
    assert tree.max_over_actions((2,)) == ((2.0,), 3.0)


def test_max_over_actions_finds_the_start_of_a_rounding_plateau():
    # Q(0, a) = lerp(1, 1 + ulp, a / 8) rounds to 1 + ulp from a = 5 on: the lowest maximiser
    # by brute force is a = 5, not the leaf's end a = 8.
    dom = Domain(state=[Dim("s", 0, 1, 1)], action=[Dim("a", 0, 8, 1)])
    tree = make_tree(dom, capacity=4, merge_budget=0)
    tree.write((0, 0), 1.0)
    tree.write((0, 8), math.nextafter(1.0, 2.0))
    row = [tree.value((0, a)) for a in range(9)]
    assert row[0] < row[8]
    action, best = tree.max_over_actions((0,))
    assert best == max(row)
    assert action == (float(row.index(max(row))),)


def test_max_over_actions_ignores_points_a_leaf_does_not_own():
    # Leaves (s, a0, a1): L1 = a0 [0,2] x a1 [0,2], L2 = a0 [0,2] x a1 [2,4], O = a0 [2,4] x
    # a1 [0,4]. The prototype at a = (2, 2) (value 1) is a corner of L1 and L2 but lies inside
    # O's face, and O owns that point: Q there is O's interpolation, 0. The maximum of Q(0, .)
    # is 0, not L1's corner value 1.
    dom = Domain(state=[Dim("s", 0, 1, 1)], action=[Dim("a0", 0, 4, 1), Dim("a1", 0, 4, 1)])
    tree = make_tree(dom, capacity=100, merging_threshold=1.0, merge_budget=0)
    tree.write((0, 2, 2), 1.0)
    set_prototype(tree, (0, 0, 2), -5.0)  # keeps L1 and L2 (and the non-sibling pairs) apart
    assert tree.merge_pass(20) == 1  # the two a0-upper leaves merge: dev 1 <= m_th
    assert boxes(tree) == {((0.0, 0.0, 0.0), (1.0, 2.0, 2.0)), ((0.0, 0.0, 2.0), (1.0, 2.0, 4.0)),
                           ((0.0, 2.0, 0.0), (1.0, 4.0, 4.0))}
    assert dict(tree.prototypes())[(0.0, 2.0, 2.0)] == 1.0
    assert tree.value((0, 2, 2)) == 0.0
    assert tree.max_over_actions((0,)) == ((0.0, 0.0), 0.0)


def test_max_over_actions_rejects_wrong_state_shape():
    tree = make_tree(walkthrough_domain(), capacity=16)
    with pytest.raises(ValueError, match="state"):
        tree.max_over_actions((1.0, 0.0))


# ------------------------------------------------------------------ snapping and clipping
def test_values_snap_and_clip_into_the_box():
    tree = make_tree(square(4), capacity=400, merge_budget=0)
    tree.write((4, 4), 8.0)
    assert tree.value((3.9, 4.2)) == tree.value((4, 4))
    assert tree.stats["clipped_points"] == 0  # 4.2 snaps to 4: inside
    assert tree.value((7.0, 9.0)) == tree.value((4, 4))
    assert tree.value((-3.0, 4.0)) == tree.value((0, 4))
    assert tree.stats["clipped_points"] == 2
    np.testing.assert_array_equal(tree.values(np.array([[2.1, 1.9], [9.0, 9.0]])),
                                  [tree.value((2, 2)), tree.value((4, 4))])
    assert tree.stats["clipped_points"] == 3


# ------------------------------------------------------------------------------- snapshot
def test_snapshot_is_json_and_consistent():
    tree = make_tree(square(4), capacity=50, merging_threshold=0.01, merge_budget=4)
    for p, v in (((2, 2), 1.0), ((1, 3), -2.0), ((3, 1), 0.5), ((4, 0), 2.0)):
        tree.write(p, v)
    snap = tree.snapshot()
    text = json.dumps(snap)
    back = json.loads(text)
    assert back["counts"]["prototypes"] == tree.n_prototypes == len(back["prototypes"])
    assert back["counts"]["leaves"] == tree.n_leaves == len(back["leaves"])
    assert back["counts"]["nodes"] == 2 * tree.n_leaves - 1
    assert back["counts"]["capacity"] == 50
    assert sorted((tuple(p["point"]), p["value"]) for p in back["prototypes"]) == \
        sorted(tree.prototypes())
    assert sorted((tuple(lf["low"]), tuple(lf["high"])) for lf in back["leaves"]) == \
        sorted(tree.leaves())
    assert [d["kind"] for d in back["dims"]] == ["state", "action"]
    assert back["thresholds"]["schedule"] == "constant"
    assert back["stats"] == tree.stats


# ------------------------------------------------------------------------ check() can fail
def test_check_detects_a_corrupted_tree():
    tree = make_tree(square(4), capacity=50, merge_budget=0)
    tree.write((2, 2), 1.0)
    tree.check()
    live = np.flatnonzero(tree._arrays.prc > 0)
    tree._arrays.prc[live[0]] += 1
    with pytest.raises(InvariantError):
        tree.check()


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"capacity": 3}, "capacity"),
        ({"capacity": 0}, "capacity"),
        ({"capacity": 4.5}, "capacity"),
        ({"breaking_threshold": -0.1}, "breaking_threshold"),
        ({"merging_threshold": -1e-9}, "merging_threshold"),
        ({"merging_threshold": float("nan")}, "merging_threshold"),
        ({"schedule": "falling"}, "schedule"),
        ({"merge_budget": -1}, "merge_budget"),
        ({"merge_budget": True}, "merge_budget"),
        ({"rupture_evidence": False}, "rupture_evidence"),
        ({"schedule_gain": -1.0}, "schedule_gain"),
        ({"threshold_scale": "relative"}, "threshold_scale"),
        ({"make_room": "anywhere"}, "make_room"),
        ({"fallback": "clip"}, "fallback"),
        ({"small_updates": "drop"}, "small_updates"),
        ({"criterion": "greedy"}, "criterion"),
        ({"rupture": "cross"}, "rupture"),
    ],
)
def test_bad_tree_parameters_raise(kwargs, match):
    params = {"capacity": 16} | kwargs
    with pytest.raises(ValueError, match=match):
        PrototypeTree(walkthrough_domain(), THESIS_RULES, **params)


def test_capacity_must_hold_one_leaf_in_three_dims():
    dom = Domain(state=[Dim("a", 0, 2, 1), Dim("b", 0, 2, 1)], action=[Dim("c", 0, 2, 1)])
    with pytest.raises(ValueError, match="capacity"):
        make_tree(dom, capacity=7)
    make_tree(dom, capacity=8).check()


def test_bad_update_arguments_raise():
    tree = make_tree(walkthrough_domain(), capacity=16)
    with pytest.raises(ValueError, match="delta"):
        tree.adjust((1, 0), float("nan"))
    with pytest.raises(ValueError, match="budget"):
        tree.merge_pass(-1)
    with pytest.raises(ValueError, match="coordinates"):
        tree.value((1.0,))


# ------------------------------------------------------------------------------ schedules
def test_constant_schedule_keeps_thresholds():
    tree = make_tree(square(4), capacity=20, breaking_threshold=0.1, merging_threshold=0.2,
                     merge_budget=0)
    assert tree.thresholds == (0.1, 0.2)
    tree.write((2, 2), 1.0)
    tree.write((1, 1), 1.0)
    assert tree.n_prototypes > 4
    assert tree.thresholds == (0.1, 0.2)


def test_rising_schedule_grows_thresholds_with_fill():
    # th = th0 (1 + gain fill / (1 - fill + eps)), fill = prototypes / capacity, eps small
    def bounds(th0, gain, fill):
        return th0 * (1 + gain * fill / (1 - fill + 1e-2)), th0 * (1 + gain * fill / (1 - fill))

    for gain in (1.0, 3.0):
        tree = make_tree(square(4), capacity=10, breaking_threshold=0.1, merging_threshold=0.2,
                         schedule="rising", schedule_gain=gain, merge_budget=0)
        seen = []
        for p in ((2, 0), (2, 4), (1, 0)):
            b, m = tree.thresholds
            fill = tree.n_prototypes / 10
            lo, hi = bounds(0.1, gain, fill)
            assert lo <= b <= hi
            assert m == pytest.approx(2 * b)
            seen.append(b)
            tree.adjust(p, 5.0)  # far above b_th: always applied
        assert seen == sorted(seen) and seen[0] < seen[-1]
        assert tree.n_prototypes == 8


def test_initial_value_is_q_everywhere():
    tree = make_tree(walkthrough_domain(), capacity=8, initial_value=2.5)
    assert np.all(tree.grid_values() == 2.5)
    assert tree.max_over_actions((1,)) == ((0.0,), 2.5)


# ------------------------------------------------- regressions and known discrepancies
def test_max_tie_matches_brute_force_under_rounding_one_action_dim():
    # Q(3, a) = -0.6 for every a in exact arithmetic; rounding of the interpolation may make
    # some actions differ in the last bit. The result must still be what evaluating every
    # action (with tree.value) and taking the lowest-index maximum gives.
    dom = Domain(state=[Dim("s", 0, 4, 1)], action=[Dim("a", 0, 3, 1)])
    tree = make_tree(dom, capacity=4, merge_budget=0)
    for p, v in (((0, 0), -1.2), ((4, 0), -0.4), ((0, 3), -0.6), ((4, 3), -0.6)):
        tree.write(p, v)  # corners only: one leaf
    for s in range(5):
        row = [tree.value((s, a)) for a in range(4)]
        action, best = tree.max_over_actions((s,))
        assert best == max(row)
        assert action == (float(row.index(max(row))),), (s, row, action)


@pytest.mark.xfail(strict=True, reason=(
    "known limitation (docs/decisions.md D5): with two or more action dimensions the max is "
    "exact in exact arithmetic only; where Q(s, .) is constant along an action dimension, "
    "rounding can make an inner action bitwise equal to the maximum with a lower flat index"))
def test_max_tie_broken_by_rounding_two_action_dims():
    dom = Domain(state=[Dim("s0", 0, 5, 1)], action=[Dim("a0", 0, 2, 1), Dim("a1", 0, 4, 1)])
    tree = make_tree(dom, capacity=12, breaking_threshold=0.0, merging_threshold=0.0,
                     merge_budget=0)
    tree.write((3, 1, 3), 10.0)
    tree.write((5, 0, 2), 0.0)
    # Q(4, a0, 4) is the same for every a0 in exact arithmetic
    row = [tree.value((4, a0, a1)) for a0 in range(3) for a1 in range(5)]
    action, best = tree.max_over_actions((4,))
    assert best == max(row)
    want = dom.action_point(row.index(max(row)))
    assert action == want  # at the time of writing: returns (2, 4), brute force says (1, 4)


def test_merge_cascade_can_move_written_value_k_thresholds():
    # Each merge is within m_th, but one update may merge several times (merge_budget 5), so
    # the written value is bounded by (merges in the update) * m_th, not by m_th: here the
    # rupture at (0, 1, 3) shares the neighbours' prototype at (0, 3, 3), whose value is not
    # the ruptured leaf's interpolation, and a cascade of merges restores the old leaf.
    dom = Domain(state=[Dim("s0", 0, 2, 1), Dim("s1", 0, 5, 1)], action=[Dim("a0", 0, 4, 1)])
    tree = make_tree(dom, capacity=52, breaking_threshold=0.0, merging_threshold=0.5,
                     schedule="rising", merge_budget=5)
    tree.write((0, 3, 2), 4.0)
    tree.write((0, 4, 3), 0.0)
    tree.adjust((0, 3, 2), 1.0)
    tree.check()
    m_th = tree.thresholds[1]
    target = tree.value((0, 1, 3)) - 1.0
    merges, ruptures = tree.stats["merges"], tree.stats["ruptures"]
    tree.adjust((0, 1, 3), -1.0)
    tree.check()
    k = tree.stats["merges"] - merges
    assert tree.stats["ruptures"] == ruptures + 1
    assert k >= 2
    assert abs(tree.value((0, 1, 3)) - target) <= k * m_th + TOL


def test_written_value_survives_capacity_pressure():
    dom = Domain(state=[Dim("s0", 0, 8, 1)], action=[Dim("a0", 0, 8, 1)])
    tree = make_tree(dom, capacity=16, breaking_threshold=0.0, merging_threshold=2.0,
                     schedule="constant", merge_budget=2)
    tree.write((2, 3), -16.0)
    tree.adjust((3, 6), 1.0)
    assert tree.n_prototypes == 13  # the cross at (6, 5) needs 5 more: merges first
    tree.write((6, 5), -1.0)
    tree.check()
    # Regression: the rupture used to apply delta to the merged Q (-3.2 + 1.93), and a second
    # merge then dropped (6, 5), leaving Q(6, 5) = -3.2, 2.2 from the target (m_th = 2).
    assert tree.value((6, 5)) == pytest.approx(-1.0, abs=TOL)


def test_kernel_argsort_is_numpys_stable_argsort() -> None:
    from mpq_cli.approx._tree import stable_argsort as _argsort

    rng = np.random.default_rng(0)
    for m in (0, 1, 2, 3, 7, 64, 257):
        for _ in range(10):
            keys = rng.integers(0, 5, m).astype(np.int64)
            order, tmp = np.empty(m, np.int64), np.empty(m, np.int64)
            _argsort(keys, order, tmp)
            np.testing.assert_array_equal(order, np.argsort(keys, kind="stable"))


# ------------------------------------------------------- a capacity beyond the grid (issue 26)
def test_a_capacity_beyond_the_grid_holds_the_same_trees_in_arrays_of_the_grid():
    dom = square(4)  # 25 grid points
    rng = np.random.default_rng(3)
    writes = [(tuple(float(c) for c in rng.integers(0, 5, 2)), float(rng.normal()))
              for _ in range(200)]
    trees = {}
    for capacity in (25, 10_000_000):
        for schedule in ("constant", "rising"):
            tree = make_tree(dom, capacity=capacity, schedule=schedule,
                             breaking_threshold=0.1, merging_threshold=0.05)
            assert tree._arrays.prc.shape[0] == tree.slots == 25  # not 10 million
            assert tree.capacity == capacity
            for p, v in writes:
                tree.adjust(p, v - tree.value(p))
                tree.check()
            trees[capacity, schedule] = tree
    # the constant schedule never sees N: the same trees
    assert frozen(trees[25, "constant"]) == frozen(trees[10_000_000, "constant"])
    # the rising one measures its fill by N, not by the arrays' size
    tree = trees[10_000_000, "rising"]
    fill = tree.n_prototypes / 10_000_000
    b_th, _ = tree.thresholds
    assert b_th == pytest.approx(0.1 * (1 + fill / (1 - fill + 1e-3)))


@pytest.mark.parametrize("guard", [False, True])
def test_guard_states_keeps_a_point_rupture_from_moving_another_states_greedy_action(
        guard: bool):
    # one leaf over x = 0..4; y = 1 is worth 5 at x = 4, so it is the greedy action at x = 2
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=30, breaking_threshold=0.0, merge_budget=0,
                     guard_states=guard)
    tree.write((4, 1), 5.0)  # a corner: exact
    assert tree.max_over_actions((2,)) == ((1.0,), pytest.approx(2.5))
    tree.write((1, 0), 10.0)  # inside the leaf along x: a point rupture, exact at (1, 0)
    tree.check()
    assert tree.value((1, 0)) == pytest.approx(10.0)
    if guard:  # cut at x = 2 first: Q(2, 0) would have passed the max at x = 2 (2.5)
        assert tree.stats["guard_cuts"] == 1 and tree.n_leaves == 3
        assert tree.max_over_actions((2,)) == ((1.0,), pytest.approx(2.5))
        assert tree.value((3, 0)) == 0.0
    else:  # the cross's leaf [1, 4] carries 10 at (1, 0) to x = 2 and 3 on y = 0
        assert tree.stats["guard_cuts"] == 0 and tree.n_leaves == 2
        assert tree.max_over_actions((2,)) == ((0.0,), pytest.approx(20 / 3))


@pytest.mark.parametrize("guard", [False, True])
def test_guard_states_keeps_a_lowered_point_from_lowering_another_states_max(guard: bool):
    dom = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("y", 0, 1, 1)])
    tree = make_tree(dom, capacity=30, breaking_threshold=0.0, merge_budget=0,
                     guard_states=guard)
    tree.write((0, 0), 10.0)
    tree.write((4, 0), 10.0)  # y = 0 is worth 10, and the max, at every x
    tree.write((1, 0), 0.0)  # a point rupture lowering (1, 0), which is the max at x = 1
    tree.check()
    assert tree.value((1, 0)) == pytest.approx(0.0)
    if guard:  # the max at x = 2 and x = 3 stays 10: cut at x = 2 first
        assert tree.stats["guard_cuts"] == 1
        assert [tree.value((x, 0)) for x in (2, 3)] == [pytest.approx(10.0)] * 2
    else:
        assert [tree.value((x, 0)) for x in (2, 3)] == [pytest.approx(10 / 3),
                                                        pytest.approx(20 / 3)]
