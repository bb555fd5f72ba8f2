"""The Moving Prototypes tree's per-leaf statistics (docs/decisions.md D69): a cut placed by
them goes where the errors change, not at the leaf's middle; the pool stays within its
slots; and what they hold is counted in ``statistics_max``."""

from __future__ import annotations

import numpy as np
import pytest

from mpq_cli.approx.prototype_tree import PrototypeTree
from mpq_cli.approx.tree_config import MovingConfig
from mpq_cli.domain import Dim, Domain

# 17 x 17 points: with 16 bins every grid position of the root is a candidate cut
DOMAIN = Domain([Dim("s", 0, 16, 1)], [Dim("a", 0, 16, 1)])
STEP = 11  # Q jumps from 0 to 100 where s reaches this


def _step_tree(rupture: str, trigger: str = "statistics", seed: int = 0,
               **overrides: object) -> tuple[PrototypeTree, list[int]]:
    """A tree fed targets of a step along s (uniform draws) until its first rupture, and
    the s of each sample it was fed."""
    cfg = MovingConfig(capacity=100, rupture=rupture, trigger=trigger, stat_bins=16,
                       grace_period=10, threshold_scale="absolute", breaking_threshold=1.0,
                       merging_threshold=0.0, merge_budget=0, fallback="average", **overrides)
    tree = PrototypeTree(DOMAIN, cfg)
    rng = np.random.default_rng(seed)
    fed = []
    for _ in range(500):
        s, a = (int(v) for v in rng.integers(0, 17, size=2))
        tree.write((s, a), 100.0 if s >= STEP else 0.0)
        fed.append(s)
        if tree.stats["ruptures"]:
            break
    tree.check()
    return tree, fed


def _first_cut(tree: PrototypeTree) -> set[float]:
    """The s-coordinates where the first rupture's leaves meet (inner faces)."""
    faces = {lo[0] for lo, _ in tree.leaves()} | {hi[0] for _, hi in tree.leaves()}
    return faces - {0.0, 16.0}


@pytest.mark.parametrize("seed", range(5))
def test_a_placed_cut_lands_on_the_step(seed: int):
    tree, fed = _step_tree("placed", seed=seed)
    assert tree.stats["placed_cuts"] == 1
    (cut,) = _first_cut(tree)
    # between the highest s sampled below the step and the step (with no sample between
    # them, every such cut removes the same error; the lowest wins)
    assert max(s for s in fed if s < STEP) < cut <= STEP
    assert cut == max(s for s in fed if s < STEP) + 1
    # the statistics' cut is one face across s: the a dimension is not cut
    assert all(lo[1] == 0.0 and hi[1] == 16.0 for lo, hi in tree.leaves())


def test_bisect_on_the_same_evidence_cuts_at_the_middle():
    # the same samples and trigger: only where the cut goes differs
    tree, _ = _step_tree("bisect")
    assert tree.stats["placed_cuts"] == 0
    assert _first_cut(tree) == {8.0}


def test_the_errors_trigger_with_too_few_samples_falls_back_to_the_middle():
    # the first large error ruptures at once: one sample is below the grace period
    tree, _ = _step_tree("placed", trigger="errors")
    assert tree.stats["placed_cuts"] == 0 and tree.stats["ruptures"] == 1


def test_a_flat_target_never_triggers_a_statistics_cut():
    # the errors have no structure: no cut removes placed_fraction of their squared error
    cfg = MovingConfig(capacity=100, rupture="placed", trigger="statistics", stat_bins=16,
                       threshold_scale="absolute", breaking_threshold=1.0, merge_budget=0,
                       fallback="average")
    tree = PrototypeTree(DOMAIN, cfg)
    rng = np.random.default_rng(1)
    for _ in range(300):
        s, a = (int(v) for v in rng.integers(0, 17, size=2))
        tree.write((s, a), 50.0 + float(rng.normal(0.0, 0.01)))
    assert tree.stats["ruptures"] == 0
    assert tree.value((3, 3)) == pytest.approx(50.0, abs=0.1)


def test_the_pool_is_bounded_and_counted():
    slots, bins = 2, 4
    cfg = MovingConfig(capacity=200, rupture="placed", stat_leaves=slots, stat_bins=bins,
                       threshold_scale="absolute", breaking_threshold=0.5, fallback="average")
    tree = PrototypeTree(DOMAIN, cfg)
    rng = np.random.default_rng(2)
    for _ in range(400):
        s, a = (int(v) for v in rng.integers(0, 17, size=2))
        tree.write((s, a), float(rng.normal(0.0, 10.0)))
        tree.check()
    st = tree.stats
    assert st["statistics_evictions"] > 0  # more leaves wanted a slot than the pool holds
    per_slot = 2 * DOMAIN.d * bins + 4  # count and error sum per bin, then 4 totals
    # the slots, plus the visit weight the averaging rule keeps per prototype
    assert slots * per_slot < st["statistics_max"] <= slots * per_slot + st["max_prototypes"]


def test_a_tree_without_statistics_holds_none():
    tree = PrototypeTree(DOMAIN, MovingConfig(capacity=100))
    for k in range(50):
        tree.write((k % 17, (3 * k) % 17), float(k))
    assert tree.stats["statistics_max"] == 0
    assert tree._arrays.sl.shape[0] == 0
