"""The layout of a tree's arrays: the columns of a node row, the slots of ``state``,
``settings``, ``counters`` and ``fp``, and the settings' codes (the arrays and their owners:
the package docstring). The settings' slots and codes come from their declarations in
``MovingConfig`` (:data:`~mpq_cli.approx.tree_config.KERNEL`): plain integers still, which
numba compiles in as constants."""

from __future__ import annotations

from mpq_cli.approx.tree_config import KERNEL

# --- node row columns -------------------------------------------------------------------------
LEFT = 0
RIGHT = 1
PARENT = 2
DIM = 3
SPLIT = 4
ALIVE = 5
EVIDENCE = 6  # a leaf's updates above b_th since it was made or merged
STATS = 7  # a leaf's slot in the statistics pool, or -1
LO = 8  # low corner: LO .. LO+d-1; high corner: LO+d .. LO+2d-1; corner ids: LO+2d ..

# --- state slots: where the tree is; each slot written only by the kernels named ----------------
ST_ROOT = 0  # _init_root; the root keeps its slot for good
ST_NPROTO = 1  # live prototypes: _p_alloc, _p_decref
ST_PFREE_TOP = 2  # top of pfree: _p_alloc, _p_decref
ST_NFREE_TOP = 3  # top of nfree: _n_alloc, _n_free
ST_NODE_HW = 4  # one past the highest node slot ever used: _n_alloc
ST_NLEAVES = 5  # _init_root, _rupture, _merge, _rebuild
ST_CURSOR_NODE = 6  # the round-robin merge cursor: _merge_pass
ST_CURSOR_DIR = 7
ST_HLIVE = 8  # live and deleted hash slots: _h_insert, _h_delete, _h_rebuild
ST_HTOMB = 9
ST_LEFT = 10  # merge attempts left in the current update: adjust and merge_pass set it,
# _merge_pass and _make_room spend it
ST_CLOCK = 11  # updates so far, the statistics pool's clock: adjust
ST_STAT_USED = 12  # statistics slots in use when one was last taken: adjust
STATE_SIZE = 13

# --- settings slots: fixed by allocate, read-only for the kernels. Each is the slot the one
# declaration in MovingConfig (approx/tree_config.py) gives it; a kernel names here the ones
# it reads ------------------------------------------------------------------------------
SET_NSTATE = KERNEL.slot("n_state")  # state dimensions (the first ones); the rest are actions
SET_CATEGORICAL = KERNEL.slot("categorical")  # bit i set: dimension i is categorical
SET_CAPACITY = KERNEL.slot("capacity")  # N, the budget the fill is measured by
SET_SCHEDULE = KERNEL.slot("schedule")  # SCHEDULE_*: how the thresholds follow the fill
SET_BUDGET = KERNEL.slot("merge_budget")  # merge attempts per update
SET_SCALE = KERNEL.slot("threshold_scale")  # SCALE_*: absolute or relative to the targets
SET_ROOM = KERNEL.slot("make_room")  # ROOM_*: how a rupture in a full tree makes room
SET_FALLBACK = KERNEL.slot("fallback")  # FALLBACK_*: the update when no rupture fits
SET_SMALL = KERNEL.slot("small_updates")  # SMALL_*: an update with |delta| <= b_th
SET_CRITERION = KERNEL.slot("criterion")  # CRITERION_*: what a merge within m_th costs
SET_ROOM_CRITERION = KERNEL.slot("room_criterion")  # CRITERION_* of a make-room merge
SET_GAIN_CRITERION = KERNEL.slot("gain_criterion")  # CRITERION_* of an update's gain
SET_RUPTURE = KERNEL.slot("rupture")  # RUPTURE_*: where a leaf is ruptured
SET_EVIDENCE = KERNEL.slot("rupture_evidence")  # the update above b_th a leaf ruptures on
SET_TRIGGER = KERNEL.slot("trigger")  # TRIGGER_*: when a leaf ruptures
SET_GUARD_MAX = KERNEL.slot("guard_max")  # 1: an update elsewhere never lifts a corner past
# the max over actions at its state (the counts and average rules)
SET_GUARD_STATES = KERNEL.slot("guard_states")  # 1: a point rupture first cuts beside x's
# state where storing Q(x) would move another state's greedy action
SET_GRACE = KERNEL.slot("grace_period")  # samples before statistics place or trigger a cut
SETTINGS_SIZE = KERNEL.n_ints

