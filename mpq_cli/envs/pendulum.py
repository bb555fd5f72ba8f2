"""The inverted pendulum on a cart (thesis 4.2), as Lagoudakis and Parr simulated it
("Least-Squares Policy Iteration", JMLR 2003, section 9.1). Pure dynamics and an RK4
integrator on scalar floats, compiled with numba (the integrator is most of a pendulum
run's time: 10 sub-steps of 4 stages per step), and the gymnasium environment around them.
The thesis's three experiments are configs in ``EXPERIMENTS``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from numba import njit

from mpq_cli._compile_notice import announce_compiles
from mpq_cli.constraints import Constraint, FieldError, Interval, Options, check
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs._config import with_overrides

announce_compiles()  # one line on stderr if numba compiles this module's kernels

#: Forces (N) of the three actions, before noise: left, none, right.
ACTIONS_N: tuple[float, float, float] = (-50.0, 0.0, 50.0)
_FORCES = np.array(ACTIONS_N)
#: Reward of a step that ends in failure; every other step earns 0 (thesis 4.2.1).
FAILURE_REWARD = -1.0

#: Bound (rad/s) of the observation Box's velocity coordinate (never below the config's
#: velocity range). The pole never gets near it before it fails; see ``PendulumEnv``.
OBS_VELOCITY_BOUND = 50.0


#: The thesis's experiments (4.2.3): the learner's ranges and the failure angle of each. The
#: thesis text lost experiment 1's ("big") angle range; [-pi/2, pi/2] is our choice
#: (docs/decisions.md D20).
EXPERIMENTS: dict[str, dict[str, Any]] = {
    "big": dict(
        angle_range=(-math.pi / 2, math.pi / 2), velocity_range=(-5.0, 5.0),
        failure_angle=math.pi / 3,
    ),
    "medium": dict(
        angle_range=(-1.0, 1.0), velocity_range=(-3.0, 3.0), failure_angle=math.pi / 3.4
    ),
    "small": dict(
        angle_range=(-0.6, 0.6), velocity_range=(-3.0, 3.0), failure_angle=math.pi / 6
    ),
}

#: Reset draws angle (rad) and angular velocity (rad/s) uniformly in +-START_RANGE unless it
#: is given a state (the protocol gives every start: ``protocol.start_range``).
START_RANGE = 0.2


@dataclass
class PendulumConfig:
    """Constants of the pendulum and the learner's grid over it (``env=pendulum``); every
    field is also a ``PendulumEnv`` keyword argument. The three fields that default to None
    take the ``preset``'s values (:meth:`physics`)."""

    preset: str = "big"
    """The thesis experiment, "big", "medium" or "small" (``EXPERIMENTS``): the angle and
    velocity ranges and the failure angle of thesis 4.2.3, where those fields are None."""
    angle_range: tuple[float, float] | None = None
    """The learner's angle domain [low, high] (rad); 0 is upright. Not enforced by the
    dynamics. None: the preset's."""
    velocity_range: tuple[float, float] | None = None
    """The learner's angular-velocity domain [low, high] (rad/s). Not enforced by the
    dynamics. None: the preset's."""
    failure_angle: float | None = None
    """The episode ends with reward -1 once |angle| exceeds this (rad). None: the preset's."""
    angle_bins: int = 100
    """The learner's grid: steps over the angle range (resolution = range / bins)."""
    velocity_bins: int = 100
    """The learner's grid: steps over the velocity range."""
    noise: float = 10.0
    """Half-width (N) of the uniform noise added to the action's force, drawn once a step."""
    dt: float = 0.1
    """Simulated time of one environment step (s); the force is held over it."""
    substeps: int = 10
    """RK4 sub-steps per environment step: max error per step < 1e-6 against 1000."""
    gravity: float = 9.8
    """g (m/s^2)."""
    mass_pole: float = 2.0
    """m, mass of the pole (kg)."""
    mass_cart: float = 8.0
    """M, mass of the cart (kg)."""
    length: float = 0.5
    """l, length of the pole (m), as in Lagoudakis and Parr's equation."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "preset": Options(tuple(EXPERIMENTS)),
        "failure_angle": Interval(float, 0, closed="neither", none=True),
        "angle_bins": Interval(int, 1), "velocity_bins": Interval(int, 1),
        "noise": Interval(float, 0), "dt": Interval(float, 0, closed="neither"),
        "substeps": Interval(int, 1), "gravity": Interval(float),
        "mass_pole": Interval(float, 0, closed="neither"),
        "mass_cart": Interval(float, 0, closed="neither"),
        "length": Interval(float, 0, closed="neither")}

    def __post_init__(self) -> None:
        for name in ("angle_range", "velocity_range"):
            pair = getattr(self, name)
            if pair is not None:  # accept lists (e.g. from YAML) but store tuples of floats
                pair = tuple(float(x) for x in pair)
                if len(pair) != 2:
                    raise FieldError(name, f"must be a (low, high) pair, got {pair}")
                setattr(self, name, pair)
        check(self)

    def physics(self) -> PendulumConfig:
        """This config with the preset's values in the fields left None."""
        filled = {k: v for k, v in EXPERIMENTS[self.preset].items() if getattr(self, k) is None}
        return replace(self, **filled) if filled else self


