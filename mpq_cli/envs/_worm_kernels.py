"""The worm's physics sub-steps as one compiled loop (``WormEnv.step``).

A sub-step written in Python costs 12-14 us, of which pymunk's own ``space.step`` is about
1.3 us: the rest is reading the bodies through pymunk's properties, the drag and the
muscles' arithmetic, and writing forces, torques and motor rates back. ``worm_cycles`` runs
all the sub-steps of a learning step in machine code and calls pymunk's C library itself,
through the addresses ``WormEnv`` hands it: pymunk's batch iterators (the C half of
``pymunk.batch``) read each body's angle and velocities and write its drag force and torque,
``cpSimpleMotorSetRate`` sets a muscle's rate and ``cpSpaceStep`` steps the space, the same
C calls pymunk's property setters and ``Space.step`` make.

The arithmetic between those calls is ``substep_commands``, the one copy of it: the
pymunk-API sub-step ``WormEnv`` falls back to calls it too. It is written operation for
operation as the plain Python sub-step in the tests (tests/envs/worm_reference.py), without
fastmath (no fused multiply-adds); the sines and cosines are calls of libm's ``sin`` and
``cos``, the functions Python's ``math`` calls. (numba's own ``math.sin`` and ``math.cos``
let LLVM fuse the pair into one ``sincos`` call: the same bits in every test, but glibc's
``sincos`` is other code than its ``sin``.) So a step is the Python step to the bit.

The float arrays the C iterators write are pymunk's own (``pmFloatArrayNew``, C memory the
C code may reallocate), read through the field offsets ``WormEnv`` passes; ``WormEnv``
checks those offsets and the whole loop against the pymunk-API sub-step at first use
(``mpq_cli.envs.worm.compiled_physics_problem``).

This module imports neither pymunk nor cffi, so the install-time warm-up (``mpq_cli._warmup``)
can compile the kernel where pymunk is not installed: a call with zero cycles compiles it and
calls no C function.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from mpq_cli._compile_notice import announce_compiles

announce_compiles()

__all__ = ["STATE_FIELDS", "FORCE_FIELDS", "HANDLES", "float_array_header", "substep_commands",
           "warm_up", "worm_cycles"]

STATE_FIELDS = 4
"""Floats per body the read iterator writes: angle, velocity x, velocity y, angular velocity
(pymunk.batch's ANGLE | VELOCITY | ANGULAR_VELOCITY, in its packing order)."""
FORCE_FIELDS = 3
"""Floats per body the write iterator reads: force x, force y, torque (FORCE | TORQUE)."""
HANDLES = ("space", "cpSpaceStep", "get_iterator", "set_iterator", "cpSimpleMotorSetRate",
           "get_data", "set_data", "state_array", "forces_array")
"""What ``worm_cycles``' ``handles`` hold, in order (addresses; the data are
``pmBatchedData``, the arrays the ``pmFloatArray`` they point to)."""

_VOIDP = ir.IntType(8).as_pointer()


def _intrinsic(typer: Callable[..., Any]) -> Any:
    """numba's ``intrinsic``, typed as what it is to mypy here: a function of the typer's
    arguments after ``typingctx``."""
    return intrinsic(typer)


@_intrinsic
def _call_pp(typingctx, fn, a, b):
    """``fn(a, b)``: the C function ``void fn(void *, void *)`` at address ``fn``."""
    if not all(isinstance(t, types.Integer) for t in (fn, a, b)):
        return None

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [_VOIDP, _VOIDP])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], _VOIDP), builder.inttoptr(args[2], _VOIDP)])
        return context.get_dummy_value()

    return types.void(fn, a, b), codegen


@_intrinsic
def _call_pd(typingctx, fn, a, x):
    """``fn(a, x)``: the C function ``void fn(void *, double)`` at address ``fn``."""
    if not (isinstance(fn, types.Integer) and isinstance(a, types.Integer)
            and x == types.float64):
        return None

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [_VOIDP, ir.DoubleType()])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], _VOIDP), args[2]])
        return context.get_dummy_value()

    return types.void(fn, a, x), codegen


def _libm_codegen(name: str) -> Callable[..., Any]:
    # a plain call of the C library's function; nobuiltin keeps LLVM from treating it as the
    # builtin (no sincos fusion, no folding): the very function math.sin / math.cos call
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, name)
        fn.attributes.add("nobuiltin")
        return builder.call(fn, args)

    return codegen


@_intrinsic
def _cos(typingctx, x):
    """libm's ``cos(x)``, as ``math.cos`` computes it."""
    if x != types.float64:
        return None
    return types.float64(x), _libm_codegen("cos")