# --- counters: statistics only, read by no kernel but to update them; each is counted where
# its event happens, and C_CLIPS also by PrototypeTree for the points it snaps itself
C_RUPTURES = 0
C_MERGES = 1
C_SIBLING_MERGES = 2
C_NONSIBLING_MERGES = 3
C_REBUILD_FAILS = 4
C_FALLBACKS = 5
C_CLIPS = 6
C_APPLIED = 7
C_SKIPPED = 8
C_ATTEMPTS = 9
C_MAX_PROTO = 10
C_CORNER_UPDATES = 11
C_ROOM_MERGES = 12
C_SMALL_ADJUSTS = 13
C_EVIDENCE_WAITS = 14  # updates above b_th that moved a leaf convexly instead of rupturing
C_PLACED = 15  # cuts placed by a leaf's statistics
C_STAT_EVICTIONS = 16  # statistics slots taken from the least recently updated leaf
C_STAT_MAX = 17  # the most numbers the statistics held at once
C_GUARD_CUTS = 18  # cuts beside x's state made by SET_GUARD_STATES
COUNTERS_SIZE = 19

STAT_NAMES = (
    ("ruptures", C_RUPTURES),
    ("merges", C_MERGES),
    ("sibling_merges", C_SIBLING_MERGES),
    ("nonsibling_merges", C_NONSIBLING_MERGES),
    ("rebuild_failures", C_REBUILD_FAILS),
    ("fallback_spreads", C_FALLBACKS),
    ("clipped_points", C_CLIPS),
    ("updates_applied", C_APPLIED),
    ("updates_below_threshold", C_SKIPPED),
    ("merge_attempts", C_ATTEMPTS),
    ("max_prototypes", C_MAX_PROTO),
    ("corner_updates", C_CORNER_UPDATES),
    ("room_merges", C_ROOM_MERGES),
    ("small_adjusts", C_SMALL_ADJUSTS),
    ("evidence_waits", C_EVIDENCE_WAITS),
    ("placed_cuts", C_PLACED),
    ("statistics_evictions", C_STAT_EVICTIONS),
    ("statistics_max", C_STAT_MAX),
    ("guard_cuts", C_GUARD_CUTS),
)

# --- float parameters: the float settings first (their declarations' order), then what the
# kernels keep -------------------------------------------------------------------------------
FP_B0 = KERNEL.slot("breaking_threshold")
FP_M0 = KERNEL.slot("merging_threshold")
FP_GAIN = KERNEL.slot("schedule_gain")
FP_DELTA = KERNEL.slot("split_confidence")
FP_TAU = KERNEL.slot("tie_threshold")
FP_PLACED = KERNEL.slot("placed_fraction")
FP_POLICY_MARGIN = KERNEL.slot("policy_margin")
FP_BTH = len(KERNEL.floats)  # the thresholds in force: update_thresholds
FP_MTH = FP_BTH + 1
FP_QLO = FP_BTH + 2  # the lowest and highest value the tree was initialised with or asked
FP_QHI = FP_BTH + 3  # to reach: allocate, then adjust
FP_MARGIN = FP_BTH + 4  # the policy margin in force: update_thresholds
FP_SIZE = FP_BTH + 5

# --- the options' codes ------------------------------------------------------------------------
SCHEDULE_CONSTANT = KERNEL.code("schedule", "constant")
SCHEDULE_RISING = KERNEL.code("schedule", "rising")
SCALE_ABSOLUTE = KERNEL.code("threshold_scale", "absolute")
SCALE_RANGE = KERNEL.code("threshold_scale", "range")
ROOM_LOCAL = KERNEL.code("make_room", "local")
ROOM_GLOBAL = KERNEL.code("make_room", "global")
FALLBACK_SPREAD = KERNEL.code("fallback", "spread")
FALLBACK_CONVEX = KERNEL.code("fallback", "convex")
FALLBACK_COUNTS = KERNEL.code("fallback", "counts")
FALLBACK_AVERAGE = KERNEL.code("fallback", "average")
SMALL_SKIP = KERNEL.code("small_updates", "skip")
SMALL_ADJUST = KERNEL.code("small_updates", "adjust")
CRITERION_VALUE = KERNEL.code("criterion", "value")
CRITERION_POLICY = KERNEL.code("criterion", "policy")
# the same codes for every criterion setting
assert KERNEL.options["room_criterion"] == KERNEL.options["criterion"]
assert KERNEL.options["gain_criterion"] == KERNEL.options["criterion"]
RUPTURE_POINT = KERNEL.code("rupture", "point")
RUPTURE_HALVE = KERNEL.code("rupture", "halve")
RUPTURE_BISECT = KERNEL.code("rupture", "bisect")
RUPTURE_PLACED = KERNEL.code("rupture", "placed")
TRIGGER_ERRORS = KERNEL.code("trigger", "errors")
TRIGGER_STATISTICS = KERNEL.code("trigger", "statistics")

# --- the statistics pool: a slot's row of ``sl`` (int64) and ``sf`` (float64) ------------------
SL_LEAF = 0  # the leaf holding the slot (the slot is free unless ni[leaf, STATS] is the slot)
SL_LAST = 1  # the clock when it was last updated
SL_LO = 2  # d entries: the first bin's position; then d bin widths; then d bin counts
SF_N = 0  # samples
SF_SUM = 1  # their errors' sum
SF_SQ = 2  # and sum of squares
SF_CHECK = 3  # samples at the last check of trigger="statistics"
SF_SIZE = 4
