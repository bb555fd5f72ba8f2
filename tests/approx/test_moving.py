"""MovingPrototypes: the Q-learning update of thesis 3.7 step 1 on top of the tree."""

from __future__ import annotations

import numpy as np
import pytest

from mpq_cli.approx.base import Approximator, Update
from mpq_cli.approx.moving import MovingConfig, MovingPrototypes
from mpq_cli.domain import Dim, Domain


def brute_max(mp: MovingPrototypes, state) -> float:
    return max(mp.value(state, a) for a in mp.domain.action_grid())


def test_is_an_approximator():
    mp = MovingPrototypes(Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)]))
    assert isinstance(mp, Approximator)
    assert mp.tuples == 4 + 1  # four corner prototypes + the experience in hand


@pytest.mark.parametrize("evidence", [1, 2])
def test_one_step_follows_the_q_learning_rule(evidence):
    dom = Domain([Dim("s", 0, 10, 1)], [Dim("a", -1, 1, 1)])
    cfg = MovingConfig(capacity=1000, merge_budget=0, rupture_evidence=evidence)
    mp = MovingPrototypes(dom, cfg, alpha=0.3, gamma=0.9)
    rng = np.random.default_rng(1)
    for _ in range(200):
        s, s2 = rng.integers(0, 11, 2)
        a = rng.integers(-1, 2)
        r = float(rng.normal())
        terminal = bool(rng.random() < 0.2)
        q_before = mp.value([s], [a])
        future = 0.0 if terminal else 0.9 * brute_max(mp, [s2])
        waits = mp.tree.stats["evidence_waits"]
        up = mp.learn([s], [a], r, [s2], terminal)
        want = 0.3 * (r + future - q_before)
        assert isinstance(up, Update)
        assert up.delta == pytest.approx(want, abs=1e-9)
        assert up.applied
        q = mp.value([s], [a])
        if mp.tree.stats["evidence_waits"] == waits:  # ruptured or adjusted: exact
            assert q == pytest.approx(q_before + want, abs=1e-9)
        else:  # a leaf's first large error: part of the way, never past the target
            assert evidence > 1
            assert 0.0 < (q - q_before) / want <= 1.0 + 1e-9
        mp.tree.check()
        assert mp.tuples == mp.tree.n_prototypes + 1
    assert evidence == 1 or mp.tree.stats["evidence_waits"] > 0


def test_equals_a_q_table_when_every_point_is_a_corner():
    # a 2 x 2 grid: all four points are corners of the root, so no generalisation happens
    dom = Domain([Dim("s", 0, 1, 1)], [Dim("a", 0, 1, 1)])
    mp = MovingPrototypes(dom, MovingConfig(capacity=4), alpha=0.5, gamma=0.5)
    q = np.zeros((2, 2))
    rng = np.random.default_rng(7)
    for _ in range(300):
        s, a, s2 = (int(v) for v in rng.integers(0, 2, 3))
        r = float(rng.integers(-3, 4))
        terminal = bool(rng.random() < 0.3)
        target = r + (0.0 if terminal else 0.5 * q[s2].max())
        q[s, a] += 0.5 * (target - q[s, a])
        mp.learn([s], [a], r, [s2], terminal)
    grid = mp.tree.grid_values()
    np.testing.assert_allclose(grid, q, atol=1e-9)
    for s in (0, 1):
        action, value = mp.greedy([s])
        assert value == pytest.approx(q[s].max())
        assert action == (float(np.argmax(q[s])),)


def test_by_default_a_small_update_moves_the_corners_and_a_large_one_ruptures():
    dom = Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)])
    mp = MovingPrototypes(dom, MovingConfig(), alpha=1.0, gamma=0.0)
    assert mp.learn([2], [1], 10.0, [3], False).applied  # the range is now [0, 10]
    ruptures = mp.tree.stats["ruptures"]
    assert ruptures >= 1
    q = mp.value([1], [1])
    up = mp.learn([1], [1], q + 0.4, [3], False)  # 0.4 <= b_th = 0.05 * 10
    assert up.applied and mp.tree.stats["ruptures"] == ruptures
    assert mp.tree.stats["small_adjusts"] == 1
    assert mp.value([1], [1]) == pytest.approx(q + 0.4)  # the spread rule: exact


