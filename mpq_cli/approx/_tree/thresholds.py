"""The breaking and merging thresholds in force, as the schedule and the scale set them
(thesis 3.7, last paragraphs)."""

from __future__ import annotations

from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.approx._tree.layout import (
    FP_B0,
    FP_BTH,
    FP_GAIN,
    FP_M0,
    FP_MARGIN,
    FP_MTH,
    FP_POLICY_MARGIN,
    FP_QHI,
    FP_QLO,
    SCALE_RANGE,
    SCHEDULE_RISING,
    SET_CAPACITY,
    SET_SCALE,
    SET_SCHEDULE,
    ST_NPROTO,
)

announce_compiles()  # one line on stderr if numba compiles this module's kernels


# Keeps the rising schedule finite when the tree is completely full.
_FILL_EPS = 1e-3


@njit(cache=True)
def update_thresholds(fp, state, settings):
    if settings[SET_SCHEDULE] == SCHEDULE_RISING:
        fill = state[ST_NPROTO] / settings[SET_CAPACITY]
        factor = 1.0 + fp[FP_GAIN] * fill / (1.0 - fill + _FILL_EPS)
    else:
        factor = 1.0
    if settings[SET_SCALE] == SCALE_RANGE:
        factor *= fp[FP_QHI] - fp[FP_QLO]
    fp[FP_BTH] = fp[FP_B0] * factor
    fp[FP_MTH] = fp[FP_M0] * factor
    scale = fp[FP_QHI] - fp[FP_QLO] if settings[SET_SCALE] == SCALE_RANGE else 1.0
    fp[FP_MARGIN] = fp[FP_POLICY_MARGIN] * scale
