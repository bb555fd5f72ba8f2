"""The pendulum environment: gymnasium API, seeding, physics signs, integrator accuracy and
the thesis's experiment configs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mpq_cli.envs.pendulum import (
    ACTIONS_N,
    EXPERIMENTS,
    PendulumConfig,
    PendulumEnv,
    dynamics,
    rk4_step,
)

NONE, LEFT, RIGHT = 1, 0, 2


def test_check_env_passes():
    check_env(PendulumEnv(), skip_render_check=True)


def test_actions_are_minus_zero_plus_fifty_newtons():
    assert ACTIONS_N == (-50.0, 0.0, 50.0)
    env = PendulumEnv(noise=0.0)
    env.reset(seed=0, options={"state": [0.0, 0.0]})
    assert [env.step(a)[4]["force"] for a in (LEFT, NONE, RIGHT)] == [-50.0, 0.0, 50.0]


def test_noise_is_bounded_and_varies():
    env = PendulumEnv(noise=10.0)
    env.reset(seed=3, options={"state": [0.0, 0.0]})
    forces = [env.step(NONE)[4]["force"] for _ in range(3)]
    env.reset(seed=3, options={"state": [0.0, 0.0]})
    forces += [env.step(NONE)[4]["force"] for _ in range(200)]
    assert all(-10.0 <= f <= 10.0 for f in forces)
    assert len(set(forces)) > 100


def run(env: PendulumEnv, seed: int, actions: list[int]) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, _, terminated, _, _ = env.step(a)
        out.append(obs)
        if terminated:
            obs, _ = env.reset()
            out.append(obs)
    return out


def test_same_seed_same_trajectory_with_noise():
    actions = [i % 3 for i in range(300)]
    a = run(PendulumEnv(noise=10.0), 7, actions)
    b = run(PendulumEnv(noise=10.0), 7, actions)
    c = run(PendulumEnv(noise=10.0), 8, actions)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=False))


def test_reset_from_options_and_start_range():
    env = PendulumEnv()
    obs, _ = env.reset(seed=0, options={"state": [0.1, -0.3]})
    assert obs.tolist() == [0.1, -0.3]
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        assert np.all(np.abs(obs) <= 0.2)


def test_upright_at_rest_stays_upright():
    env = PendulumEnv(noise=0.0)
    env.reset(seed=0, options={"state": [0.0, 0.0]})
    for _ in range(3000):
        obs, reward, terminated, truncated, _ = env.step(NONE)
        assert obs.tolist() == [0.0, 0.0]
        assert (reward, terminated, truncated) == (0.0, False, False)


def test_small_positive_tilt_falls_positive_and_fails():
    env = PendulumEnv(noise=0.0)
    env.reset(seed=0, options={"state": [0.01, 0.0]})
    angles, reward, terminated = [0.01], 0.0, False
    for _ in range(200):
        obs, reward, terminated, _, _ = env.step(NONE)
        angles.append(obs[0])
        if terminated:
            break
    assert terminated and reward == -1.0
    assert np.all(np.diff(angles) > 0)
    assert angles[-1] > math.pi / 3 and angles[-2] <= math.pi / 3


def test_positive_push_from_upright_moves_angle_negative():
    # theta_ddot has the term -a cos(theta) u: at theta = 0, u = +50 N accelerates it negatively
    assert dynamics((0.0, 0.0), 50.0, PendulumConfig())[1] < 0
    env = PendulumEnv(noise=0.0)
    env.reset(seed=0, options={"state": [0.0, 0.0]})
    obs, *_ = env.step(RIGHT)
    assert obs[0] < 0 and obs[1] < 0
    env.reset(seed=0, options={"state": [0.0, 0.0]})
    obs, *_ = env.step(LEFT)
    assert obs[0] > 0 and obs[1] > 0


def test_dynamics_matches_the_equation():
    p = PendulumConfig()
    th, om, u = 0.4, -1.3, 17.0
    a = 1.0 / (2.0 + 8.0)
    want = (9.8 * math.sin(th) - a * 2.0 * 0.5 * om**2 * math.sin(2 * th) / 2 - a * math.cos(th) * u
            ) / (4 * 0.5 / 3 - a * 2.0 * 0.5 * math.cos(th) ** 2)
    assert dynamics((th, om), u, p) == pytest.approx((om, want), rel=1e-12)


def test_rk4_error_per_step_below_1e_6():
    p = PendulumConfig()
    worst = 0.0
    for th in np.linspace(-math.pi / 2, math.pi / 2, 9):
        for om in np.linspace(-5, 5, 7):
            for u in (-60.0, -50.0, -10.0, 0.0, 10.0, 50.0, 60.0):
                got = rk4_step((th, om), u, p.dt, p.substeps, p)
                ref = rk4_step((th, om), u, p.dt, 1000, p)
                worst = max(worst, abs(got[0] - ref[0]), abs(got[1] - ref[1]))
    assert worst < 1e-6
    # and the check can fail: one sub-step is far less accurate
    one = rk4_step((1.0, 5.0), 50.0, p.dt, 1, p)
    ref = rk4_step((1.0, 5.0), 50.0, p.dt, 1000, p)
    assert max(abs(one[0] - ref[0]), abs(one[1] - ref[1])) > 1e-6


def _python_rk4(th: float, om: float, u: float, p: PendulumConfig) -> tuple[float, float]:
    # the integrator as plain Python floats, written out here: the compiled one must match it
    # to the bit, so that runs (and their logged experiences) do not depend on the compiler
    m, ml = p.mass_pole, p.mass_pole * p.length
    a, l43 = 1.0 / (m + p.mass_cart), 4.0 * p.length / 3.0

    def acc(t: float, w: float) -> float:
        c = math.cos(t)
        return (p.gravity * math.sin(t) - a * ml * w * w * math.sin(2.0 * t) / 2.0
                - a * c * u) / (l43 - a * ml * c * c)

    h = p.dt / p.substeps
    h2 = h / 2.0
    for _ in range(p.substeps):
        k1t, k1w = om, acc(th, om)
        k2t = om + h2 * k1w
        k2w = acc(th + h2 * k1t, k2t)
        k3t = om + h2 * k2w
        k3w = acc(th + h2 * k2t, k3t)
        k4t = om + h * k3w
        k4w = acc(th + h * k3t, k4t)
        th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
        om += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    return th, om


def test_compiled_rk4_is_bit_identical_to_plain_python():
    p = PendulumConfig()
    rng = np.random.default_rng(0)
    for th, om, u in rng.uniform((-1.6, -6.0, -60.0), (1.6, 6.0, 60.0), size=(5000, 3)):
        assert rk4_step((th, om), u, p.dt, p.substeps, p) == _python_rk4(th, om, u, p)
    # and the check can fail: a perturbed force is not equal
    assert rk4_step((0.3, 1.0), 10.0, p.dt, p.substeps, p) != _python_rk4(0.3, 1.0, 10.0 + 1e-12, p)


def test_experiment_configs():
    assert set(EXPERIMENTS) == {"big", "medium", "small"}
    want = {
        "big": ((-math.pi / 2, math.pi / 2), (-5.0, 5.0), math.pi / 3),
        "medium": ((-1.0, 1.0), (-3.0, 3.0), math.pi / 3.4),
        "small": ((-0.6, 0.6), (-3.0, 3.0), math.pi / 6),
    }
    for name, (angles, velocities, failure) in want.items():
        env = PendulumEnv(experiment=name)
        assert env.angle_range == angles
        assert env.velocity_range == velocities
        assert env.failure_angle == failure
        assert PendulumEnv(**EXPERIMENTS[name]).config == env.config
        # the failure angle is the one the env terminates at
        env.reset(seed=0, options={"state": [failure + 1e-3, 0.0]})
        assert env.step(NONE)[2]
        env.reset(seed=0, options={"state": [failure - 0.05, -1.0]})
        assert not env.step(NONE)[2]


def test_default_is_big_experiment_and_kwargs_override():
    assert PendulumEnv().config == PendulumEnv(experiment="big").config
    env = PendulumEnv(experiment="small", noise=0.0, failure_angle=0.3)
    assert env.config.noise == 0.0 and env.failure_angle == 0.3
    with pytest.raises(TypeError):
        PendulumEnv(bogus=1)
    with pytest.raises(ValueError):
        PendulumEnv(experiment="huge")


def test_observation_box_holds_the_state_until_failure():
    env = PendulumEnv()
    env.reset(seed=0)
    for i in range(5000):
        obs, _, terminated, _, _ = env.step(i % 3 if i % 50 < 25 else RIGHT)
        assert env.observation_space.contains(obs)
        assert obs.tolist() == list(env.state)
        if terminated:
            env.reset()


@pytest.mark.parametrize("overrides", [{}, dict(preset="small", noise=3.5, substeps=7),
                                       dict(gravity=10, mass_pole=1, length=2, dt=0.05)])
def test_step_is_rk4_step_on_the_noisy_force(overrides):
    # step() reads its constants once at construction; it must still make exactly the call
    # rk4_step makes, on the force plus the noise drawn from np_random, and clip like _obs
    env = PendulumEnv(**overrides)
    env.reset(seed=5, options={"state": [0.05, -0.3]})
    twin = np.random.default_rng(5)
    rng = np.random.default_rng(11)
    cfg = env.config
    for _ in range(200):
        before = env.state
        action = int(rng.integers(3))
        obs, reward, terminated, _, info = env.step(action)
        force = ACTIONS_N[action] + (float(twin.uniform(-cfg.noise, cfg.noise))
                                     if cfg.noise > 0 else 0.0)
        expected = rk4_step(before, force, cfg.dt, cfg.substeps, cfg)
        assert env.state == expected and info["force"] == force
        assert np.array_equal(obs, np.clip(np.array(expected), env.observation_space.low,
                                           env.observation_space.high))
        assert terminated == (abs(expected[0]) > env.failure_angle)
        if terminated:
            env.reset(options={"state": [float(rng.uniform(-0.1, 0.1)), 0.0]})


@pytest.mark.parametrize("overrides", [{}, {"noise": 0.0}, {"experiment": "small"},
                                       {"angle_range": (-0.05, 0.05)}])
def test_random_steps_are_a_step_by_step_loop(overrides):
    # bit for bit: the states, actions, failures and both generators after; failures come
    # every few steps here, so restarts land inside the blocks and at their ends
    runs = []
    for compiled in (True, False):
        env = PendulumEnv(**overrides)
        env.reset(seed=11)
        rng = np.random.default_rng(5)
        s, _ = env.reset(options={"state": [0.3, -0.1]})
        out = []
        for n in (1, 7, 100, 2000):
            if compiled:
                S, A, R, S2, T = env.random_steps(rng, n, 0.2, s)
                s = env.observation() if T[-1] else S2[-1]
                out.append((S.tolist(), A.tolist(), R.tolist(), S2.tolist(), T.tolist()))
                continue
            rows = []
            for _ in range(n):
                a = int(rng.integers(3))
                s2, reward, failed, _, _ = env.step(a)
                rows.append((s.tolist(), a, reward, s2.tolist(), failed))
                assert reward == (-1.0 if failed else 0.0)
                s = env.reset(options={"state": rng.uniform(-0.2, 0.2, size=2).tolist()})[0] \
                    if failed else s2
            out.append(tuple(list(c) for c in zip(*rows, strict=True)))
        runs.append((out, s.tolist(), env.state, rng.bit_generator.state,
                     env.np_random.bit_generator.state))
    assert runs[0] == runs[1]
    assert sum(sum(o[4]) for o in runs[0][0]) > 100  # many failures
