"""The bridge from the worm's compiled sub-steps into pymunk's C library: the only code that
reads pymunk's internals (its cffi handles ``cp`` and ``ffi``, the private ``_space``,
``_body`` and ``_constraint`` pointers, the batch iterators' array layout).

``BatchLoop`` gathers what ``worm_cycles`` (``_worm_kernels``) needs to step one worm's
space; ``static_problem`` says which of the loop's assumptions about pymunk fails, read
without any C call that writes. ``WormEnv`` (``envs/worm.py``) uses both, and runs its
first-use check (``compiled_physics_problem``) on them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pymunk

from mpq_cli.envs._worm_kernels import FORCE_FIELDS, STATE_FIELDS, float_array_header

__all__ = ["BATCH_PHYSICS", "FLOAT_ARRAY_FIELDS", "BatchLoop", "LayoutError", "address",
           "pointer", "static_problem"]

_cp, _ffi = pymunk.cp, pymunk.ffi

# the compiled sub-steps need pymunk's batch iterators with the FORCE and TORQUE fields (the
# installed pymunk 7.4 has them); without them the sub-steps run through pymunk's Python API
# (_substep). That the rest of what the compiled loop assumes holds is checked at first use
# (compiled_physics_problem).
BATCH_PHYSICS = all(hasattr(_cp, name) for name in (
    "pmSpaceBodyGetIteratorFuncBatched", "pmSpaceBodySetIteratorFuncBatched", "ANGLE",
    "VELOCITY", "ANGULAR_VELOCITY", "FORCE", "TORQUE", "pmFloatArrayNew", "pmFloatArrayFree"))

_C_TYPES = {  # what worm_cycles calls, as the kernel's intrinsics declare it
    "cpSpaceStep": "void(*)(cpSpace *, double)",
    "cpSimpleMotorSetRate": "void(*)(cpConstraint *, double)",
    "pmSpaceBodyGetIteratorFuncBatched": "void(*)(cpBody *, void *)",
    "pmSpaceBodySetIteratorFuncBatched": "void(*)(cpBody *, void *)",
}


def _float_array_fields() -> np.ndarray:
    try:
        return np.array([_ffi.offsetof("pmFloatArray", f) for f in ("num", "max", "arr")],
                        dtype=np.int64)
    except Exception:  # a pymunk without the struct: BATCH_PHYSICS is False then too
        return np.zeros(3, dtype=np.int64)


FLOAT_ARRAY_FIELDS = _float_array_fields()
"""Byte offsets of ``num``, ``max`` and ``arr`` in pymunk's ``pmFloatArray`` (``int num,
max; cpFloat *arr``): how ``worm_cycles`` reads and resets the C arrays. From cffi's
declaration; ``compiled_physics_problem`` reads a known array through them."""



class LayoutError(Exception):
    """Something the compiled loop assumes about pymunk does not hold."""


def address(cdata: Any) -> int:
    return int(_ffi.cast("uintptr_t", cdata))


def pointer(obj: Any, attr: str, ctype: str) -> Any:
    """``obj``'s private cffi pointer ``attr`` (the pointer pymunk's own methods pass to C),
    checked to be a ``ctype``."""
    ptr = getattr(obj, attr, None)
    if not isinstance(ptr, _ffi.CData) or _ffi.typeof(ptr) is not _ffi.typeof(ctype):
        raise LayoutError(f"{type(obj).__name__}.{attr} is not a {ctype}")
    if ptr == _ffi.NULL:
        raise LayoutError(f"{type(obj).__name__}.{attr} is NULL")
    return ptr


class BatchLoop:
    """What ``worm_cycles`` needs to step one worm's space from compiled code: the
    addresses of the space, the bodies, the motors and the C functions, and two float
    arrays of pymunk's C library (``pmFloatArrayNew``, freed with the loop) that pymunk's
    batch iterators read the bodies into and their forces from. C owns their storage, so a
    reallocation by ``pmFloatArrayPush`` is C's business; the kernel copies out and in.
    Holds the cffi objects, which must live as long as the addresses are used. The
    addresses come from pymunk's private ``_space``, ``_body`` and ``_constraint``, checked
    for their C types (``LayoutError`` otherwise)."""

    def __init__(self, space: pymunk.Space, sticks: list[pymunk.Body],
                 motors: list[pymunk.SimpleMotor]) -> None:
        if space.threaded:
            raise LayoutError("a threaded Space steps with cpHastySpaceStep")
        n = len(sticks)
        if len(motors) != n - 1:
            raise LayoutError("one motor between each two sticks")
        self._keep: list[Any] = []
        data = []
        self.arrays = []
        for size, fields in ((STATE_FIELDS * n, _cp.ANGLE | _cp.VELOCITY | _cp.ANGULAR_VELOCITY),
                             (FORCE_FIELDS * n, _cp.FORCE | _cp.TORQUE)):
            array = _ffi.gc(_cp.pmFloatArrayNew(size), _cp.pmFloatArrayFree)
            if array == _ffi.NULL or array.max < size or array.arr == _ffi.NULL:
                raise LayoutError("pmFloatArrayNew gave no room")
            ints = _ffi.gc(_cp.pmIntArrayNew(0), _cp.pmIntArrayFree)  # unused: no BODY_ID
            batch = _ffi.new("pmBatchedData *", {"intArray": ints, "floatArray": array,
                                                 "fields": fields})
            self._keep += [array, ints, batch]
            data.append(address(batch))
            self.arrays.append(array)
        functions = [address(_ffi.addressof(_cp, name)) for name in (
            "cpSpaceStep", "pmSpaceBodyGetIteratorFuncBatched",
            "pmSpaceBodySetIteratorFuncBatched", "cpSimpleMotorSetRate")]
        self.handles = np.array(
            [address(pointer(space, "_space", "cpSpace *")), *functions, *data,
             *(address(a) for a in self.arrays)], dtype=np.uint64)
        self.bodies = np.array([address(pointer(b, "_body", "cpBody *")) for b in sticks],
                               dtype=np.uint64)
        self.motors = np.array(
            [address(pointer(m, "_constraint", "cpConstraint *")) for m in motors],
            dtype=np.uint64)
        self.layout = FLOAT_ARRAY_FIELDS.copy()
        self.space = space


def static_problem() -> str | None:
    """What of the compiled loop's assumptions about pymunk's C side fails, read without
    any C call that writes (None: all hold)."""
    if not BATCH_PHYSICS:
        return "pymunk lacks the batch iterators with FORCE and TORQUE"
    if _ffi.typeof("cpFloat") is not _ffi.typeof("double") or _ffi.sizeof("void *") != 8:
        return "cpFloat is not a double or pointers are not 64-bit"
    for name, ctype in _C_TYPES.items():
        if _ffi.typeof(_ffi.addressof(_cp, name)) is not _ffi.typeof(ctype):
            return f"{name} is not a {ctype}"
    from pymunk.batch import BodyFields, get_body_layout

    state = get_body_layout(BodyFields.ANGLE | BodyFields.VELOCITY
                            | BodyFields.ANGULAR_VELOCITY)
    forces = get_body_layout(BodyFields.FORCE | BodyFields.TORQUE)
    if ([state[BodyFields.ANGLE], state[BodyFields.VELOCITY], state[BodyFields.ANGULAR_VELOCITY],
         state.float_stride, forces[BodyFields.FORCE], forces[BodyFields.TORQUE],
         forces.float_stride] != [(0, 1), (1, 2), (3, 1), STATE_FIELDS, (0, 2), (2, 1),
                                  FORCE_FIELDS]):
        return "pymunk.batch packs the body fields otherwise"
    # the array header through the offsets the kernel uses: in bounds, then the values cffi
    # reads from a known array
    layout = FLOAT_ARRAY_FIELDS
    size = _ffi.sizeof("pmFloatArray")
    if layout.shape != (3,) or any(
            not 0 <= int(off) <= size - width or int(off) % width
            for off, width in zip(layout, (4, 4, 8), strict=True)):
        return f"pmFloatArray field offsets {layout.tolist()} out of its {size} bytes"
    array = _ffi.gc(_cp.pmFloatArrayNew(7), _cp.pmFloatArrayFree)
    array.num = 5
    if float_array_header(address(array), layout) != (array.num, array.max,
                                                        address(array.arr)):
        return f"pmFloatArray field offsets {layout.tolist()} read other values"
    return None
