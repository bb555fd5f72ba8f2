"""The worm's compiled sub-steps (``worm_cycles``) against the Python step they replaced: the
same rewards, observations, info and trajectories to the bit, for any gaits and configs."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pymunk
import pytest

from mpq_cli.envs._worm_kernels import FORCE_FIELDS, STATE_FIELDS
from mpq_cli.envs.worm import BATCH_PHYSICS, N_STICKS, WormEnv, heading_bin

pytestmark = pytest.mark.skipif(not BATCH_PHYSICS, reason="pymunk without batch FORCE/TORQUE")

_set_force = pymunk.Body.force.fset
_set_torque = pymunk.Body.torque.fset
_set_rate = pymunk.SimpleMotor.rate.fset


class ReferenceWorm(WormEnv):
    """``WormEnv`` as it was before the sub-steps were compiled: its Python ``_substep`` and
    step loop, and its measurements (each reading the bodies itself), copied verbatim."""

    def _substep(self, dt, then, after):
        sticks = self._sticks
        angles = [body.angle for body in sticks]
        spins = [body.angular_velocity for body in sticks]
        k = self.config.muscle_tracking
        for i, motor in enumerate(self._motors):
            ends_at = angles[i + 1] - angles[i] + (spins[i + 1] - spins[i]) * dt
            _set_rate(motor, (after[i] - then[i] + k * (then[i] - ends_at)) / dt)
        kpar, kperp, kang = self._drag
        for body, angle, spin in zip(sticks, angles, spins, strict=True):
            ca, sa = math.cos(angle), math.sin(angle)
            vx, vy = body.velocity
            vpar = vx * ca + vy * sa
            vperp = -vx * sa + vy * ca
            fpar, fperp = -kpar * vpar, -kperp * vperp
            _set_force(body, (fpar * ca - fperp * sa, fpar * sa + fperp * ca))
            _set_torque(body, -kang * spin)
        assert self._space is not None, "reset() builds the worm before the first step"
        self._space.step(dt)

    def points(self):
        half = self.config.stick_length / 2
        pts = []
        for body in self._sticks:
            x, y = body.position
            pts.append((x + half * math.cos(body.angle), y + half * math.sin(body.angle)))
        x, y = self._sticks[-1].position
        a = self._sticks[-1].angle
        pts.append((x - half * math.cos(a), y - half * math.sin(a)))
        return np.array(pts, dtype=np.float64)

    def centre_of_mass(self):
        xs = [b.position.x for b in self._sticks]
        ys = [b.position.y for b in self._sticks]
        return sum(xs) / N_STICKS, sum(ys) / N_STICKS

    def heading_deg(self):
        p = self.points()
        dx, dy = p[0] - p[-1]
        return _wrap(math.degrees(math.atan2(dy, dx)))

    def _relative_heading(self):
        return _wrap(self.heading_deg() - self._offset)

    def _info(self, dx, dy):
        x, y = self.centre_of_mass()
        return {"x": x, "y": y, "dx": dx, "dy": dy, "heading_deg": self.heading_deg(),
                "relative_heading_deg": self._relative_heading(),
                "offset": float(self._offset)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed, options=options)  # builds the worm; its returns are redone
        self.trajectory = [self.points()]
        return heading_bin(self._relative_heading()), self._info(0.0, 0.0)

    def step(self, action):
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        action = int(action)
        c = self.config
        n = c.substeps_per_cycle
        dt = c.cycle_period / n
        x0, y0 = self.centre_of_mass()
        targets = self._cycle_targets(action, n)
        for _ in range(c.cycles_per_step):
            for k in range(n):
                self._substep(dt, targets[k + 1], targets[k + 2])
        x1, y1 = self.centre_of_mass()
        t = math.radians(self._offset)
        ct, st = math.cos(t), math.sin(t)
        dx = (x1 - x0) * ct + (y1 - y0) * st
        dy = -(x1 - x0) * st + (y1 - y0) * ct
        reward = dx - c.lateral_penalty * abs(dy)
        self._offset = self._offset + c.offset_rate
        self.trajectory.append(self.points())
        obs = heading_bin(self._relative_heading())
        return obs, float(reward), False, False, self._info(dx, dy)


def _wrap(deg):
    return (deg + 180.0) % 360.0 - 180.0


def _bits(x) -> bytes:
    """The bytes of a float or float array: -0.0 differs from 0.0, every NaN from a number."""
    return np.asarray(x, dtype=np.float64).tobytes()


def assert_same_result(a, b):
    """Two reset or step returns are the same to the bit."""
    assert len(a) == len(b)
    *rest_a, info_a = a
    *rest_b, info_b = b
    assert [type(v) for v in rest_a] == [type(v) for v in rest_b]
    assert rest_a == rest_b  # obs (and reward, terminated, truncated)
    assert _bits([v for v in rest_a if isinstance(v, float)]) == \
        _bits([v for v in rest_b if isinstance(v, float)])
    assert list(info_a) == list(info_b)
    for key in info_a:
        assert type(info_a[key]) is type(info_b[key]), key
        assert _bits(info_a[key]) == _bits(info_b[key]), (key, info_a[key], info_b[key])


def assert_same_trajectory(fast, ref):
    assert len(fast.trajectory) == len(ref.trajectory)
    for p, q in zip(fast.trajectory, ref.trajectory, strict=True):
        assert p.shape == q.shape == (5, 2) and p.dtype == q.dtype
        assert _bits(p) == _bits(q)


def actions(seed: int, steps: int) -> list[int]:
    """Random gaits, with runs of one gait (a held gait is most of a greedy policy)."""
    rng = np.random.default_rng(seed)
    out: list[int] = []
    while len(out) < steps:
        out += [int(rng.integers(0, 75))] * int(rng.choice([1, 1, 2, 5]))
    return out[:steps]


def run_both(kwargs: dict, steps: int, seed: int, heading: float | None = None):
    fast, ref = WormEnv(**kwargs), ReferenceWorm(**kwargs)
    assert fast._compiled and not ref._compiled
    options = None if heading is None else {"heading": heading}
    assert_same_result(fast.reset(seed=seed, options=options),
                       ref.reset(seed=seed, options=options))
    for action in actions(seed, steps):
        assert_same_result(fast.step(action), ref.step(action))
    assert_same_trajectory(fast, ref)
    assert fast._loop is not None  # the compiled loop ran
    return fast, ref


CONFIGS = {
    "default": {},
    "mirror": dict(mirror=True),
    # explicit drag is stable while dt * c_perpendicular / stick_mass < 2: at the default
    # 2 s cycle, 7 sub-steps diverge to NaN (in the Python loop too), hence the 1 s cycle
    "two_cycles_seven_substeps": dict(cycles_per_step=2, substeps_per_cycle=7,
                                      cycle_period=1.0),
    "loose_muscles": dict(muscle_tracking=0.5),
    "circle": dict(offset=30.0, offset_rate=7.5),
    "minus_x": dict(offset=180.0, lateral_penalty=0.5),
    "other_worm": dict(stick_length=1.3, stick_mass=2.0, c_parallel=3.0, c_perpendicular=9.0,
                       solver_iterations=4, substeps_per_cycle=25, mirror=True),
    # servos at their torque cap most of the time
    "weak_muscles": dict(muscle_max_torque=2.0, muscle_tracking=0.8, offset_rate=-3.0),
    "int_fields": dict(muscle_tracking=1, c_parallel=5, c_perpendicular=10, stick_length=1),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_compiled_steps_are_the_python_steps_to_the_bit(name):
    run_both(CONFIGS[name], steps=300, seed=len(name))


def test_long_run_and_many_start_headings():
    fast, _ = run_both({}, steps=1500, seed=7)
    assert np.ptp(np.array(fast.trajectory)[:, 0, 0]) > 5  # it went somewhere
    for heading in (-179.0, -90.0, 0.0, 45.0, 170.0):
        run_both(dict(offset_rate=2.0), steps=40, seed=int(heading) % 13, heading=heading)


def test_resets_and_config_changes_between_steps():
    fast, ref = WormEnv(), ReferenceWorm()
    for episode in range(3):
        assert_same_result(fast.reset(seed=episode), ref.reset(seed=episode))
        for action in actions(episode, 60):
            assert_same_result(fast.step(action), ref.step(action))
        assert_same_trajectory(fast, ref)
        # a new config object: the cached muscle targets (lists and arrays) are made anew
        for env in (fast, ref):
            env.config = dataclasses.replace(env.config, mirror=not env.config.mirror,
                                             substeps_per_cycle=30 + 5 * episode)
        for action in actions(episode + 10, 20):
            assert_same_result(fast.step(action), ref.step(action))


def test_the_python_fallback_is_the_python_step():
    fast, ref = WormEnv(), ReferenceWorm()
    fast._compiled = False  # as without pymunk's batch FORCE / TORQUE fields
    assert_same_result(fast.reset(seed=3), ref.reset(seed=3))
    for action in actions(3, 80):
        assert_same_result(fast.step(action), ref.step(action))
    assert_same_trajectory(fast, ref)
    assert fast._loop is None


def test_copies_step_like_copies_of_the_python_worm():
    fast, ref = run_both({}, steps=10, seed=1)
    for copy_of in (copy.deepcopy, lambda env: pickle.loads(pickle.dumps(env))):
        f, r = copy_of(fast), copy_of(ref)
        assert f._loop is None  # the cffi objects are not copied; the next step remakes them
        for action in actions(2, 20):
            assert_same_result(f.step(action), r.step(action))
        assert f._loop is not None and f._loop.space is f._space


def test_a_subclass_that_rewrites_the_substep_runs_it():
    calls = []

    class Counting(WormEnv):
        def _substep(self, dt, then, after):
            calls.append(dt)
            super()._substep(dt, then, after)

    env = Counting(substeps_per_cycle=9, cycles_per_step=2)
    env.reset(seed=0)
    env.step(3)
    assert len(calls) == 18 and env._loop is None


def test_the_kernel_reads_and_writes_the_batch_layout_it_assumes():
    from pymunk.batch import BodyFields as F
    from pymunk.batch import get_body_layout

    state = get_body_layout(F.ANGLE | F.VELOCITY | F.ANGULAR_VELOCITY)
    assert (state[F.ANGLE], state[F.VELOCITY], state[F.ANGULAR_VELOCITY]) == \
        ((0, 1), (1, 2), (3, 1))
    assert state.float_stride == STATE_FIELDS
    forces = get_body_layout(F.FORCE | F.TORQUE)
    assert (forces[F.FORCE], forces[F.TORQUE]) == ((0, 2), (2, 1))
    assert forces.float_stride == FORCE_FIELDS
    # after a step, the loop's read buffer holds each stick's state as of its last sub-step's
    # start, in the sticks' order
    env = WormEnv()
    env.reset(seed=0)
    env.step(7)
    loop = env._loop
    assert loop is not None
    assert loop.state_head[0] == STATE_FIELDS * N_STICKS  # the read iterator's cursor
    assert loop.forces_head[0] == FORCE_FIELDS * N_STICKS  # the write iterator's
    before = loop.state[:STATE_FIELDS * N_STICKS].reshape(N_STICKS, STATE_FIELDS).copy()
    ref = ReferenceWorm()
    ref.reset(seed=0)
    n = ref.config.substeps_per_cycle
    targets = ref._cycle_targets(7, n)
    for k in range(n - 1):
        ref._substep(ref.config.cycle_period / n, targets[k + 1], targets[k + 2])
    read = [(b.angle, *b.velocity, b.angular_velocity) for b in ref._sticks]
    assert _bits(before) == _bits(read)
