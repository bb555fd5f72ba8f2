"""Tile coding (CMAC, tiles3's algorithm): active tiles, generalisation, the hashed index
table's memory bound and determinism, Q-learning on the corridor, settings, snapshot."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.table import QTable
from mpq_cli.approx.tiles import TileCoding, TilesConfig
from mpq_cli.domain import Dim, Domain

from .corridor import DOMAIN, step

# a plane of 8 x 4 units, two actions: with tiles=8 a tile is 1 x 0.5 wide
PLANE = Domain(state=[Dim("x", 0, 8, 1), Dim("y", -2, 2, 0.5)], action=[Dim("a", 0, 1, 1)])
WIDTH = np.array([1.0, 0.5])
BIG = 1 << 20  # a table that never fills in these tests
# 60 points along a line through the plane, alternating actions
TRACE = [((0.1 * k % 8, (0.37 * k) % 4 - 2), (k % 2,)) for k in range(60)]

xs = st.floats(0.0, 8.0, allow_nan=False)
ys = st.floats(-2.0, 2.0, allow_nan=False)
points = st.tuples(xs, ys)


def plane(**kw) -> TileCoding:
    cfg = {"tilings": 8, "tiles": 8, "memory": BIG} | kw
    return TileCoding(PLANE, TilesConfig(**cfg), alpha=0.5, gamma=0.9)


def shared(ap: TileCoding, p, q, action=(0,)) -> int:
    return len(set(ap.active(p, action)) & set(ap.active(q, action)))


@given(points, st.integers(0, 1), st.sampled_from([1, 2, 3, 4, 8, 16]))
def test_every_point_activates_one_distinct_tile_per_tiling(p, a, n):
    ap = plane(tilings=n)
    idx = ap.active(p, (a,))
    assert len(idx) == n and len(set(idx)) == n
    assert ap.tiles_in_use == n  # given out once each
    assert ap.active(p, (a,)) == idx  # the same point again: the same tiles, none given out


@given(points, points)
def test_tiles_are_shared_only_within_a_tile_width(p, q):
    ap = plane()
    apart = np.abs(np.subtract(p, q)) / WIDTH  # in tile widths, per dimension
    n = ap.config.tilings
    if np.any(apart > 1.0 + 1e-9):  # beyond a tile width in any dimension: nothing shared
        assert shared(ap, p, q) == 0
    # tiles3's displacements i (1, 3) / n: dimension j separates the two points in at most
    # ceil(n * apart_j) tilings, so at least n - sum of those remain shared (n a power of 2)
    bound = n - sum(math.ceil(n * d + 1e-9) for d in apart)
    assert shared(ap, p, q) >= bound
    if apart.sum() < 1.0 - len(apart) / n - 1e-9:  # close in L1: some tile in common
        assert shared(ap, p, q) >= 1


class IHT:
    """Sutton's tiles3 index hash table, as published (getindex without readonly)."""

    def __init__(self, size: int) -> None:
        self.size, self.overfull = size, 0
        self.dictionary: dict[tuple[int, ...], int] = {}

    def getindex(self, obj: tuple[int, ...]) -> int:
        if obj in self.dictionary:
            return self.dictionary[obj]
        if len(self.dictionary) >= self.size:
            self.overfull += 1
            return hash(obj) % self.size
        self.dictionary[obj] = len(self.dictionary)
        return self.dictionary[obj]