def test_below_breaking_threshold_nothing_changes():
    dom = Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)])
    cfg = MovingConfig(breaking_threshold=1.0, schedule="constant",
                       threshold_scale="absolute", small_updates="skip")
    mp = MovingPrototypes(dom, cfg, alpha=0.5, gamma=0.0)
    up = mp.learn([2], [1], 1.9, [3], False)  # delta = 0.95 <= 1
    assert not up.applied
    assert mp.value([2], [1]) == 0.0
    up = mp.learn([2], [1], 2.2, [3], False)  # delta = 1.1 > 1
    assert up.applied
    assert mp.value([2], [1]) == pytest.approx(1.1)


def test_learn_batch_equals_sequential_learning():
    dom = Domain([Dim("s", 0, 20, 1)], [Dim("a", 0, 5, 1)])
    cfg = MovingConfig(capacity=60, merging_threshold=0.05, schedule="rising", merge_budget=4)
    rng = np.random.default_rng(3)
    n = 500
    s = rng.integers(0, 21, (n, 1)).astype(float)
    a = rng.integers(0, 6, (n, 1)).astype(float)
    s2 = rng.integers(0, 21, (n, 1)).astype(float)
    r = rng.normal(size=n)
    t = rng.random(n) < 0.1
    one = MovingPrototypes(dom, cfg, alpha=0.4, gamma=0.8)
    deltas = [one.learn(s[k], a[k], r[k], s2[k], bool(t[k])).delta for k in range(n)]
    two = MovingPrototypes(dom, cfg, alpha=0.4, gamma=0.8)
    out = two.learn_batch(s, a, r, s2, t)
    np.testing.assert_array_equal(out[:, 0], deltas)
    np.testing.assert_array_equal(one.tree.grid_values(), two.tree.grid_values())
    assert one.tree.stats == two.tree.stats
    two.tree.check()


def test_out_of_range_states_are_clipped_and_counted():
    dom = Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)])
    mp = MovingPrototypes(dom)
    mp.learn([9.0], [1], 1.0, [-3.0], False)
    assert mp.tree.stats["clipped_points"] == 2
    assert mp.value([4], [1]) != 0.0  # the update landed on the clipped point


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5])
def test_alpha_outside_unit_interval_is_rejected(alpha):
    dom = Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)])
    with pytest.raises(ValueError, match="alpha"):
        MovingPrototypes(dom, alpha=alpha)


def test_gamma_outside_unit_interval_is_rejected():
    dom = Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)])
    with pytest.raises(ValueError, match="gamma"):
        MovingPrototypes(dom, gamma=1.2)


def test_wrong_number_of_coordinates_is_rejected():
    mp = MovingPrototypes(Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)]))
    with pytest.raises(ValueError, match="state"):
        mp.learn([1, 2], [0], 0.0, [1], False)


def test_snapshot_names_the_approximator_and_counts_tuples():
    import json

    mp = MovingPrototypes(Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)]))
    mp.learn([2], [1], 3.0, [3], False)
    snap = json.loads(json.dumps(mp.snapshot()))
    assert snap["approx"] == "moving"
    assert snap["tuples"] == mp.tree.n_prototypes + 1
    assert snap["config"]["capacity"] == 400


def test_with_rupture_evidence_a_leafs_first_large_error_moves_it_part_of_the_way():
    dom = Domain([Dim("s", 0, 4, 1)], [Dim("a", 0, 2, 1)])
    mp = MovingPrototypes(dom, MovingConfig(rupture_evidence=2), alpha=1.0, gamma=0.0)
    assert mp.learn([2], [1], 10.0, [3], False).applied  # the range is now [0, 10]
    assert mp.tree.stats["ruptures"] == 0 and mp.tree.stats["evidence_waits"] == 1
    assert 0.0 < mp.value([2], [1]) < 10.0  # the root's first large error: convex
    assert mp.learn([2], [1], 10.0, [3], False).applied  # its second: rupture, exact
    assert mp.tree.stats["ruptures"] == 1
    assert mp.value([2], [1]) == pytest.approx(10.0)


def test_rupture_evidence_below_one_is_rejected():
    with pytest.raises(ValueError, match="^rupture_evidence: must be an integer >= 1"):
        MovingConfig(rupture_evidence=0)
