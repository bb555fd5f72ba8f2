"""The Sridharan-Tesauro regression tree and batch Q-learner (thesis 4.1.2.2, A.4)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpq_cli.approx import batch_tree
from mpq_cli.approx.batch_tree import (
    BatchTreeConfig,
    BatchTreeLearner,
    RegressionTree,
    best_split,
)
from mpq_cli.domain import Dim, Domain

# ----------------------------------------------------------------------------- the tree


def test_step_function_one_split_at_the_step():
    X = np.arange(10, dtype=float).reshape(-1, 1)
    y = np.where(X[:, 0] <= 6, -2.0, 3.0)
    rt = RegressionTree.fit(X, y, min_samples=2, variance_fraction=0.1)
    assert rt.n_leaves == 2
    assert rt.n_nodes == 3
    assert rt.depth == 1
    assert rt.feature[0] == 0
    assert 6 < rt.threshold[0] < 7
    np.testing.assert_array_equal(rt.predict(X), y)
    np.testing.assert_array_equal(rt.predict(np.array([[6.4], [6.6], [-5.0], [50.0]])),
                                  [-2.0, 3.0, -2.0, 3.0])


def test_min_samples_makes_small_nodes_leaves():
    # Distinct x and distinct y: with variance_fraction 0 only min_samples stops growth.
    X = np.arange(16, dtype=float).reshape(-1, 1)
    y = np.random.default_rng(3).permutation(16).astype(float)
    full = RegressionTree.fit(X, y, min_samples=2, variance_fraction=0.0)
    assert full.n_leaves == 16
    np.testing.assert_array_equal(full.predict(X), y)
    leaves = [full.n_leaves]
    for ms in (3, 6, 10):  # 6: the Sridharan-Tesauro "stop as soon as 5 or fewer"
        rt = RegressionTree.fit(X, y, min_samples=ms, variance_fraction=0.0)
        leaf = rt.left < 0
        assert np.all(rt.count[~leaf] >= ms)
        assert np.all(rt.count[leaf] < ms)
        leaves.append(rt.n_leaves)
    assert leaves == sorted(leaves, reverse=True)
    assert leaves[-1] < leaves[0]
    assert RegressionTree.fit(X, y, min_samples=17, variance_fraction=0.0).n_leaves == 1
    assert RegressionTree.fit(X, y, min_samples=16, variance_fraction=0.0).n_leaves > 1


def test_variance_rule():
    rng = np.random.default_rng(1)
    X = rng.uniform(0, 1, (200, 2))
    y = np.sin(6 * X[:, 0]) + X[:, 1]
    big = RegressionTree.fit(X, y, min_samples=2, variance_fraction=10.0)
    assert big.n_leaves == 1
    assert big.predict(X[:3]) == pytest.approx([y.mean()] * 3)
    counts = [RegressionTree.fit(X, y, 2, vf).n_leaves for vf in (1.0, 0.1, 0.01, 0.0)]
    assert counts == sorted(counts)
    assert counts[0] < counts[-1]
    assert counts[-1] == 200  # distinct X, distinct y: grows to single cases
    # Every leaf of the 0.1 tree with two or more cases is one the variance rule stopped,
    # and every internal node's variance is above the threshold.
    rt = RegressionTree.fit(X, y, 2, 0.1)
    thr = 0.1 * (y.max() - y.min())
    leaf_of = rt.apply(X)
    for node in range(rt.n_nodes):
        mask = np.isin(leaf_of, _leaves_under(rt, node))
        if rt.left[node] >= 0:
            assert y[mask].var() > thr
        elif mask.sum() >= 2:
            assert y[mask].var() <= thr


def _leaves_under(rt: RegressionTree, node: int) -> list[int]:
    out, stack = [], [node]
    while stack:
        k = stack.pop()
        if rt.left[k] < 0:
            out.append(k)
        else:
            stack += [int(rt.left[k]), int(rt.right[k])]
    return out


def test_quadrants_in_2d():
    g = np.arange(6, dtype=float)
    X = np.array([(a, b) for a in g for b in g])
    quad = {(0, 0): 1.0, (0, 1): 2.0, (1, 0): 3.0, (1, 1): 4.0}
    y = np.array([quad[(int(a >= 3), int(b >= 3))] for a, b in X])
    rt = RegressionTree.fit(X, y, min_samples=2, variance_fraction=0.0)
    assert rt.n_leaves == 4
    assert rt.depth == 2
    np.testing.assert_array_equal(rt.predict(X), y)
    probe = np.array([[0.2, 0.1], [1.0, 4.9], [4.4, 2.0], [5.0, 5.0], [2.4, 2.6], [2.6, 2.4]])
    np.testing.assert_array_equal(rt.predict(probe), [1.0, 2.0, 3.0, 4.0, 2.0, 3.0])
    np.testing.assert_allclose(sorted(rt.threshold[rt.left >= 0]), [2.5, 2.5, 2.5])


def _brute_force_split(X: np.ndarray, y: np.ndarray) -> float | None:
    best = None
    for j in range(X.shape[1]):
        for t in np.unique(X[:, j])[:-1]:
            m = X[:, j] <= t
            sse = ((y[m] - y[m].mean()) ** 2).sum() + ((y[~m] - y[~m].mean()) ** 2).sum()
            best = sse if best is None else min(best, sse)
    return best


@pytest.mark.parametrize("seed", range(12))
def test_vectorised_split_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, d = int(rng.integers(2, 30)), int(rng.integers(1, 4))
    X = rng.integers(0, 5, (n, d)).astype(float)  # many ties
    y = rng.normal(0, 3, n)
    want = _brute_force_split(X, y)
    got = best_split(X, y)
    if want is None:
        assert got is None
        assert RegressionTree.fit(X, y, 2, 0.0).n_leaves == 1
        return
    j, t, sse = got
    m = X[:, j] <= t
    assert 0 < m.sum() < n
    real = ((y[m] - y[m].mean()) ** 2).sum() + ((y[~m] - y[~m].mean()) ** 2).sum()
    assert sse == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert real == pytest.approx(want, rel=1e-9, abs=1e-9)
    # The compiled tree's root split is an optimal one too.
    rt = RegressionTree.fit(X, y, 2, 0.0)
    if rt.n_leaves > 1:
        mr = X[:, rt.feature[0]] <= rt.threshold[0]
        root = ((y[mr] - y[mr].mean()) ** 2).sum() + ((y[~mr] - y[~mr].mean()) ** 2).sum()
        assert root == pytest.approx(want, rel=1e-9, abs=1e-9)


@given(st.integers(0, 2**32 - 1), st.integers(2, 400), st.integers(1, 3),
       st.sampled_from([3, 11, 101]), st.booleans(), st.sampled_from([0.0, 0.1]))
@settings(max_examples=60, deadline=None)
def test_the_histogram_split_grows_the_sorted_scans_tree(seed, n, d, grid, continuous, frac):
    """Split-finding by histograms over each column's distinct values gives the tree the
    sorted scan gives, node for node, bit for bit: on grid data with many repeated points
    and values (exact ties between features and positions, which the sorted scan decides),
    and on continuous columns (where the sorted scan takes over)."""
    rng = np.random.default_rng(seed)
    # a few grid points, each drawn many times with its own y: nodes where two features
    # (or two positions) cut the same cases apart, whose gains differ only by rounding
    points = rng.integers(0, grid, (max(2, n // 8), d)).astype(np.float64)
    X = points[rng.integers(0, len(points), n)]
    if continuous:
        X[:, 0] += rng.normal(0.0, 0.3, n)
    y = rng.normal(0.0, 1e3, n)
    threshold = frac * float(np.ptp(y))
    bins = batch_tree._bins(X)
    fast = batch_tree._fit_kernel(X, *bins, y, 2, threshold, True)
    slow = batch_tree._fit_kernel(X, *bins, y, 2, threshold, False)
    for a, b in zip(fast, slow, strict=True):
        assert np.array_equal(a, b)


@given(st.integers(0, 2**32 - 1), st.integers(1, 300), st.integers(1, 2), st.integers(1, 2),
       st.sampled_from([3, 11]), st.sampled_from([0.0, 0.1]))
@settings(max_examples=60, deadline=None)
def test_the_max_over_actions_is_the_max_of_the_predictions(seed, n, ns, na, grid, frac):
    """One descent a state gives the largest of the predictions at every action, bit for
    bit: trees split on state and action columns alike, states seen and unseen."""
    rng = np.random.default_rng(seed)
    X = rng.integers(0, grid, (n, ns + na)).astype(np.float64)
    tree = RegressionTree.fit(X, rng.normal(0.0, 10.0, n), 2, frac)
    axes = [np.arange(grid, dtype=np.float64)] * na
    actions = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    states = rng.integers(-1, grid + 1, (20, ns)).astype(np.float64)
    points = np.concatenate([np.repeat(states, len(actions), axis=0),
                             np.tile(actions, (len(states), 1))], axis=1)
    want = tree.predict(points).reshape(len(states), len(actions)).max(axis=1)
    assert np.array_equal(tree.max_over(states, actions), want)


def test_max_over_rejects_points_of_another_size():
    tree = RegressionTree.fit(np.zeros((3, 2)), np.arange(3.0))
    with pytest.raises(ValueError, match="ns \\+ na = 2"):
        tree.max_over(np.zeros((2, 2)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="k >= 1"):
        tree.max_over(np.zeros((2, 1)), np.zeros((0, 1)))


def test_a_tree_grown_on_bins_made_once_is_the_tree_grown_without():
    # the batch learner bins its cases once a batch and grows every sweep's tree on them
    rng = np.random.default_rng(3)
    X = rng.integers(0, 11, (300, 2)).astype(np.float64)
    bins = RegressionTree.bins(X)
    for _ in range(3):
        y = rng.normal(size=300)
        a, b = RegressionTree.fit(X, y, 2, 0.1), RegressionTree.fit(X, y, 2, 0.1, bins=bins)
        for name in ("left", "right", "feature", "threshold", "value", "count", "node_depth"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    with pytest.raises(ValueError, match="bins are of"):
        RegressionTree.fit(X[:10], y[:10], bins=bins)


def test_constant_columns_give_a_leaf():
    X = np.ones((5, 2))
    rt = RegressionTree.fit(X, np.arange(5.0), 2, 0.0)
    assert rt.n_leaves == 1
    assert rt.predict(X[:1])[0] == pytest.approx(2.0)
    assert best_split(X, np.arange(5.0)) is None


def test_tree_rejects_bad_arguments():
    X, y = np.zeros((3, 1)), np.zeros(3)
    with pytest.raises(ValueError, match="min_samples"):
        RegressionTree.fit(X, y, min_samples=0)
    with pytest.raises(ValueError, match="variance_fraction"):
        RegressionTree.fit(X, y, variance_fraction=-1.0)
    with pytest.raises(ValueError, match="X must be"):
        RegressionTree.fit(np.zeros((2, 1)), y)


# ----------------------------------------------------------------------------- the learner
# A corridor x = 0..4 with actions left/stay/right (a = 0, 1, 2); reaching x = 4 pays 1 and
# ends the episode. Optimal: right everywhere (x = 0..3), Q(x, right) = gamma**(3 - x).
CORRIDOR = Domain(state=[Dim("x", 0, 4, 1)], action=[Dim("a", 0, 2, 1)])
GAMMA = 0.9


def corridor_batch(repeats: int = 2):
    rows = []
    for _ in range(repeats):
        for x in range(4):
            for a in range(3):
                x2 = min(max(x + a - 1, 0), 4)
                rows.append(([float(x)], [float(a)], 1.0 if x2 == 4 else 0.0, [float(x2)],
                             x2 == 4))
    return rows


def optimal_matches(learner: BatchTreeLearner) -> int:
    return sum(learner.greedy([float(x)])[0] == (2.0,) for x in range(4))


def feed(learner: BatchTreeLearner, rows) -> None:
    for s, a, r, s2, t in rows:
        assert learner.learn(s, a, r, s2, t) == (0.0, False)


@pytest.mark.parametrize("leaf", ["constant", "interpolated"])
def test_more_sweeps_move_the_greedy_policy_to_the_optimal_one(leaf):
    rows = corridor_batch()
    matches = []
    for sweeps in range(1, 7):
        cfg = BatchTreeConfig(batch_size=len(rows), sweeps=sweeps, min_samples=2,
                              variance_fraction=0.0, leaf=leaf, hybrid_capacity=64,
                              hybrid_merging_threshold=0.0)
        learner = BatchTreeLearner(CORRIDOR, cfg, alpha=1.0, gamma=GAMMA)
        feed(learner, rows)
        assert learner.batches == 1
        matches.append(optimal_matches(learner))
    assert matches == sorted(matches)
    assert matches[0] < 4
    assert matches[-1] == 4
    # With alpha = 1 every sweep is a value-iteration step on this deterministic batch.
    for x in range(4):
        assert learner.value([float(x)], [2.0]) == pytest.approx(GAMMA ** (3 - x))


def test_later_batches_start_from_the_previous_tree():
    rows = corridor_batch(repeats=1)
    cfg = BatchTreeConfig(batch_size=len(rows), sweeps=1, extra_iterations=5,
                          variance_fraction=0.0)
    learner = BatchTreeLearner(CORRIDOR, cfg, alpha=1.0, gamma=GAMMA)
    assert learner.total_experiences == 6 * len(rows)
    matches = []
    for _ in range(6):
        feed(learner, rows)
        matches.append(optimal_matches(learner))
    assert learner.batches == 6
    assert matches == sorted(matches)
    assert matches[0] < 4 and matches[-1] == 4


def test_greedy_ties_take_the_lowest_action_and_value_starts_at_zero():
    learner = BatchTreeLearner(CORRIDOR, BatchTreeConfig(batch_size=5), alpha=0.5, gamma=0.7)
    assert learner.greedy([2.0]) == ((0.0,), 0.0)
    assert learner.value([1.0], [2.0]) == 0.0


def test_tuples_count_and_snapshot():
    rows = corridor_batch()  # 24 experiences
    cfg = BatchTreeConfig(batch_size=100, sweeps=3, variance_fraction=0.0)
    learner = BatchTreeLearner(CORRIDOR, cfg, alpha=1.0, gamma=GAMMA)
    assert learner.tuples == 1  # the zero tree's one leaf
    feed(learner, rows[:10])
    assert learner.tuples == 10 + 1
    feed(learner, rows[10:])
    assert learner.batches == 0
    learner.finish()  # a partial batch is processed
    assert learner.batches == 1
    t1 = learner.t1
    assert isinstance(t1, RegressionTree)
    assert learner.tuples == t1.n_leaves
    # Peak: all 24 experiences plus the leaves of both trees during a sweep.
    assert learner.tuples_peak >= 24 + 1 + t1.n_leaves
    assert learner.tuples_peak <= 24 + 2 * 12
    learner.finish()  # nothing stored: nothing happens
    assert learner.batches == 1
    snap = json.loads(json.dumps(learner.snapshot()))
    assert snap["approx"] == "batch"
    assert snap["counts"]["leaves"] == t1.n_leaves == len(snap["leaves"])
    assert snap["tuples_max"] == learner.tuples_peak
    assert snap["config"]["batch_size"] == 100
    hybrid = BatchTreeLearner(CORRIDOR, BatchTreeConfig(batch_size=24, leaf="interpolated",
                                                        hybrid_capacity=64), 1.0, GAMMA)
    feed(hybrid, rows)
    assert hybrid.tuples == hybrid.t1.n_prototypes
    json.dumps(hybrid.snapshot())


@pytest.mark.parametrize("field, bad", [
    ("batch_size", 0), ("sweeps", 0), ("min_samples", 0), ("variance_fraction", -0.1),
    ("leaf", "cubic"), ("extra_iterations", -1), ("batch_size", 2.5),
])
def test_bad_config_names_the_field(field, bad):
    with pytest.raises(ValueError, match=field):
        BatchTreeConfig(**{field: bad})


def test_bad_learner_arguments():
    with pytest.raises(ValueError, match="alpha"):
        BatchTreeLearner(CORRIDOR, BatchTreeConfig(), alpha=0.0)
    with pytest.raises(ValueError, match="gamma"):
        BatchTreeLearner(CORRIDOR, BatchTreeConfig(), gamma=1.5)
    with pytest.raises(ValueError, match="hybrid_capacity"):
        BatchTreeLearner(CORRIDOR, BatchTreeConfig(leaf="interpolated", hybrid_capacity=2))
    learner = BatchTreeLearner(CORRIDOR, BatchTreeConfig())
    with pytest.raises(ValueError, match="state"):
        learner.greedy([1.0, 2.0])