def tiles3(iht: IHT, numtilings: int, floats, ints) -> list[int]:
    """Sutton's tiles3 ``tiles()``, as published."""
    qfloats = [math.floor(f * numtilings) for f in floats]
    out = []
    for tiling in range(numtilings):
        tiling_x2 = tiling * 2
        coords = [tiling]
        b = tiling
        for q in qfloats:
            coords.append((q + b) // numtilings)
            b += tiling_x2
        coords.extend(ints)
        out.append(iht.getindex(tuple(coords)))
    return out


@settings(max_examples=30)
@given(st.lists(st.tuples(points, st.integers(0, 1)), min_size=1, max_size=30),
       st.sampled_from([1, 4, 8]), st.integers(8, 100))
def test_indices_are_tiles3s(trace, n, memory):
    # tiles3 on floats in tile widths from the box's low corner, the action's index as ints
    ap, iht = plane(tilings=n, memory=memory), IHT(memory)
    for (x, y), a in trace:
        assert ap.active((x, y), (a,)) == tiles3(iht, n, [x / 1.0, (y + 2.0) / 0.5], [a])
    assert ap.collisions == iht.overfull


def test_indices_are_tiles3s_through_a_full_table():
    ap, iht = plane(memory=64), IHT(64)
    for (x, y), a in TRACE:  # points close together that fill the table on the way
        assert ap.active((x, y), a) == tiles3(iht, 8, [x / 1.0, (y + 2.0) / 0.5], list(a))
    assert ap.tiles_in_use == 64 and ap.collisions == iht.overfull > 0


def test_close_along_the_diagonal_is_not_enough_to_share():
    # the generalisation region is not the tile's box: two points 0.9 of a tile apart in
    # both dimensions fall apart in all 8 tilings, while 0.9 apart in one dimension share
    ap = plane()
    assert shared(ap, (0.3, 0.15), (1.2, 0.6)) == 0
    assert shared(ap, (0.3, 0.15), (1.2, 0.15)) >= 1
    assert shared(ap, (0.3, 0.15), (0.3, 0.6)) >= 1


def test_actions_have_their_own_tiles():
    ap = plane()
    assert not set(ap.active((3.3, 0.1), (0,))) & set(ap.active((3.3, 0.1), (1,)))
    ap.learn((3.3, 0.1), (1,), 1.0, (3.3, 0.1), True)
    assert ap.value((3.3, 0.1), (0,)) == 0.0
    assert ap.value((3.3, 0.1), (1,)) == pytest.approx(0.5)


def test_the_shared_interface_on_the_corridor():
    ap = TileCoding(DOMAIN, alpha=1.0, gamma=0.9)  # 8 tilings of 8 tiles over [0, 4]
    assert isinstance(ap, Approximator)
    learn_corridor(ap, 5)
    ap.finish()
    for x in range(5):
        action, value = ap.greedy([x])
        assert action[0] in (-1.0, 0.0, 1.0)
        assert value == ap.value([x], action) == max(ap.value([x], [a]) for a in (-1, 0, 1))
    assert ap.greedy([3])[0] == (1.0,)


def learn_corridor(ap: Approximator, sweeps: int) -> None:
    for _ in range(sweeps):  # every (x, a) of the non-terminal cells, in order
        for x in range(4):
            for a in (-1, 0, 1):
                nxt, r, done = step(x, a)
                ap.learn([x], [a], r, [nxt], done)


def test_corridor_reaches_the_tables_policy():
    # 2 tiles over [0, 4]: neighbouring cells share half their tiles, so this generalises
    tiles = TileCoding(DOMAIN, TilesConfig(tiles=2), alpha=1.0, gamma=0.9)
    table = QTable(DOMAIN, alpha=1.0, gamma=0.9)
    learn_corridor(tiles, 20)
    learn_corridor(table, 20)
    policy = [table.greedy([x])[0] for x in range(4)]
    assert policy == [(1.0,)] * 4
    assert [tiles.greedy([x])[0] for x in range(4)] == policy
    for x in range(4):
        assert tiles.value([x], [1]) == pytest.approx(table.value([x], [1]), abs=0.01)


def test_tiles_aligned_with_the_grid_are_the_table():
    # 4 tiles over [0, 4]: every tiling puts cell k in tile k, so each cell owns its 8 tiles
    tiles = TileCoding(DOMAIN, TilesConfig(tiles=4), alpha=1.0, gamma=0.9)
    table = QTable(DOMAIN, alpha=1.0, gamma=0.9)
    learn_corridor(tiles, 3)
    learn_corridor(table, 3)
    for x in range(5):
        for a in (-1, 0, 1):
            assert tiles.value([x], [a]) == pytest.approx(table.value([x], [a]), abs=1e-12)


def test_learn_moves_q_by_the_update_and_each_tile_by_alpha_over_n():
    ap = TileCoding(PLANE, TilesConfig(tilings=4, memory=BIG, initial_value=2.0),
                    alpha=0.5, gamma=0.9)
    s, s2 = (2.2, 0.3), (2.9, 0.6)
    assert ap.value(s, (1,)) == pytest.approx(2.0)
    ap.learn(s2, (0,), -1.0, s2, True)  # Q(s2, 0) = 2 + 0.5 (-1 - 2) = 0.5; Q(s2, 1) = 2
    before = ap.value(s, (1,))
    target = -1.0 + 0.9 * max(ap.value(s2, (0,)), ap.value(s2, (1,)))
    up = ap.learn(s, (1,), -1.0, s2, False)
    assert isinstance(up, Update) and up.applied
    assert up.delta == pytest.approx(0.5 * (target - before))
    assert ap.value(s, (1,)) == pytest.approx(before + up.delta)
    weights = ap.snapshot()["weights"]
    assert len(weights) == ap.tiles_in_use == 8  # the entries given out, no more
    assert ap.value(s, (1,)) == pytest.approx(sum(weights[k] for k in ap.active(s, (1,))))
    moved = [k for k, w in enumerate(weights) if w != 0.5]  # initial_value / tilings
    assert len(moved) == 8  # the terminal update's 4 tiles and these 4
    assert up.delta < 0 and ap.value(s, (0,)) == pytest.approx(2.0)


def test_greedy_is_the_max_over_actions_ties_to_the_lowest():
    ap = plane()
    assert ap.greedy((1.0, 1.0)) == ((0.0,), 0.0)  # all equal: action 0
    ap.learn((1.0, 1.0), (1,), 1.0, (1.0, 1.0), True)
    action, value = ap.greedy((1.0, 1.0))
    assert action == (1.0,) and value == ap.value((1.0, 1.0), (1,))
    ap.learn((1.0, 1.0), (0,), 3.0, (1.0, 1.0), True)
    assert ap.greedy((1.0, 1.0))[0] == (0.0,)


def test_points_outside_the_box_are_clipped_and_counted():
    ap = plane()
    assert ap.active((9.5, -3.0), (0,)) == ap.active((8.0, -2.0), (0,))
    assert ap.clipped == 1
    ap.value((4.0, 2.5), (1,))
    ap.greedy((-1.0, 0.0))
    assert ap.clipped == 3
    ap.value((4.0, 0.0), (1,))
    assert ap.clipped == 3
    # actions snap to the action grid, and one outside it is clipped (the point counts once)
    assert ap.active((4.0, 0.0), (0.4,)) == ap.active((4.0, 0.0), (0,))
    assert ap.active((4.0, 0.0), np.array([0.6])) == ap.active((4.0, 0.0), (1,))
    assert ap.clipped == 3
    assert ap.active((9.0, 0.0), (3.0,)) == ap.active((8.0, 0.0), (1,))
    assert ap.clipped == 4
    with pytest.raises(ValueError, match="finite"):
        ap.value((math.nan, 0.0), (0,))
    with pytest.raises(ValueError, match="coordinates"):
        ap.value((1.0,), (0,))


def test_looking_up_never_gives_out_tiles():
    ap = plane()
    for p in [(0.5, 0.5), (7.0, -1.0)]:
        ap.greedy(p)
        ap.value(p, (1,))
    assert ap.tuples == 1
    ap.learn((0.5, 0.5), (1,), 1.0, (7.0, -1.0), False)  # s' is read, not given tiles
    assert ap.tuples == 8 + 1


@pytest.mark.parametrize(("kw", "field"), [
    ({"tilings": 0}, "tilings"), ({"tilings": 2.0}, "tilings"), ({"tilings": True}, "tilings"),
    ({"tiles": 0}, "tiles"), ({"memory": 0}, "memory"), ({"tilings": 8, "memory": 7}, "memory"),
    ({"initial_value": math.inf}, "initial_value"), ({"initial_value": math.nan}, "initial_value"),
])
def test_bad_settings_name_the_field(kw, field):
    with pytest.raises(ValueError, match=rf"^{field}: must"):
        TilesConfig(**kw)


@pytest.mark.parametrize(("kw", "field"), [
    ({"alpha": 0.0}, "alpha"), ({"alpha": 1.5}, "alpha"), ({"gamma": -0.1}, "gamma"),
    ({"gamma": 1.01}, "gamma"),
])
def test_alpha_and_gamma_out_of_range(kw, field):
    with pytest.raises(ValueError, match=rf"^{field}: must be a number in"):
        TileCoding(DOMAIN, TilesConfig(), **kw)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(points, st.integers(0, 1), points), min_size=1, max_size=40),
       st.integers(4, 40))
