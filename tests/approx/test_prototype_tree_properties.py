"""Property-based tests of the Moving Prototypes tree (thesis ch. 3; README "The approximator").

Random small domains (2-D and 3-D, grids of 3..9 points, resolutions 0.25..2, lows not 0),
random parameters and random sequences of ``write`` / ``adjust``. After every operation the
invariants of section 3 must hold; the expected results are computed by brute force from the
public API, never recorded from a run.

``HYPOTHESIS_PROFILE=thorough`` (see ``tests/conftest.py``) runs many more examples.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import event, given, note
from hypothesis import strategies as st

from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
from mpq_cli.approx.tree_config import KERNEL
from mpq_cli.domain import Dim, Domain

TOL = 1e-9

LOWS = [0.0, -1.0, 2.5, -3.75, 10.0]
RESOLUTIONS = [1.0, 0.5, 0.25, 2.0]
LAYOUTS_2D = [(1, 1)]
LAYOUTS_3D = [(2, 1), (1, 2)]
LAYOUTS = LAYOUTS_2D + LAYOUTS_3D

NUMBERS = st.one_of(
    st.sampled_from([0.0, 1.0, -1.0, 0.5, 2.0, -3.0, 10.0]),
    st.floats(-100, 100, allow_nan=False, allow_infinity=False, allow_subnormal=False),
)


# ---------------------------------------------------------------------------- strategies
@st.composite
def dims(draw, name: str, max_n: int) -> Dim:
    n = draw(st.integers(3, max_n))
    res = draw(st.sampled_from(RESOLUTIONS))
    low = draw(st.sampled_from(LOWS))
    return Dim(name, low, low + (n - 1) * res, res)


@st.composite
def domains(draw, layouts=tuple(LAYOUTS)) -> Domain:
    ns, na = draw(st.sampled_from(layouts))
    max_n = 9 if ns + na == 2 else 6
    return Domain(state=[draw(dims(f"s{i}", max_n)) for i in range(ns)],
                  action=[draw(dims(f"a{i}", max_n)) for i in range(na)])


@dataclass(frozen=True)
class Op:
    kind: str  # "write" or "adjust"
    index: tuple[int, ...]  # grid index; may lie outside the grid (then the point is clipped)
    jitter: tuple[float, ...]  # offset in steps, |j| < 0.5: snaps back to index
    number: float  # the value written or the delta adjusted

    def point(self, dom: Domain) -> tuple[float, ...]:
        return tuple(d.low + (k + j) * d.resolution
                     for d, k, j in zip(dom.dims, self.index, self.jitter, strict=True))

    def snapped(self, dom: Domain) -> tuple[float, ...]:
        return tuple(d.coord(min(max(k, 0), d.n - 1))
                     for d, k in zip(dom.dims, self.index, strict=True))

    def grid_index(self, dom: Domain) -> tuple[int, ...]:
        return tuple(min(max(k, 0), d.n - 1) for d, k in zip(dom.dims, self.index, strict=True))


@st.composite
def operations(draw, dom: Domain, max_ops: int = 20, kinds=("write", "adjust"),
               allow_outside: bool = True) -> list[Op]:
    out = []
    for _ in range(draw(st.integers(1, max_ops))):
        kind = draw(st.sampled_from(kinds))
        outside = allow_outside and draw(st.integers(0, 9)) == 0
        index = tuple(draw(st.integers(-2 if outside else 0, d.n + (1 if outside else -1)))
                      for d in dom.dims)
        if draw(st.booleans()):
            jitter = tuple(draw(st.floats(-0.45, 0.45)) for _ in dom.dims)
        else:
            jitter = (0.0,) * dom.d
        out.append(Op(kind, index, jitter, draw(NUMBERS)))
    return out


@dataclass
class Scenario:
    domain: Domain
    params: dict = field(default_factory=dict)
    ops: list[Op] = field(default_factory=list)

    def tree(self) -> PrototypeTree:
        return PrototypeTree(self.domain, THESIS_RULES, **self.params)

    def __repr__(self) -> str:  # a reproduction, as hypothesis prints it on failure
        lines = [f"tree = PrototypeTree({self.domain!r}, THESIS_RULES, **{self.params!r})"]
        for op in self.ops:
            lines.append(f"tree.{op.kind}({op.point(self.domain)!r}, {op.number!r})"
                         f"  # grid {op.grid_index(self.domain)}")
        return "\n".join(lines)


@st.composite
def scenarios(draw, layouts=tuple(LAYOUTS), capacity=None, merge_budget=None,
              merging=(0.0, 1e-3, 0.05, 0.5, 2.0), breaking=(0.0, 0.0, 1e-3, 0.1, 0.5),
              max_ops=20, kinds=("write", "adjust"), variants=None) -> Scenario:
    dom = draw(domains(layouts))
    n_points = math.prod(dom.shape)
    if capacity == "large":  # every grid point can hold a prototype: no fallback ever
        cap = draw(st.integers(n_points, n_points + 8))
    elif capacity == "tiny":
        cap = draw(st.integers(2**dom.d, 2**dom.d + 2))
    else:
        cap = draw(st.integers(2**dom.d, n_points + 8))
    params = {
        "capacity": cap,
        "breaking_threshold": draw(st.sampled_from(breaking)),
        "merging_threshold": draw(st.sampled_from(merging)),
        "schedule": draw(st.sampled_from(["constant", "rising"])),
        "merge_budget": draw(st.integers(0, 8)) if merge_budget is None else merge_budget,
        "schedule_gain": draw(st.sampled_from([1.0, 0.5, 3.0])),
    }
    if params["merge_budget"] == "some":
        params["merge_budget"] = draw(st.integers(1, 8))
    for name, options in (variants or {}).items():  # the full-tree mechanisms under test
        params[name] = draw(st.sampled_from(options))
    return Scenario(dom, params, draw(operations(dom, max_ops=max_ops, kinds=kinds)))


# ------------------------------------------------------------------------------- helpers
def leaf_index_boxes(tree: PrototypeTree) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    dims_ = tree.domain.dims

    def idx(coords):
        return tuple(int(round((c - d.low) / d.resolution)) for c, d in zip(coords, dims_,
                                                                             strict=True))
    return [(idx(lo), idx(hi)) for lo, hi in tree.leaves()]


def owner(tree: PrototypeTree, x: tuple[int, ...]):
    """The leaf box (grid indices) holding grid point x: half-open, closed at the top."""
    top = [d.n - 1 for d in tree.domain.dims]
    found = [(lo, hi) for lo, hi in leaf_index_boxes(tree)
             if all(lo[i] <= x[i] < hi[i] or x[i] == hi[i] == top[i] for i in range(len(x)))]
    assert len(found) == 1, f"{len(found)} leaves own {x}"
    return found[0]


def cross_points(lo, hi, x):
    choices = [(lo[i], x[i], hi[i]) if lo[i] < x[i] < hi[i] else (lo[i], hi[i])
               for i in range(len(x))]
    return set(itertools.product(*choices))


def interpolate(lo, hi, corner_value, x) -> float:
    """Multilinear interpolation in box [lo, hi] (grid indices) of corner_value(corner) at x."""
    total = 0.0
    for corner in itertools.product((0, 1), repeat=len(x)):
        w = 1.0
        for i, bit in enumerate(corner):
            t = (x[i] - lo[i]) / (hi[i] - lo[i])
            w *= t if bit else 1.0 - t
        total += w * corner_value(tuple(hi[i] if b else lo[i] for i, b in enumerate(corner)))
    return total


def proto_index_map(tree: PrototypeTree) -> dict[tuple[int, ...], float]:
    dims_ = tree.domain.dims
    return {tuple(int(round((c - d.low) / d.resolution)) for c, d in zip(p, dims_, strict=True)):
            v for p, v in tree.prototypes()}


def owned_action_extremes(tree: PrototypeTree, sidx: tuple[int, ...]) -> set[int]:
    """Flat indices of the extreme action grid points owned by each leaf holding state sidx."""
    dom = tree.domain
    ns = dom.n_state
    top = [d.n - 1 for d in dom.dims]
    out = set()
    for lo, hi in leaf_index_boxes(tree):
        if not all(lo[i] <= sidx[i] < hi[i] or sidx[i] == hi[i] == top[i] for i in range(ns)):
            continue
        ranges = []
        for i in range(ns, dom.d):
            owned_hi = hi[i] if hi[i] == top[i] else hi[i] - 1
            ranges.append(sorted({lo[i], owned_hi}))
        for a in itertools.product(*ranges):
            out.add(dom.action_index(a))
    return out


def assert_max_over_actions(tree: PrototypeTree, grid: np.ndarray) -> None:
    """max_over_actions at every state equals the brute-force maximum over the action grid."""
    dom = tree.domain
    ns = dom.n_state
    rows = grid.reshape(-1, dom.n_actions)  # states in C order, then flat action index
    for r, sidx in enumerate(itertools.product(*(range(d.n) for d in dom.state))):
        state = tuple(d.coord(k) for d, k in zip(dom.state, sidx, strict=True))
        action, best = tree.max_over_actions(state)
        row = rows[r]
        assert abs(best - row.max()) <= TOL, (state, best, row.max())
        aidx = [int(round((c - d.low) / d.resolution)) for c, d in zip(action, dom.action,
                                                                        strict=True)]
        flat = dom.action_index(aidx)
        assert dom.action_point(flat) == action
        # the returned action's value is the returned maximum (same arithmetic)
        assert row[flat] == best, (state, action, row[flat], best)
        assert tree.value(state + action) == best
        if row.max() == best:  # exact ties go to the lowest flat action index
            lowest = int(np.flatnonzero(row == best)[0])
            if flat != lowest:
                # With two or more action dimensions, a tie with an action inside a leaf's
                # action range (where Q is multilinear, so it can equal the leaf's extreme only
                # by rounding) is excused: that is the known discrepancy pinned by
                # test_max_tie_broken_by_rounding_two_action_dims (examples). Ties among the
                # extremes, and every tie with one action dimension, must match brute force.
                assert len(dom.action) >= 2, (state, action, row)
                extremes = owned_action_extremes(tree, sidx)
                tied = [int(k) for k in np.flatnonzero(row == best) if int(k) in extremes]
                assert tied and flat == tied[0], (state, action, row, sorted(extremes))
        assert len(action) == len(dom.action) and ns == len(state)


def assert_invariants(tree: PrototypeTree) -> np.ndarray:
    tree.check()
    assert tree.n_prototypes <= tree.capacity
    assert tree.stats["max_prototypes"] <= tree.capacity
    assert len(tree.prototypes()) == tree.n_prototypes
    assert len(tree.leaves()) == tree.n_leaves
    grid = tree.grid_values()
    assert np.all(np.isfinite(grid))
    assert all(math.isfinite(v) for _, v in tree.prototypes())
    assert_max_over_actions(tree, grid)
    return grid


def record_events(tree: PrototypeTree) -> None:
    """Label the example for ``--hypothesis-show-statistics`` (what the run exercised)."""
    st_ = tree.stats
    for name in ("ruptures", "sibling_merges", "nonsibling_merges", "rebuild_failures",
                 "fallback_spreads", "clipped_points"):
        event(f"{name} > 0: {st_[name] > 0}")


def apply(tree: PrototypeTree, dom: Domain, op: Op):
    """Apply op; returns (changed, applied, target value, delta, thresholds before)."""
    b_th, m_th = tree.thresholds
    q = tree.value(op.snapped(dom))
    if op.kind == "write":
        changed = tree.write(op.point(dom), op.number)
        delta, target = op.number - q, op.number
    else:
        changed = tree.adjust(op.point(dom), op.number)
        delta, target = op.number, q + op.number
    return changed, abs(delta) > b_th, target, delta, (b_th, m_th)


# ------------------------------------------------------------------------------ properties
@given(scenarios())
def test_random_operations_keep_every_invariant(sc: Scenario):
    tree = sc.tree()
    dom = sc.domain
    grid = assert_invariants(tree)
    for op in sc.ops:
        note(f"op {op}")
        clips = tree.stats["clipped_points"]
        changed, applied, target, delta, _ = apply(tree, dom, op)
        new_grid = assert_invariants(tree)
        if not applied:  # |delta| <= b_th: rule 2, nothing changes
            assert changed is False
            np.testing.assert_array_equal(new_grid, grid)
        else:
            assert changed is True
        # snapping: the jittered point reads the value of its grid point
        assert tree.value(op.point(dom)) == tree.value(op.snapped(dom))
        outside = op.grid_index(dom) != op.index
        assert (tree.stats["clipped_points"] > clips) == outside
        # the max over actions snaps (and clips, and counts) the state the same way
        ns = dom.n_state
        clips = tree.stats["clipped_points"]
        jittered, snapped = op.point(dom)[:ns], op.snapped(dom)[:ns]
        assert tree.max_over_actions(np.array(jittered)) == tree.max_over_actions(snapped)
        state_outside = op.grid_index(dom)[:ns] != op.index[:ns]
        assert (tree.stats["clipped_points"] == clips + 1) == state_outside
        grid = new_grid
    record_events(tree)


# every value of every option setting the tree declares (a new one is drawn without being
# listed here), and the statistics pool small enough to be shared, evicted and placed from
VARIANTS = {name: list(values) for name, values in KERNEL.options.items()} | {
    "rupture_evidence": [1, 2], "stat_leaves": [0, 1, 3], "stat_bins": [2, 3, 8],
    "grace_period": [1, 2, 5], "placed_fraction": [0.0, 0.3], "policy_margin": [0.0, 0.5],
    "split_confidence": [0.05, 0.5], "tie_threshold": [0.0, 0.05]}


@given(scenarios(variants=VARIANTS, max_ops=1), st.data())
def test_writing_the_whole_grid_is_writing_each_point_in_order(sc: Scenario, data):
    """``write_grid`` (the report's oracle writes Q* so) leaves every array exactly as the
    same values written point by point in C order do, whatever the tree's settings."""
    values = np.array(data.draw(st.lists(NUMBERS, min_size=math.prod(sc.domain.shape),
                                         max_size=math.prod(sc.domain.shape)))
                      ).reshape(sc.domain.shape)
    whole, each = sc.tree(), sc.tree()
    changed = whole.write_grid(values)
    expected = sum(each.write(tuple(d.coord(k) for d, k in zip(sc.domain.dims, idx,
                                                                strict=True)), values[idx])
                   for idx in np.ndindex(*values.shape))
    assert changed == expected
    for name, a, b in zip(whole._arrays._fields, whole._arrays, each._arrays, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    with pytest.raises(ValueError, match="shaped like the grid"):
        whole.write_grid(values.ravel())


@given(scenarios(variants=VARIANTS, max_ops=25))
def test_every_full_tree_mechanism_keeps_every_invariant(sc: Scenario):
    tree = sc.tree()
    dom = sc.domain
    assert_invariants(tree)
    for op in sc.ops:
        note(f"op {op}")
        apply(tree, dom, op)
        assert_invariants(tree)
    record_events(tree)
    event(f"room_merges > 0: {tree.stats['room_merges'] > 0}")


@given(scenarios(variants=VARIANTS | {"fallback": ["convex", "average"]}, max_ops=25,
                 capacity="tiny"),
       st.sampled_from([0.0, -2.0, 7.5]))
def test_q_never_leaves_the_hull_of_the_initial_value_and_the_targets(sc: Scenario,
                                                                       initial: float):
    # ruptures write the target and interpolate, merges interpolate kept prototypes, corner
    # updates write the target, and the convex and averaging fallbacks mix corners with the
    # target (each corner's step w / c is at most 1 for the average): every
    # value stays between the lowest and the highest value ever asked for
    sc.params["initial_value"] = initial
    tree = sc.tree()
    dom = sc.domain
    lo = hi = initial
    for op in sc.ops:
        _, _, target, _, _ = apply(tree, dom, op)
        lo, hi = min(lo, target), max(hi, target)
        grid = tree.grid_values()
        assert grid.min() >= lo - TOL * max(1.0, abs(lo)), (op, grid.min(), lo)
        assert grid.max() <= hi + TOL * max(1.0, abs(hi)), (op, grid.max(), hi)
    record_events(tree)


@given(scenarios(variants=VARIANTS | {"fallback": ["counts"], "small_updates": ["adjust"]},
                 max_ops=25, merge_budget=0))
def test_the_count_rule_moves_q_towards_its_target_and_never_past_it(sc: Scenario):
    # an update that does not restructure the tree either writes the target (at a corner)
    # or moves the corners by w / c of the error with c >= w (small updates and the capacity
    # fallback): Q(x) ends between where it was and its target. No merge may move it
    # afterwards (merge_budget 0). Left out: a coarse rupture, which may adopt a
    # neighbour's prototype on its cut and so move Q(x) first, and a leaf waiting for
    # evidence, whose convex rule pulls each corner towards the target (an averager, which
    # may move Q(x) itself away from it when corners lie on both sides of the target)
    tree = sc.tree()
    dom = sc.domain
    for op in sc.ops:
        note(f"op {op}")
        before = tree.value(op.snapped(dom))
        ruptures, waits = tree.stats["ruptures"], tree.stats["evidence_waits"]
        _, applied, target, _, _ = apply(tree, dom, op)
        after = tree.value(op.snapped(dom))
        tol = TOL * max(1.0, abs(before), abs(target))
        checked = (tree.stats["ruptures"] == ruptures and tree.stats["evidence_waits"] == waits)
        event(f"checked: {checked}")
        if applied and checked:
            assert min(before, target) - tol <= after <= max(before, target) + tol, \
                (op, before, after, target)
        tree.check()
    record_events(tree)


def run_hitting_targets(sc: Scenario) -> PrototypeTree:
    """Apply the scenario; every applied update must land exactly on its target."""
    tree = sc.tree()
    dom = sc.domain
    for op in sc.ops:
        changed, applied, target, delta, _ = apply(tree, dom, op)
        tree.check()
        assert tree.n_prototypes <= tree.capacity
        if applied:
            assert tree.value(op.snapped(dom)) == pytest.approx(target, abs=TOL), op
        assert np.all(np.isfinite(tree.grid_values()))
    return tree


@given(scenarios(merge_budget=0))
def test_applied_update_hits_its_target_without_merging(sc: Scenario):
    tree = run_hitting_targets(sc)
    assert tree.stats["merges"] == 0


@given(scenarios(capacity="tiny", merge_budget=0, kinds=("write",), max_ops=25))
def test_tiny_capacity_falls_back_and_still_hits_the_target(sc: Scenario):
    tree = run_hitting_targets(sc)
    dom = sc.domain
    if tree.capacity == 2**dom.d:
        assert tree.n_leaves == 1 and tree.stats["ruptures"] == 0


@given(scenarios(merge_budget="some", merging=(1e-3, 0.05, 0.5, 2.0)))
def test_written_value_is_kept_within_the_merging_threshold(sc: Scenario):
    tree = sc.tree()
    dom = sc.domain
    for op in sc.ops:
        x = op.grid_index(dom)
        lo, hi = owner(tree, x)
        is_corner = all(x[i] in (lo[i], hi[i]) for i in range(dom.d))
        need = 0 if is_corner else len(cross_points(lo, hi, x) - set(proto_index_map(tree)))
        pressure = tree.n_prototypes + need > tree.capacity  # a make-room merge pass runs
        merges0 = tree.stats["merges"]
        changed, applied, target, delta, (b_th, m_th) = apply(tree, dom, op)
        tree.check()
        if not applied:
            continue
        k = tree.stats["merges"] - merges0
        miss = abs(tree.value(op.snapped(dom)) - target)
        # Each merge moves Q by at most m_th anywhere, so k merges in this update move Q(p) off
        # its target by at most k m_th; with no merge it is exactly on target. (A single m_th
        # does not bound a cascade: see test_merge_cascade_can_move_written_value_k_thresholds
        # in the examples.)
        assert miss <= k * m_th + TOL, (op, miss, k, m_th)
        if k == 0:
            assert miss <= TOL, (op, miss)
        # Merges never change a prototype's value: if p is still a corner of the leaf owning
        # it, Q(p) is exactly the target (also when a make-room merge pass ran first).
        lo, hi = owner(tree, x)
        if all(x[i] in (lo[i], hi[i]) for i in range(dom.d)):
            assert miss <= TOL, (op, miss, target, pressure)


@given(scenarios(capacity="large", merge_budget=0, max_ops=15))
def test_update_changes_only_the_leaves_around_the_point(sc: Scenario):
    tree = sc.tree()
    dom = sc.domain
    for op in sc.ops:
        x = op.grid_index(dom)
        grid0 = tree.grid_values()
        protos0 = proto_index_map(tree)
        boxes0 = set(leaf_index_boxes(tree))
        lo, hi = owner(tree, x)
        inner = [i for i in range(dom.d) if lo[i] < x[i] < hi[i]]
        is_corner = all(x[i] in (lo[i], hi[i]) for i in range(dom.d))
        changed, applied, target, delta, _ = apply(tree, dom, op)
        tree.check()
        boxes1 = set(leaf_index_boxes(tree))
        protos1 = proto_index_map(tree)
        if not applied:
            assert boxes1 == boxes0 and protos1 == protos0
            continue
        assert tree.stats["fallback_spreads"] == 0
        if is_corner:
            assert boxes1 == boxes0
            assert set(protos1) == set(protos0)
        else:
            # full cross of the owner at x, dimension by dimension: 2**k pieces
            pieces = set()
            for choice in itertools.product((0, 1), repeat=len(inner)):
                plo, phi = list(lo), list(hi)
                for i, side in zip(inner, choice, strict=True):
                    if side == 0:
                        phi[i] = x[i]
                    else:
                        plo[i] = x[i]
                pieces.add((tuple(plo), tuple(phi)))
            assert boxes1 == (boxes0 - {(lo, hi)}) | pieces
            assert tree.n_leaves == len(boxes0) + 2 ** len(inner) - 1
            # new prototypes: exactly the cross points that were not prototypes yet, each
            # with the value the ruptured leaf interpolated there
            assert set(protos1) == set(protos0) | cross_points(lo, hi, x)
            for p in set(protos1) - set(protos0) - {x}:
                want = interpolate(lo, hi, protos0.__getitem__, p)
                assert protos1[p] == pytest.approx(want, abs=TOL), p
        # every other prototype keeps its value (neighbours' points are shared, not copied)
        for p, v in protos0.items():
            if p != x:
                assert protos1[p] == v, p
        assert protos1[x] == pytest.approx(target, abs=TOL)
        # Q changes only inside the (closed) leaves that have x as a corner now
        near = [(blo, bhi) for blo, bhi in boxes1
                if all(x[i] in (blo[i], bhi[i]) for i in range(dom.d))]
        grid1 = tree.grid_values()
        for idx in zip(*np.nonzero(grid1 != grid0), strict=True):
            assert any(all(blo[i] <= idx[i] <= bhi[i] for i in range(dom.d))
                       for blo, bhi in near), (tuple(int(k) for k in idx), x)


@given(scenarios(merge_budget=0, merging=(0.05, 0.5, 2.0), kinds=("write",), max_ops=20))
def test_each_merge_attempt_moves_q_by_at_most_the_merging_threshold(sc: Scenario):
    tree = sc.tree()
    dom = sc.domain
    for op in sc.ops:
        apply(tree, dom, op)
    tree.check()
    merges = 0
    for _ in range(3 * tree.n_leaves + 4):
        m_th = tree.thresholds[1]
        g0 = tree.grid_values()
        leaves0, protos0 = tree.n_leaves, tree.n_prototypes
        n = tree.merge_pass(1)  # one attempt: at most one merge
        tree.check()
        g1 = tree.grid_values()
        assert n in (0, 1)
        assert tree.n_leaves == leaves0 - n
        assert float(np.max(np.abs(g1 - g0))) <= m_th + TOL
        if n == 0:
            np.testing.assert_array_equal(g1, g0)
            assert tree.n_prototypes == protos0
        else:
            # the lost face corners may still be corners of other leaves: none freed then
            assert tree.n_prototypes <= protos0
        merges += n
    assert tree.stats["merges"] == merges
    record_events(tree)
    assert tree.stats["merges"] == tree.stats["sibling_merges"] + tree.stats["nonsibling_merges"]
