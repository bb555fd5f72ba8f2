"""Every approximator honours the shared interface the runner relies on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.batch_tree import BatchTreeConfig, BatchTreeLearner
from mpq_cli.approx.lspi import LSPIApproximator, LSPIConfig
from mpq_cli.approx.moving import MovingConfig, MovingPrototypes
from mpq_cli.approx.table import QTable
from mpq_cli.domain import Dim, Domain

from .corridor import DOMAIN, step


def make(name: str) -> Approximator:
    if name == "moving":
        return MovingPrototypes(DOMAIN, MovingConfig(capacity=64), alpha=1.0, gamma=0.9)
    if name == "table":
        return QTable(DOMAIN, alpha=1.0, gamma=0.9)
    if name == "batch":
        # the thesis's variance rule (variance vs 0.1 x range) would stop at the root on
        # rewards this sparse (variance 0.0475 < 0.1): see docs/decisions.md D16
        cfg = BatchTreeConfig(batch_size=60, sweeps=8, variance_fraction=0.0)
        return BatchTreeLearner(DOMAIN, cfg, alpha=1.0, gamma=0.9)
    return LSPIApproximator(DOMAIN, LSPIConfig(basis="polynomial", degree=2), gamma=0.9)


@pytest.mark.parametrize("name", ["moving", "table", "batch", "lspi"])
def test_shared_interface(name):
    ap = make(name)
    assert isinstance(ap, Approximator)
    for _ in range(5):  # every (x, a) of the non-terminal cells, a few times over
        for x in range(4):
            for a in (-1, 0, 1):
                nxt, r, done = step(x, a)
                up = ap.learn([x], [a], r, [nxt], done)
                assert isinstance(up, Update)
    ap.finish()
    assert isinstance(ap.tuples, int) and ap.tuples >= 1
    for x in range(5):
        action, value = ap.greedy([x])
        assert len(action) == 1 and action[0] in (-1.0, 0.0, 1.0)
        assert value == pytest.approx(ap.value([x], action))
        values = [ap.value([x], [a]) for a in (-1, 0, 1)]
        assert value == pytest.approx(max(values))
    # the lesson of the corridor: next to the goal, step towards it
    assert ap.greedy([3])[0] == (1.0,)
    json.dumps(ap.snapshot())
    assert np.isfinite(ap.value([0], [1]))


PLANE = Domain(state=[Dim("x", 0, 4, 1), Dim("y", 0, 3, 1)], action=[Dim("move", -1, 1, 1)])


def make_plane(name: str) -> Approximator:
    if name == "moving":  # small enough to rupture, merge and make room
        return MovingPrototypes(PLANE, MovingConfig(capacity=24), alpha=0.5, gamma=0.9)
    if name == "table":
        return QTable(PLANE, alpha=0.5, gamma=0.9)
    if name == "batch":
        return BatchTreeLearner(PLANE, BatchTreeConfig(batch_size=60, sweeps=3), alpha=0.5,
                                gamma=0.9)
    return LSPIApproximator(PLANE, LSPIConfig(basis="polynomial", degree=2), gamma=0.9)


@pytest.mark.parametrize("name", ["moving", "table", "batch", "lspi"])
def test_learn_block_is_learn_row_by_row(name):
    rng = np.random.default_rng(11)
    n = 250
    s = rng.uniform(-1.0, 5.5, (n, 2))  # off the grid and outside the box: snapped, clipped
    a = rng.integers(-1, 2, (n, 1)).astype(float)
    r = rng.normal(size=n)
    s2 = rng.uniform(-1.0, 5.5, (n, 2))
    t = rng.random(n) < 0.1
    one, two = make_plane(name), make_plane(name)
    updates, tuples = [], []
    for k in range(n):
        updates.append(tuple(one.learn(s[k], a[k], float(r[k]), s2[k], bool(t[k]))))
        tuples.append(one.tuples)
    got_updates: list[tuple[float, bool]] = []
    got_tuples: list[int] = []
    for lo, hi in [(0, 1), (1, 60), (60, 61), (61, 170), (170, 250)]:  # across batch ends
        block = two.learn_block(s[lo:hi], a[lo:hi], r[lo:hi], s2[lo:hi], t[lo:hi])
        got_updates += [(float(d), bool(p)) for d, p in zip(block.delta, block.applied,
                                                           strict=True)]
        got_tuples += [int(x) for x in block.tuples]
    assert got_updates == updates
    assert got_tuples == tuples
    assert two.snapshot() == one.snapshot()
    one.finish()
    two.finish()
    grid = [([x, y], [m]) for x in range(5) for y in range(4) for m in (-1, 0, 1)]
    assert [two.value(*p) for p in grid] == [one.value(*p) for p in grid]


def _learner(name: str) -> Approximator:
    if name == "tiles":
        from mpq_cli.approx.tiles import TileCoding, TilesConfig

        return TileCoding(PLANE, TilesConfig(), alpha=0.5, gamma=0.9)
    return make_plane(name)


BAD_INPUTS = [
    ({"reward": float("nan")}, "reward must be finite, got nan"),
    ({"reward": float("inf")}, "reward must be finite, got inf"),
    ({"state": [1.0, float("nan")]}, "state coordinate 1 must be finite, got nan"),
    ({"action": [float("-inf")]}, "action coordinate 0 must be finite, got -inf"),
    ({"next_state": [float("nan"), 0.0]}, "state coordinate 0 must be finite, got nan"),
]


@pytest.mark.parametrize("name", ["moving", "table", "batch", "lspi", "tiles"])
@pytest.mark.parametrize(("bad", "line"), BAD_INPUTS)
def test_a_number_that_is_not_finite_is_refused_and_changes_nothing(name, bad, line):
    # one NaN reward would otherwise reach every value that bootstraps from it
    ap = _learner(name)
    ap.learn([1.0, 1.0], [0.0], 1.0, [2.0, 1.0], False)
    before = json.dumps(ap.snapshot(), sort_keys=True)
    one = {"state": [1.0, 2.0], "action": [1.0], "reward": 0.5, "next_state": [2.0, 2.0],
           "terminal": False} | bad
    with pytest.raises(ValueError, match=line):
        ap.learn(**one)
    rows = {k: np.array([v, v]) for k, v in one.items()}
    rows["reward"] = np.array([0.5, one["reward"]])  # the bad row second: nothing is learnt
    with pytest.raises(ValueError, match=line):
        ap.learn_block(rows["state"], rows["action"], rows["reward"], rows["next_state"],
                       rows["terminal"])
    assert json.dumps(ap.snapshot(), sort_keys=True) == before


def test_a_tree_refuses_a_value_or_point_that_is_not_finite():
    from mpq_cli.approx.prototype_tree import PrototypeTree

    tree = PrototypeTree(PLANE, MovingConfig(capacity=24))
    with pytest.raises(ValueError, match="^value must be finite, got nan$"):
        tree.write((1, 1, 0), float("nan"))
    with pytest.raises(ValueError, match="^state coordinate 1 must be finite, got inf$"):
        tree.write((1, float("inf"), 0), 1.0)
    assert tree.value((1, 1, 0)) == 0.0 and tree.n_prototypes == 8