def test_tuples_are_tiles_in_use_plus_one_within_memory(experiences, memory):
    small = plane(tilings=4, memory=memory)
    big = plane(tilings=4)  # the same experiences with room for every tile: names seen
    for s, a, s2 in experiences:
        for ap in (small, big):
            ap.learn(s, (a,), -1.0, s2, False)
            assert ap.tuples == ap.tiles_in_use + 1
        assert small.tuples <= memory + 1
        assert small.tiles_in_use == min(memory, big.tiles_in_use)
        assert small.collisions == 0 or small.tiles_in_use == memory


def test_a_full_table_reads_what_learning_would_update():
    ap = plane(tilings=4, memory=6)  # full after the second experience
    rng = np.random.default_rng(3)
    for _ in range(200):
        s, s2 = (rng.uniform(0, 8), rng.uniform(-2, 2)), (rng.uniform(0, 8), rng.uniform(-2, 2))
        a, r = (int(rng.integers(2)),), float(rng.normal())
        future = max(ap.value(s2, (0,)), ap.value(s2, (1,)))
        assert ap.greedy(s2)[1] == future  # bitwise: the same sums in the same order
        before = ap.value(s, a)
        # inserting (s, a)'s tiles first may fill the table and move s' unseen tiles
        names_full = ap.tiles_in_use == 6
        up = ap.learn(s, a, r, s2, False)
        if names_full:  # what value read is what learning updated, to the bit
            assert up.delta == 0.5 * (r + 0.9 * future - before)
    assert ap.tiles_in_use == 6 and ap.collisions > 0
    assert np.all(np.isfinite(ap.snapshot()["weights"]))


