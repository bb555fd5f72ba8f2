"""The worm's physics sub-steps as one compiled loop (``WormEnv.step``).

A sub-step written in Python costs 12-14 us, of which pymunk's own ``space.step`` is about
1.3 us: the rest is reading the bodies through pymunk's properties, the drag and the
muscles' arithmetic, and writing forces, torques and motor rates back. ``worm_cycles`` runs
all the sub-steps of a learning step in machine code and calls pymunk's C library itself,
through the addresses ``WormEnv`` hands it: pymunk's batch iterators (the C half of
``pymunk.batch``) read each body's angle and velocities and write its drag force and torque,
``cpSimpleMotorSetRate`` sets a muscle's rate and ``cpSpaceStep`` steps the space, the same
C calls pymunk's property setters and ``Space.step`` make. The arithmetic is the Python
sub-step's, operation for operation and without fastmath (no fused multiply-adds); the
sines and cosines are calls of libm's ``sin`` and ``cos``, the functions Python's ``math``
calls. (numba's own ``math.sin`` and ``math.cos`` let LLVM fuse the pair into one ``sincos``
call: the same bits in every test, but glibc's ``sincos`` is other code than its ``sin``.)
So a step is the Python step to the bit (tests/envs/test_worm_kernel.py).

This module imports neither pymunk nor cffi, so the install-time warm-up (``mpq_cli._warmup``)
can compile the kernel where pymunk is not installed: a call with zero cycles compiles it and
calls no C function.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from mpq_cli._compile_notice import announce_compiles

announce_compiles()

__all__ = ["STATE_FIELDS", "FORCE_FIELDS", "HANDLES", "worm_cycles"]

STATE_FIELDS = 4
"""Floats per body the read iterator writes: angle, velocity x, velocity y, angular velocity
(pymunk.batch's ANGLE | VELOCITY | ANGULAR_VELOCITY, in its packing order)."""
FORCE_FIELDS = 3
"""Floats per body the write iterator reads: force x, force y, torque (FORCE | TORQUE)."""
HANDLES = ("space", "cpSpaceStep", "get_iterator", "set_iterator", "cpSimpleMotorSetRate",
           "get_data", "set_data")
"""What ``worm_cycles``' ``handles`` hold, in order (addresses)."""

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


@njit(cache=True)
def worm_cycles(handles: np.ndarray, bodies: np.ndarray, motors: np.ndarray,
                state: np.ndarray, state_head: np.ndarray, forces: np.ndarray,
                forces_head: np.ndarray, targets: np.ndarray, cycles: int, dt: float,
                tracking: float, kpar: float, kperp: float, kang: float) -> None:
    """``cycles`` gait cycles of ``targets.shape[0] - 2`` sub-steps of length ``dt`` each:
    ``WormEnv._substep(dt, targets[k + 1], targets[k + 2])`` for ``k = 0, 1, ...``.

    ``handles`` holds the addresses ``HANDLES`` names, ``bodies`` the sticks' ``cpBody``
    and ``motors`` the muscles' ``cpConstraint`` addresses (head first). The read
    iterator pushes ``STATE_FIELDS`` floats a body into ``state`` and the write iterator
    pops ``FORCE_FIELDS`` a body from ``forces``: the two arrays are the storage of the
    iterators' float arrays, and ``state_head`` and ``forces_head`` int32 views of those
    arrays' headers, whose first int is the array's cursor."""
    space, step, get, put, rate = handles[0], handles[1], handles[2], handles[3], handles[4]
    get_data, put_data = handles[5], handles[6]
    n_bodies = bodies.shape[0]
    n = targets.shape[0] - 2
    for _ in range(cycles):
        for k in range(n):
            state_head[0] = 0  # the read iterator appends: start at the front again
            for b in range(n_bodies):
                _call_pp(get, bodies[b], get_data)
            # the muscles' rates, then the drag: the Python sub-step's order
            for i in range(n_bodies - 1):
                then = targets[k + 1, i]
                after = targets[k + 2, i]
                a0 = state[STATE_FIELDS * i]
                a1 = state[STATE_FIELDS * (i + 1)]
                w0 = state[STATE_FIELDS * i + 3]
                w1 = state[STATE_FIELDS * (i + 1) + 3]
                ends_at = a1 - a0 + (w1 - w0) * dt
                _call_pd(rate, motors[i], (after - then + tracking * (then - ends_at)) / dt)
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
            forces_head[0] = 0  # the write iterator pops from its cursor on
            for b in range(n_bodies):
                _call_pp(put, bodies[b], put_data)
            _call_pd(step, space, dt)
