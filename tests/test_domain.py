"""The domain: dimensions, grids, snapping, clipping and the flat action index
(docs/decisions.md D2)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mpq_cli.domain import Dim, Domain


def seller_like() -> Domain:
    return Domain(state=[Dim("p", 0, 10, 1), Dim("v", -1, 1, 0.5)],
                  action=[Dim("a", 0, 3, 1), Dim("b", 2.5, 3.5, 0.25)])


# ------------------------------------------------------------------------------ Dim grids
@pytest.mark.parametrize(
    "dim, n, grid",
    [
        (Dim("x", 0, 2, 1), 3, [0.0, 1.0, 2.0]),
        (Dim("x", -1, 1, 0.5), 5, [-1.0, -0.5, 0.0, 0.5, 1.0]),
        (Dim("x", 2.5, 3.5, 0.25), 5, [2.5, 2.75, 3.0, 3.25, 3.5]),
        (Dim("x", 0, 1, 0.1), 11, [round(0.1 * k, 12) for k in range(11)]),
        (Dim("x", 0, 1, 1), 2, [0.0, 1.0]),
    ],
)
def test_dim_counts_and_grid(dim, n, grid):
    assert dim.n == n
    np.testing.assert_allclose(dim.grid(), grid, atol=1e-12)
    assert dim.coord(0) == dim.low
    assert dim.coord(n - 1) == pytest.approx(dim.high, abs=1e-12)


def test_dim_fields():
    d = Dim("angle", -0.5, 0.5, 0.01)
    assert (d.name, d.low, d.high, d.resolution) == ("angle", -0.5, 0.5, 0.01)
    assert d.n == 101


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "args, match",
    [
        (("speed", 1, 1, 1), r"'speed'.*low"),
        (("speed", 2, 1, 1), r"'speed'.*low"),
        (("speed", 0, 1, 0), r"'speed'.*resolution"),
        (("speed", 0, 1, -0.5), r"'speed'.*resolution"),
        (("speed", 0, 1, 0.3), r"'speed'.*whole number"),
        (("speed", 0, 2.5, 1), r"'speed'.*whole number"),
        (("speed", 0, float("inf"), 1), r"'speed'"),
        (("speed", float("nan"), 1, 1), r"'speed'"),
    ],
)
def test_bad_dim_raises_naming_the_dimension(args, match):
    with pytest.raises(ValueError, match=match):
        Dim(*args)


def test_bad_domain_raises():
    with pytest.raises(ValueError, match="state"):
        Domain(state=[], action=[Dim("a", 0, 1, 1)])
    with pytest.raises(ValueError, match="action"):
        Domain(state=[Dim("s", 0, 1, 1)], action=[])
    with pytest.raises(ValueError, match="'x'"):
        Domain(state=[Dim("x", 0, 1, 1)], action=[Dim("x", 0, 2, 1)])


# ------------------------------------------------------------------------ domain shape
def test_domain_shape_and_counts():
    dom = seller_like()
    assert dom.d == 4 and dom.n_state == 2 and dom.n_action_dims == 2
    assert dom.shape == (11, 5, 4, 5)
    assert dom.n_actions == 20
    assert [d.name for d in dom.dims] == ["p", "v", "a", "b"]
    assert dom.state[0].name == "p" and dom.action[1].name == "b"
    np.testing.assert_array_equal(dom.lows(), [0, -1, 0, 2.5])
    np.testing.assert_array_equal(dom.resolutions(), [1, 0.5, 1, 0.25])


# --------------------------------------------------------------------- snapping / clipping
def test_index_snaps_to_nearest_grid_point():
    dom = seller_like()
    k, clipped = dom.index((3.4, -0.3, 1.6, 2.8))
    assert not clipped
    assert k.tolist() == [3, 1, 2, 1]
    assert dom.coords(k) == (3.0, -0.5, 2.0, 2.75)
    k, clipped = dom.index((9.6, 0.74, 0.0, 3.4))
    assert not clipped
    assert k.tolist() == [10, 3, 0, 4]


def test_index_clips_and_reports_it():
    dom = seller_like()
    k, clipped = dom.index((12.0, -1.0, 0.0, 2.5))
    assert clipped and k.tolist() == [10, 0, 0, 0]
    k, clipped = dom.index((0.0, -7.0, 3.0, 3.5))
    assert clipped and k.tolist() == [0, 0, 3, 4]
    # within half a step of the boundary snaps onto it: not a clip
    k, clipped = dom.index((10.4, 1.2, -0.4, 2.4))
    assert not clipped and k.tolist() == [10, 4, 0, 0]


def test_every_grid_point_is_its_own_snap():
    dom = Domain(state=[Dim("x", -1, 1, 0.5)], action=[Dim("y", 0.25, 1.0, 0.25)])
    for idx in itertools.product(*(range(n) for n in dom.shape)):
        k, clipped = dom.index(dom.coords(idx))
        assert not clipped and tuple(k.tolist()) == idx


def test_index_rejects_wrong_length():
    with pytest.raises(ValueError, match="coordinates"):
        seller_like().index((1.0, 2.0))


# ----------------------------------------------------------------------- action indexing
def test_action_index_is_c_order():
    dom = seller_like()  # action dims: a (4 points), b (5 points)
    assert dom.action_index((0, 0)) == 0
    assert dom.action_index((0, 1)) == 1  # the last action dimension varies fastest
    assert dom.action_index((1, 0)) == 5
    assert dom.action_index((3, 4)) == 19
    assert dom.action_point(0) == (0.0, 2.5)
    assert dom.action_point(1) == (0.0, 2.75)
    assert dom.action_point(5) == (1.0, 2.5)
    assert dom.action_point(19) == (3.0, 3.5)


def test_action_index_and_point_round_trip():
    dom = seller_like()
    grid = dom.action_grid()
    assert grid.shape == (dom.n_actions, 2)
    for flat in range(dom.n_actions):
        point = dom.action_point(flat)
        assert tuple(grid[flat]) == point
        ks = [int(round((c - d.low) / d.resolution)) for c, d in zip(point, dom.action,
                                                                      strict=True)]
        assert dom.action_index(ks) == flat
    assert len({tuple(r) for r in grid}) == dom.n_actions


def test_state_index_snaps_and_clips_the_state_part():
    dom = Domain(state=[Dim("s0", 0, 2, 0.5), Dim("s1", -1, 1, 1)], action=[Dim("a", 0, 3, 1)])
    idx, clipped = dom.state_index([0.7, 5.0])
    assert idx.tolist() == [1, 2] and clipped
    idx, clipped = dom.state_index([2.0, -1.0])
    assert idx.tolist() == [4, 0] and not clipped
    with pytest.raises(ValueError, match="state"):
        dom.state_index([1.0])


def test_grid_index_on_rows_and_a_range_of_dimensions():
    dom = Domain(state=[Dim("s", 0, 2, 0.5)], action=[Dim("a0", -1, 1, 1), Dim("a1", 0, 4, 2)])
    idx, clipped = dom.grid_index([[0.2, 6.0], [-1.0, 2.9]], first=1)  # the action dims
    assert idx.tolist() == [[1, 2], [0, 1]] and clipped.tolist() == [True, False]
    idx, clipped = dom.grid_index([1.3])
    assert idx.tolist() == [3] and not clipped
    with pytest.raises(ValueError, match="dimensions"):
        dom.grid_index([[0.0, 0.0]], first=2)


@pytest.mark.parametrize("first", [0, 1])
def test_cell_is_grid_index_of_one_point(first):
    dom = Domain([Dim("x", -1.0, 1.0, 0.25), Dim("y", 0, 10, 1)], [Dim("a", 0, 0.3, 0.1)])
    rng = np.random.default_rng(1)
    k = dom.d - first
    lows, highs = dom.lows()[first:], dom.lows()[first:] + dom.resolutions()[first:] * (
        np.array(dom.shape[first:]) - 1)
    points = [rng.uniform(lows - 1, highs + 1) for _ in range(500)]
    points += [lows + dom.resolutions()[first:] * (np.arange(k) + 0.5)]  # ties go to even
    for p in points:
        idx, clipped = dom.grid_index(p, first)
        got, got_clipped = dom.cell(p.tolist(), first)
        assert got == tuple(int(v) for v in idx) and got_clipped == bool(clipped), p
        assert all(type(v) is int for v in got) and type(got_clipped) is bool
    # NaN has no grid point, and an infinity is a broken input: both refuse it, alike
    where = f"state coordinate {first}"  # both dims from `first` on are the state's
    for bad in (np.nan, np.inf):
        p = np.array([bad] + [0.0] * (k - 1))
        for snap in (lambda p: dom.grid_index(p, first), lambda p: dom.cell(p.tolist(), first)):
            with pytest.raises(ValueError, match=f"^{where} must be finite, got {bad}$"):
                snap(p)
    with pytest.raises(ValueError, match="not among"):
        dom.cell([0.0] * (k + 1), first)