_INDICES = """
from approx.test_tiles import TRACE, plane  # this module, under the tests folder

ap = plane(memory=64)
print([ap.active(s, a) for s, a in TRACE])
"""


def test_the_index_table_is_deterministic():
    one, two = plane(memory=64), plane(memory=64)  # fills up: hashed indices are used too
    first = [one.active(s, a) for s, a in TRACE]
    assert [two.active(s, a) for s, a in TRACE] == first
    assert one.collisions > 0
    # and across processes, whatever the string-hash seed (tuples of ints hash the same)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = os.environ | {"PYTHONHASHSEED": "12345",
                        "PYTHONPATH": os.pathsep.join([root, os.path.join(root, "tests")])}
    out = subprocess.run([sys.executable, "-c", _INDICES], capture_output=True, text=True,
                         env=env, check=True)
    assert json.loads(out.stdout) == first


def test_snapshot_is_json():
    ap = plane(memory=100)
    for s, a in TRACE[:20]:
        ap.learn(s, a, 1.0, (4.0, 0.0), False)
    ap.value((9.0, 0.0), (0,))
    snap = json.loads(json.dumps(ap.snapshot()))
    assert snap["approx"] == "tiles"
    assert snap["config"] == {"tilings": 8, "tiles": 8, "memory": 100, "initial_value": 0.0}
    assert snap["tiles_in_use"] == ap.tiles_in_use == len(snap["weights"]) == 100
    assert snap["tuples"] == 101 and snap["clipped_points"] == 1
    assert any(w != 0.0 for w in snap["weights"])
    huge = plane(memory=10**12)  # weights are held for the tiles given out, not for memory
    huge.learn((1.0, 1.0), (0,), 1.0, (4.0, 0.0), True)
    assert len(huge.snapshot()["weights"]) == 8


@pytest.mark.parametrize("memory", [BIG, 64])
def test_the_max_over_many_actions_reads_what_value_reads(memory):
    # 20 actions take the vectorised max over actions; value() reads tile by tile. They must
    # agree exactly while the table fills, and after it is full and indices are shared
    line = Domain(state=[Dim("x", 0, 10, 1)], action=[Dim("a", 0, 19, 1)])
    ap = TileCoding(line, TilesConfig(tilings=4, tiles=5, memory=memory), alpha=0.5, gamma=0.9)
    rng = np.random.default_rng(3)
    for k in range(400):
        x, a = float(rng.uniform(0, 10)), float(rng.integers(20))
        ap.learn([x], [a], float(rng.normal()), [float(rng.uniform(0, 10))], False)
        if k % 50 == 0 or k == 399:
            for s in (0.0, 2.5, 7.3, 10.0):
                values = [ap.value([s], [b]) for b in range(20)]
                action, best = ap.greedy([s])
                assert best == max(values) and action == (float(values.index(best)),)
    assert (ap.collisions > 0) == (memory == 64)