@_intrinsic
def _sin(typingctx, x):
    """libm's ``sin(x)``, as ``math.sin`` computes it."""
    if x != types.float64:
        return None
    return types.float64(x), _libm_codegen("sin")


# NUMBA_DISABLE_JIT=1: the arithmetic runs as Python, with math's sin and cos (the C calls
# above cannot run as Python)
if getattr(config, "DISABLE_JIT", False):
    _cos, _sin = math.cos, math.sin



def _pointer(builder: Any, address: Any, ty: Any) -> Any:
    return builder.inttoptr(address, ty.as_pointer())


@_intrinsic
def _load_i32(typingctx, address):
    """The C ``int`` at ``address``."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        value = builder.load(_pointer(builder, args[0], ir.IntType(32)))
        return builder.sext(value, ir.IntType(64))

    return types.int64(address), codegen


@_intrinsic
def _store_i32(typingctx, address, value):
    """Write ``value`` as the C ``int`` at ``address``."""
    if not (isinstance(address, types.Integer) and isinstance(value, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        v = context.cast(builder, args[1], signature.args[1], types.int32)
        builder.store(v, _pointer(builder, args[0], ir.IntType(32)))
        return context.get_dummy_value()

    return types.void(address, value), codegen


@_intrinsic
def _load_u64(typingctx, address):
    """The 64-bit word (a pointer) at ``address``, as an int64 (addresses stay below 2**63)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.load(_pointer(builder, args[0], ir.IntType(64)))

    return types.int64(address), codegen


