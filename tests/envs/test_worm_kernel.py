"""The worm's two sub-step paths, compiled (``worm_cycles``) and through pymunk's API
(``WormEnv._substep``), against the plain Python reference (``worm_reference``): the same
rewards, observations, info and trajectories to the bit, for any gaits and configs; and the
check at first use that turns the compiled path off, with one warning, when what it assumes
about pymunk's C side does not hold."""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mpq_cli.envs import _worm_physics as physics
from mpq_cli.envs import worm
from mpq_cli.envs._worm_kernels import FORCE_FIELDS, STATE_FIELDS, float_array_header
from mpq_cli.envs._worm_physics import BATCH_PHYSICS
from mpq_cli.envs.worm import N_STICKS, WormEnv

from .worm_reference import ReferenceWorm

pytestmark = pytest.mark.skipif(not BATCH_PHYSICS, reason="pymunk without batch FORCE/TORQUE")


@pytest.fixture
def fresh_check(monkeypatch):
    """The first-use check made anew in this test (and its verdict put back after)."""
    monkeypatch.setattr(worm, "_checked", False)
    monkeypatch.setattr(worm, "_problem", None)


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


@pytest.mark.parametrize("name", ["default", "two_cycles_seven_substeps", "other_worm",
                                  "int_fields"])
def test_the_pymunk_api_path_is_the_python_step(name):
    fast, ref = WormEnv(**CONFIGS[name]), ReferenceWorm(**CONFIGS[name])
    fast._compiled = False  # as when the check at first use fails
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


def test_the_check_at_first_use_passes_here(fresh_check, caplog):
    with caplog.at_level(logging.WARNING, logger="mpq_cli.envs.worm"):
        assert worm.compiled_physics_problem() is None
        env = WormEnv()
        env.reset(seed=0)
        env.step(7)
    assert env._compiled and env._loop is not None
    assert caplog.records == []


def test_the_header_reader_reads_a_known_array_through_the_offsets():
    array = physics._ffi.gc(physics._cp.pmFloatArrayNew(9), physics._cp.pmFloatArrayFree)
    array.num = 6
    assert float_array_header(physics.address(array), physics.FLOAT_ARRAY_FIELDS) == \
        (6, array.max, physics.address(array.arr))


def _falls_back_with_one_warning(caplog, reason_part):
    """Two worms step through pymunk's API, as the reference does, after one warning line."""
    ref = ReferenceWorm()
    with caplog.at_level(logging.WARNING, logger="mpq_cli.envs.worm"):
        envs = [WormEnv(), WormEnv(mirror=True)]
        assert_same_result(envs[0].reset(seed=4), ref.reset(seed=4))
        envs[1].reset(seed=4)
        for action in actions(4, 30):
            assert_same_result(envs[0].step(action), ref.step(action))
            envs[1].step(action)
    assert all(not env._compiled and env._loop is None for env in envs)
    lines = [r.getMessage() for r in caplog.records if r.name == "mpq_cli.envs.worm"]
    assert len(lines) == 1 and "\n" not in lines[0], lines  # one line, for every worm
    assert caplog.records[0].levelno == logging.WARNING
    assert "compiled sub-steps off" in lines[0] and reason_part in lines[0], lines[0]


@pytest.mark.parametrize("wrong", [[4, 0, 8], [0, 4, 0], [0, 8, 4]])
def test_a_wrong_array_offset_falls_back_and_says_so(fresh_check, monkeypatch, caplog, wrong):
    monkeypatch.setattr(physics, "FLOAT_ARRAY_FIELDS", np.array(wrong, dtype=np.int64))
    _falls_back_with_one_warning(caplog, "pmFloatArray field offsets")


def test_an_offset_outside_the_struct_is_never_read(fresh_check, monkeypatch, caplog):
    monkeypatch.setattr(physics, "FLOAT_ARRAY_FIELDS", np.array([0, 4, 4096], dtype=np.int64))
    monkeypatch.setattr(physics, "float_array_header", None)  # would fail if called
    _falls_back_with_one_warning(caplog, "out of its")


def test_another_field_packing_falls_back(fresh_check, monkeypatch, caplog):
    monkeypatch.setattr(physics, "STATE_FIELDS", 5)  # as if pymunk packed five floats a body
    _falls_back_with_one_warning(caplog, "packs the body fields otherwise")


def test_a_compiled_loop_that_differs_from_the_api_falls_back(fresh_check, monkeypatch,
                                                              caplog):
    # every layout check passes, but the loop gets the spin's drag wrong: the comparison of
    # a few sub-steps both ways catches it
    real = worm.worm_cycles

    def off(handles, bodies, motors, layout, targets, cycles, dt, tracking, kpar, kperp,
            kang):
        real(handles, bodies, motors, layout, targets, cycles, dt, tracking, kpar, kperp,
             kang * 1.5)

    monkeypatch.setattr(worm, "worm_cycles", off)
    _falls_back_with_one_warning(caplog, "differ from pymunk's API")


def test_private_pointers_are_checked_for_their_c_types():
    body = worm.pymunk.Body(1.0, 1.0)
    assert physics.pointer(body, "_body", "cpBody *") is body._body
    with pytest.raises(physics.LayoutError, match="Body._body is not a cpSpace"):
        physics.pointer(body, "_body", "cpSpace *")
    with pytest.raises(physics.LayoutError, match="Body._gone is not a cpBody"):
        physics.pointer(body, "_gone", "cpBody *")


