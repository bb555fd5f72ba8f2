"""The layout of a tree's arrays: the columns of a node row, the slots of ``state``,
``settings``, ``counters`` and ``fp``, and the settings' codes (the arrays and their owners:
the package docstring)."""

from __future__ import annotations

# --- node row columns -------------------------------------------------------------------------
LEFT = 0
RIGHT = 1
PARENT = 2
DIM = 3
SPLIT = 4
ALIVE = 5
EVIDENCE = 6  # a leaf's updates above b_th since it was made or merged
LO = 7  # low corner: LO .. LO+d-1; high corner: LO+d .. LO+2d-1; corner ids: LO+2d ..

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
STATE_SIZE = 11

# --- settings slots: fixed by allocate, read-only for the kernels ----------------------------
SET_NSTATE = 0  # state dimensions (the first ones); the rest are action dimensions
SET_BUDGET = 1  # merge attempts per update
SET_SCHEDULE = 2  # SCHEDULE_*: how the thresholds follow the fill
SET_SCALE = 3  # SCALE_*: thresholds absolute or relative to the range of targets
SET_ROOM = 4  # ROOM_*: how a rupture in a full tree makes room
SET_FALLBACK = 5  # FALLBACK_*: the update when no rupture fits
SET_SMALL = 6  # SMALL_*: what an update with |delta| <= b_th does
SET_CRITERION = 7  # CRITERION_*: what a merge costs and what an update gains
SET_RUPTURE = 8  # RUPTURE_*: where a leaf is ruptured
SET_CATEGORICAL = 9  # bit i set: dimension i is categorical, never halved
SET_EVIDENCE = 10  # the update above b_th on which a leaf ruptures (1: the first)
SET_CAPACITY = 11  # N, the prototype budget the fill is measured by (the arrays may be smaller)
SETTINGS_SIZE = 12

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
COUNTERS_SIZE = 15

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
)

# --- float parameters -------------------------------------------------------------------------
FP_B0 = 0
FP_M0 = 1
FP_GAIN = 2
FP_BTH = 3
FP_MTH = 4
FP_QLO = 5  # the lowest and highest value the tree was initialised with or asked to reach
FP_QHI = 6
FP_SIZE = 8

SCHEDULE_CONSTANT = 0
SCHEDULE_RISING = 1
SCALE_ABSOLUTE = 0
SCALE_RANGE = 1
ROOM_LOCAL = 0
ROOM_GLOBAL = 1
FALLBACK_SPREAD = 0
FALLBACK_CONVEX = 1
FALLBACK_COUNTS = 2
SMALL_SKIP = 0
SMALL_ADJUST = 1
CRITERION_VALUE = 0
CRITERION_POLICY = 1
RUPTURE_POINT = 0
RUPTURE_HALVE = 1
RUPTURE_BISECT = 2