@_intrinsic
def _load_f64(typingctx, address):
    """The double at ``address``."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.load(_pointer(builder, args[0], ir.DoubleType()))

    return types.float64(address), codegen


@_intrinsic
def _store_f64(typingctx, address, value):
    """Write the double ``value`` at ``address``."""
    if not (isinstance(address, types.Integer) and value == types.float64):
        return None

    def codegen(context, builder, signature, args):
        builder.store(args[1], _pointer(builder, args[0], ir.DoubleType()))
        return context.get_dummy_value()

    return types.void(address, value), codegen


# inline: the compiled loop calls it 40 times a step, and a call passes its arrays' structs
@njit(cache=True, inline="always")
def substep_commands(state: np.ndarray, then: np.ndarray, after: np.ndarray, dt: float,
                     tracking: float, kpar: float, kperp: float, kang: float,
                     rates: np.ndarray, forces: np.ndarray) -> None:
    """The worm's physics between two ``cpSpaceStep`` calls: from the sticks' ``state``
    (``STATE_FIELDS`` floats a stick, head first: angle, velocity x and y, angular
    velocity) and the muscles' targets ``then`` (due at the end of the sub-step) and
    ``after`` (one sub-step later), the muscles' motor ``rates`` and each stick's drag,
    ``FORCE_FIELDS`` floats a stick in ``forces`` (force x and y, torque).

    pymunk integrates positions with the velocities of the previous sub-step before it
    solves the constraints, so the joint speed set now acts over the next sub-step: it is
    aimed from the angle this sub-step will end at to ``after``. The drag is resistive-force
    theory (``WormEnv``'s docstring). This is the only copy of the sub-step's arithmetic:
    both ``worm_cycles`` and the pymunk-API sub-step (``WormEnv._substep``) call it."""
    n_bodies = state.shape[0] // STATE_FIELDS
    for i in range(n_bodies - 1):
        a0 = state[STATE_FIELDS * i]
        a1 = state[STATE_FIELDS * (i + 1)]
        w0 = state[STATE_FIELDS * i + 3]
        w1 = state[STATE_FIELDS * (i + 1) + 3]
        ends_at = a1 - a0 + (w1 - w0) * dt
        rates[i] = (after[i] - then[i] + tracking * (then[i] - ends_at)) / dt
    for b in range(n_bodies):
        angle = state[STATE_FIELDS * b]
        vx = state[STATE_FIELDS * b + 1]
        vy = state[STATE_FIELDS * b + 2]
        spin = state[STATE_FIELDS * b + 3]
        ca, sa = _cos(angle), _sin(angle)
        vpar = vx * ca + vy * sa
        vperp = -vx * sa + vy * ca
        fpar, fperp = -kpar * vpar, -kperp * vperp
        forces[FORCE_FIELDS * b] = fpar * ca - fperp * sa
        forces[FORCE_FIELDS * b + 1] = fpar * sa + fperp * ca
        forces[FORCE_FIELDS * b + 2] = -kang * spin


@njit(cache=True)
def float_array_header(address: int, layout: np.ndarray) -> tuple[int, int, int]:
    """``(num, max, arr)`` of the ``pmFloatArray`` at ``address``, read through the field
    offsets ``layout`` holds (``FLOAT_ARRAY_FIELDS``), as ``worm_cycles`` reads them."""
    return (_load_i32(address + layout[0]), _load_i32(address + layout[1]),
            _load_u64(address + layout[2]))


@njit(cache=True)
def worm_cycles(handles: np.ndarray, bodies: np.ndarray, motors: np.ndarray,
                layout: np.ndarray, targets: np.ndarray, cycles: int, dt: float,
                tracking: float, kpar: float, kperp: float, kang: float) -> None:
    """``cycles`` gait cycles of ``targets.shape[0] - 2`` sub-steps of length ``dt`` each:
    the sub-step of ``WormEnv._substep(dt, targets[k + 1], targets[k + 2])`` for
    ``k = 0, 1, ...``, with the same C calls.

    ``handles`` holds the addresses ``HANDLES`` names, ``bodies`` the sticks' ``cpBody``
    and ``motors`` the muscles' ``cpConstraint`` addresses (head first), ``layout`` the
    byte offsets of a ``pmFloatArray``'s ``num``, ``max`` and ``arr`` fields. The two
    float arrays belong to pymunk's C library (``pmFloatArrayNew``): the read iterator
    pushes ``STATE_FIELDS`` floats a body into the first, and may reallocate its storage,
    so its ``arr`` is read anew after the pushes and the floats copied out; the drag is
    copied into the second's storage, within its ``max``, for the write iterator to pop.
    Counts that are not what this loop expects raise (nothing is written past them)."""
    space, step, get, put, rate = handles[0], handles[1], handles[2], handles[3], handles[4]
    get_data, put_data = handles[5], handles[6]
    # int64 addresses: numba would make uint64 + int64 a float
    state_array, forces_array = np.int64(handles[7]), np.int64(handles[8])
    num, cap, arr = layout[0], layout[1], layout[2]
    n_bodies = bodies.shape[0]
    n_state, n_forces = STATE_FIELDS * n_bodies, FORCE_FIELDS * n_bodies
    if motors.shape[0] != n_bodies - 1 or targets.shape[1] < n_bodies - 1:
        raise ValueError("worm_cycles: one motor between each two bodies, a target each")
    state = np.empty(n_state)
    forces = np.empty(n_forces)
    rates = np.empty(n_bodies - 1)
    n = targets.shape[0] - 2
    for _ in range(cycles):
        for k in range(n):
            _store_i32(state_array + num, 0)  # the read iterator appends: start again
            for b in range(n_bodies):
                _call_pp(get, bodies[b], get_data)
            if (_load_i32(state_array + num) != n_state
                    or _load_i32(state_array + cap) < n_state):
                raise RuntimeError("worm_cycles: pymunk's read iterator wrote another count")
            source = _load_u64(state_array + arr)
            for j in range(n_state):
                state[j] = _load_f64(source + 8 * j)
            substep_commands(state, targets[k + 1], targets[k + 2], dt, tracking, kpar,
                             kperp, kang, rates, forces)
            for i in range(n_bodies - 1):
                _call_pd(rate, motors[i], rates[i])
            if _load_i32(forces_array + cap) < n_forces:
                raise RuntimeError("worm_cycles: the drag array is too small")
            sink = _load_u64(forces_array + arr)
            for j in range(n_forces):
                _store_f64(sink + 8 * j, forces[j])
            _store_i32(forces_array + num, 0)  # the write iterator pops from its cursor on
            for b in range(n_bodies):
                _call_pp(put, bodies[b], put_data)
            if _load_i32(forces_array + num) != n_forces:
                raise RuntimeError("worm_cycles: pymunk's write iterator read another count")
            _call_pd(step, space, dt)


def warm_up() -> None:
    """Compile this module's kernels for the types ``WormEnv`` passes (``mpq_cli._warmup``),
    calling no C function."""
    # zero cycles compile the loop and call nothing; the header reader and the sub-step's
    # arithmetic, which the pymunk-API sub-step calls, compile on their own
    addresses = np.zeros(9, dtype=np.uint64)
    layout = np.zeros(3, dtype=np.int64)
    worm_cycles(addresses, addresses[:4], addresses[:3], layout, np.zeros((42, 3)), 0, 0.05,
                1.0, 5.0, 10.0, 10.0 / 12.0)
    state = np.zeros(16)
    substep_commands(state, state[:3], state[:3], 0.05, 1.0, 5.0, 10.0, 10.0 / 12.0,
                     np.zeros(3), np.zeros(12))
    words = np.zeros(4, dtype=np.int64)
    float_array_header(words.ctypes.data, layout)