def test_a_threaded_space_is_not_stepped_compiled(monkeypatch, caplog):
    space = worm.pymunk.Space(threaded=True)
    with pytest.raises(physics.LayoutError, match="cpHastySpaceStep"):
        physics.BatchLoop(space, [], [])
    # a worm whose own space the loop refuses (the check at first use having passed) steps
    # through pymunk's API, with one warning
    assert worm.compiled_physics_problem() is None
    refuse = physics.BatchLoop

    def refusing(space, sticks, motors):
        refuse(worm.pymunk.Space(threaded=True), sticks, motors)

    monkeypatch.setattr(worm, "BatchLoop", refusing)
    env, ref = WormEnv(), ReferenceWorm()
    assert_same_result(env.reset(seed=5), ref.reset(seed=5))
    with caplog.at_level(logging.WARNING, logger="mpq_cli.envs.worm"):
        for action in actions(5, 10):
            assert_same_result(env.step(action), ref.step(action))
    assert not env._compiled and env._loop is None
    assert [r.getMessage() for r in caplog.records] == [
        "worm: compiled sub-steps off for this worm (a threaded Space steps with "
        "cpHastySpaceStep)"]


def test_the_kernel_raises_on_counts_it_does_not_expect():
    env = WormEnv()
    env.reset(seed=0)
    env.step(3)
    loop = env._loop
    assert loop is not None
    n = env.config.substeps_per_cycle
    with pytest.raises(ValueError, match="one motor between"):
        worm.worm_cycles(loop.handles, loop.bodies, loop.motors[:2], loop.layout,
                         env._cycle_target_array(3, n), 1, 0.05, 1.0, 5.0, 10.0, 1.0)
    # five bodies for arrays made for four: pymunk's C code grows the read array (its own
    # memory), and the drag, which would not fit the write array, is never written
    bodies = np.concatenate([loop.bodies, loop.bodies[:1]])
    motors = np.concatenate([loop.motors, loop.motors[:1]])
    with pytest.raises(RuntimeError, match="the drag array is too small"):
        worm.worm_cycles(loop.handles, bodies, motors, loop.layout,
                         np.zeros((n + 2, 4)), 1, 0.05, 1.0, 5.0, 10.0, 1.0)
    state, forces = loop.arrays
    assert state.num == STATE_FIELDS * 5 <= state.max
    assert forces.max == FORCE_FIELDS * N_STICKS


def test_the_loops_arrays_are_pymunks_and_read_as_the_api_reads():
    env = WormEnv()
    env.reset(seed=0)
    env.step(7)
    loop = env._loop
    assert loop is not None
    state, forces = loop.arrays
    assert state.num == STATE_FIELDS * N_STICKS  # the read iterator's cursor
    assert forces.num == FORCE_FIELDS * N_STICKS  # the write iterator's
    # the read array holds each stick's state as of its last sub-step's start
    before = np.frombuffer(physics._ffi.buffer(state.arr, 8 * state.num)).copy()
    ref = ReferenceWorm()
    ref.reset(seed=0)
    n = ref.config.substeps_per_cycle
    targets = ref._cycle_targets(7, n)
    for k in range(n - 1):
        ref._substep(ref.config.cycle_period / n, targets[k + 1], targets[k + 2])
    read = [(b.angle, *b.velocity, b.angular_velocity) for b in ref._sticks]
    assert _bits(before) == _bits(read)


def _summary(tmp_path: Path, name: str, *flags: str) -> dict:
    out = tmp_path / name
    env = dict(os.environ, PYTHONPATH=str(Path(worm.__file__).resolve().parents[2]))
    subprocess.run([sys.executable, *flags, "-m", "mpq_cli.cli", "run", "env=worm",
                    "approx=moving", "seed=1", "agent.experiences=400",
                    "protocol.eval_every=200", "logger=off", f"hydra.run.dir={out}"],
                   check=True, env=env, capture_output=True, timeout=600)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("wall_time_s", "started", "finished"):
        summary.pop(key)
    summary["overrides"] = [o for o in summary["overrides"] if not o.startswith("hydra.run")]
    return summary


@pytest.mark.slow  # a new interpreter without asserts; .ci/run runs the slow tests
def test_python_dash_O_runs_the_worm_as_a_normal_run(tmp_path):
    # no check of a runtime condition is an assert, which python -O would drop
    assert _summary(tmp_path, "O", "-O") == _summary(tmp_path, "plain")


def test_with_numba_off_the_worm_steps_through_pymunks_api(tmp_path):
    # NUMBA_DISABLE_JIT=1 (benchmarks/README.md): the C calls cannot run as Python, so the
    # check at first use fails, says so, and the same arithmetic runs as Python, the same bits
    code = ("from mpq_cli.envs.worm import WormEnv\n"
            "env = WormEnv(); env.reset(seed=2)\n"
            "print([env.step(a)[1].hex() for a in (5, 5, 40, 71, 0)], env._compiled)\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1",
               PYTHONPATH=str(Path(worm.__file__).resolve().parents[2]))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True, timeout=300)
    fast = WormEnv()
    fast.reset(seed=2)
    assert out.stdout.strip() == f"{[fast.step(a)[1].hex() for a in (5, 5, 40, 71, 0)]} False"
    assert fast._compiled
    warnings = [line for line in out.stderr.splitlines() if "compiled sub-steps off" in line]
    assert len(warnings) == 1 and "not usable in pure-python" in warnings[0]