@njit(cache=True)
def _accel(th: float, om: float, u: float, g: float, ml: float, a: float,
           l43: float) -> float:
    """Angular acceleration; ``ml = m*l``, ``a = 1/(m+M)``, ``l43 = 4l/3`` precomputed."""
    c = math.cos(th)
    return (g * math.sin(th) - a * ml * om * om * math.sin(2.0 * th) / 2.0 - a * c * u) / (
        l43 - a * ml * c * c
    )


@njit(cache=True)
def rk4_kernel(th: float, om: float, u: float, h: float, substeps: int, g: float, ml: float,
               a: float, l43: float) -> tuple[float, float]:
    """``substeps`` RK4 steps of length ``h``; the same IEEE operations, in the same order,
    as the plain-Python integrator it replaced (bit-identical results, tested). Compiled
    callers (the greedy evaluation episode) call it too."""
    h2 = h / 2.0
    for _ in range(substeps):
        k1t, k1w = om, _accel(th, om, u, g, ml, a, l43)
        k2t = om + h2 * k1w
        k2w = _accel(th + h2 * k1t, k2t, u, g, ml, a, l43)
        k3t = om + h2 * k2w
        k3w = _accel(th + h2 * k2t, k3t, u, g, ml, a, l43)
        k4t = om + h * k3w
        k4w = _accel(th + h * k3t, k4t, u, g, ml, a, l43)
        th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
        om += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    return th, om


@njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one coordinate (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(cache=True)
def _random_steps_kernel(rng, th, om, obs, noise, forces, failure, restart, box, h, substeps,
                         g, ml, a, l43, S, A, S2, T):  # pragma: no cover - compiled
    """``PendulumEnv.random_steps`` on its arrays; the state after the last step."""
    lo_th, hi_th, lo_om, hi_om = box[0], box[1], box[2], box[3]
    o_th, o_om = obs[0], obs[1]
    for i in range(A.shape[0]):
        S[i, 0] = o_th
        S[i, 1] = o_om
        act = rng.integers(0, 3)
        A[i] = act
        f = forces[act]
        if noise.shape[0] > 0:
            f += noise[i]
        th, om = rk4_kernel(th, om, f, h, substeps, g, ml, a, l43)
        o_th, o_om = _clip(th, lo_th, hi_th), _clip(om, lo_om, hi_om)
        S2[i, 0] = o_th
        S2[i, 1] = o_om
        if abs(th) > failure:
            T[i] = True
            th = rng.uniform(-restart, restart)
            om = rng.uniform(-restart, restart)
            o_th, o_om = _clip(th, lo_th, hi_th), _clip(om, lo_om, hi_om)
    return th, om


def dynamics(state: tuple[float, float], u: float,
             params: PendulumConfig) -> tuple[float, float]:
    """Time derivative ``(theta_dot, theta_ddot)`` of ``state = (theta, theta_dot)`` under a
    force ``u`` (N) on the cart (Lagoudakis and Parr 2003, 9.1):

        theta_ddot = [g sin(th) - a m l th_dot^2 sin(2 th)/2 - a cos(th) u]
                     / [4l/3 - a m l cos^2(th)],   a = 1/(m + M).

    Sign convention: a positive force accelerates the angle negatively (near upright).
    """
    a = 1.0 / (params.mass_pole + params.mass_cart)
    th, om = float(state[0]), float(state[1])
    return om, float(_accel(th, om, float(u), params.gravity, params.mass_pole * params.length,
                            a, 4.0 * params.length / 3.0))


def _rk4_args(dt: float, substeps: int,
              params: PendulumConfig) -> tuple[float, int, float, float, float, float]:
    """``rk4_kernel``'s arguments after the state and the force: sub-step length, sub-steps and the
    constants ``g``, ``m*l``, ``1/(m+M)`` and ``4l/3``."""
    m = float(params.mass_pole)
    return (dt / substeps, int(substeps), float(params.gravity), m * params.length,
            1.0 / (m + params.mass_cart), 4.0 * params.length / 3.0)


def rk4_step(state: tuple[float, float], u: float, dt: float, substeps: int,
             params: PendulumConfig) -> tuple[float, float]:
    """The state after ``dt`` seconds under the constant force ``u``: ``substeps`` classic
    Runge-Kutta 4 steps of ``dynamics``."""
    th, om = rk4_kernel(float(state[0]), float(state[1]), float(u),
                        *_rk4_args(dt, substeps, params))
    return float(th), float(om)


class PendulumEnv(gymnasium.Env):
    """
    ## Description

    An inverted pendulum on a cart (thesis 4.2), with the dynamics, masses and forces of
    Lagoudakis and Parr ("Least-Squares Policy Iteration", JMLR 2003, section 9.1): pole
    m = 2 kg, cart M = 8 kg, length l = 0.5 m, g = 9.8 m/s^2. Each step holds one force
    on the cart for dt = 0.1 s, integrated by RK4 with ``substeps`` sub-steps
    (``dynamics``, ``rk4_step``). The cart's position is not modelled.

    ## Action Space

    ``Discrete(3)``: 0 pushes -50 N, 1 no force, 2 pushes +50 N; uniform noise in
    ``[-noise, noise]`` N (default 10) is added, drawn once per step and held over it.
    A positive force tilts the pole toward negative angles (the ``-a cos(th) u`` term).

    ## Observation Space

    ``Box(2,)`` float64: ``[angle (rad, 0 upright), angular velocity (rad/s)]``, the true
    state. The Box is ``[-pi, pi] x [-V, V]`` with ``V = max(50, |velocity_range|)``; the
    pole fails (|angle| > failure_angle) long before leaving it. Should a state set via
    ``reset(options=...)`` lie outside, only the returned observation is clipped. The
    learner's domain is ``angle_range`` x ``velocity_range`` (attributes), not the Box.

    ## Rewards

    -1 on the step that takes |angle| beyond ``failure_angle``, else 0.

    ## Starting State

    Angle and angular velocity uniform in ``[-start_range, start_range]`` (default
    ``START_RANGE``, 0.2), or ``options={"state": [angle, velocity]}``.

    ## Episode End

    Terminated when |angle| > ``failure_angle``. Never truncated here (register with
    ``max_episode_steps`` for a cap).

    ## Arguments

    Any ``PendulumConfig`` field as a keyword (``preset``, ``noise``, ``angle_range``,
    ``velocity_range``, ``failure_angle``, ``dt``, ``substeps``, ``gravity``,
    ``mass_pole``, ``mass_cart``, ``length``, ...); ``experiment="big" | "medium" |
    "small"`` applies ``EXPERIMENTS`` first; or a whole ``config=``. ``start_range`` sets
    the reset's range. ``config`` holds the values in use (:meth:`PendulumConfig.physics`).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: PendulumConfig | None = None, experiment: str | None = None,
                 render_mode: str | None = None, start_range: float = START_RANGE,
                 **overrides: Any) -> None:
        cfg = config if config is not None else PendulumConfig()
        if experiment is not None:
            if experiment not in EXPERIMENTS:
                raise ValueError(f"unknown experiment {experiment!r}; one of {list(EXPERIMENTS)}")
            cfg = replace(cfg, **EXPERIMENTS[experiment])
        cfg = with_overrides(cfg, overrides, "PendulumEnv").physics()
        self.config = cfg
        self.start_range = float(start_range)
        self.render_mode = render_mode
        assert cfg.angle_range is not None and cfg.velocity_range is not None
        assert cfg.failure_angle is not None  # physics() filled them in
        self.angle_range: tuple[float, float] = cfg.angle_range
        self.velocity_range: tuple[float, float] = cfg.velocity_range
        self.failure_angle: float = cfg.failure_angle
        v = max(OBS_VELOCITY_BOUND, *(abs(x) for x in self.velocity_range))
        self.observation_space = spaces.Box(
            low=np.array([-math.pi, -v]), high=np.array([math.pi, v]), dtype=np.float64
        )
        self.action_space = spaces.Discrete(3)
        self.state: tuple[float, float] = (0.0, 0.0)
        # read once, not on every step (a greedy evaluation makes tens of thousands): the
        # integrator's arguments, as rk4_step makes them, and the Box's bounds
        self._rk4_args = _rk4_args(cfg.dt, cfg.substeps, cfg)
        self._noise = float(cfg.noise)
        self._box = (-math.pi, math.pi, -v, v)

    def _obs(self) -> np.ndarray:
        obs = np.array(self.state, dtype=np.float64)
        angle, velocity = self.state
        lo_angle, hi_angle, lo_velocity, hi_velocity = self._box
        if not (lo_angle <= angle <= hi_angle and lo_velocity <= velocity <= hi_velocity):
            box = self.observation_space
            assert isinstance(box, spaces.Box)
            obs = np.clip(obs, box.low, box.high)
        return obs

    def observation(self) -> np.ndarray:
        """The observation of the current state (as ``reset`` and ``step`` return it)."""
        return self._obs()

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and options.get("state") is not None:
            angle, velocity = options["state"]
            self.state = (float(angle), float(velocity))
        else:
            r = self.start_range
            angle, velocity = self.np_random.uniform(-r, r, size=2)
            self.state = (float(angle), float(velocity))
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        force = ACTIONS_N[int(action)]
        noise = self._noise
        if noise > 0.0:
            force += float(self.np_random.uniform(-noise, noise))
        th, om = rk4_kernel(self.state[0], self.state[1], force, *self._rk4_args)
        self.state = (float(th), float(om))
        terminated = abs(self.state[0]) > self.failure_angle
        reward = FAILURE_REWARD if terminated else 0.0
        return self._obs(), reward, terminated, False, {"force": force}

    def random_steps(self, rng: np.random.Generator, n: int, restart_range: float,
                     obs: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``n`` steps from the current state, whose observation is ``obs``, each with the
        action ``int(rng.integers(3))``, and after each failure a ``reset`` to the state
        ``rng.uniform(-restart_range, restart_range, size=2)``: what a step-by-step loop
        does, compiled (a Python ``step`` costs about 10 µs, most of a random-action run of
        millions). The same states, draws from ``rng`` and from this environment's own
        generator, in the same order, bit for bit (numba's ``Generator`` methods make
        numpy's streams; tested). Returns the observations before and after each step, the
        actions, the rewards ``step`` gives them and which steps failed."""
        n = int(n)
        S, S2 = np.empty((n, 2)), np.empty((n, 2))
        A = np.empty(n, dtype=np.int64)
        T = np.zeros(n, dtype=np.bool_)
        # the noise of every step, as n calls of step draw it (one double each, nothing else)
        noise = (self.np_random.uniform(-self._noise, self._noise, size=n)
                 if self._noise > 0.0 else np.empty(0))
        th, om = _random_steps_kernel(
            rng, self.state[0], self.state[1], np.asarray(obs, dtype=np.float64), noise,
            _FORCES, self.failure_angle, float(restart_range), np.array(self._box),
            *self._rk4_args, S, A, S2, T)
        self.state = (float(th), float(om))
        return S, A, np.where(T, FAILURE_REWARD, 0.0), S2, T

    def integrator_args(self) -> tuple[float, int, float, float, float, float]:
        """``rk4_kernel``'s arguments after the state and the force, as ``step`` passes them."""
        return self._rk4_args

    def config_dict(self) -> dict[str, Any]:
        """The config as a plain dict (for logs)."""
        return asdict(self.config)


def pendulum_domain(env_config: PendulumConfig, angle_bins: int | None = None,
                    velocity_bins: int | None = None) -> Domain:
    """The approximator's domain for a pendulum: angle over ``angle_range`` and angular
    velocity over ``velocity_range``, each split into a whole number of ``*_bins`` steps
    (resolution = range / bins; None: the config's), and the action index 0..2."""
    cfg = env_config.physics()
    angle_bins = cfg.angle_bins if angle_bins is None else angle_bins
    velocity_bins = cfg.velocity_bins if velocity_bins is None else velocity_bins
    for name, bins in (("angle_bins", angle_bins), ("velocity_bins", velocity_bins)):
        if bins < 1:
            raise FieldError(name, f"must be >= 1, got {bins}")
    assert cfg.angle_range is not None and cfg.velocity_range is not None
    alo, ahi = cfg.angle_range
    vlo, vhi = cfg.velocity_range
    return Domain(
        [Dim("angle", alo, ahi, (ahi - alo) / angle_bins),
         Dim("velocity", vlo, vhi, (vhi - vlo) / velocity_bins)],
        [Dim("action", 0, 2, 1)],
    )


def make_pendulum(config: PendulumConfig) -> tuple[PendulumEnv, Domain]:
    """The pendulum ``config`` describes and the learner's grid over it."""
    env = PendulumEnv(config=config)
    return env, pendulum_domain(env.config)
