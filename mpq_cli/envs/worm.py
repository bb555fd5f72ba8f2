"""The swimming worm (thesis 4.3): four sticks joined by three muscles, swimming in water.

The thesis simulated the worm in Framsticks; here it is a planar pymunk model seen from
above, with resistive-force-theory drag in place of Framsticks' water. ``WormEnv`` is the
gymnasium environment; ``best_fixed_gaits`` is the exhaustive search over fixed gaits that a
learned policy is held to (README "Protocols", docs/decisions.md D23). The physics
sub-steps run as one compiled loop that calls pymunk's C library (``_worm_kernels``), through
the bridge into pymunk's internals (``_worm_physics``, the only module that reads them); its
arithmetic, ``substep_commands``, is also what the sub-step through pymunk's Python API
(``WormEnv._substep``) runs. ``compiled_physics_problem`` checks at the first step that what
the compiled loop assumes about pymunk holds; if not, one warning, and the API path.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from mpq_cli.constraints import Constraint, FieldError, Interval, check
from mpq_cli.domain import Dim, Domain
from mpq_cli.envs._config import with_overrides
from mpq_cli.envs._worm_kernels import FORCE_FIELDS, substep_commands, worm_cycles
from mpq_cli.envs._worm_physics import (
    BATCH_PHYSICS,
    BatchLoop,
    LayoutError,
    static_problem,
)

N_STICKS = 4
N_MUSCLES = 3
N_BINS = 10
BIN_WIDTH_DEG = 360.0 / N_BINS
N_ACTIONS = 75

MUSCLE_RANGES_DEG: tuple[tuple[float, float], ...] = ((-120.0, 120.0), (-90.0, 90.0),
                                                      (-40.0, 40.0))
"""The three muscles' ranges (thesis 4.3.1), head muscle first."""
D_RANGES_DEG: tuple[tuple[float, float], ...] = ((-30.0, 120.0), (-120.0, 120.0),
                                                 (-120.0, 30.0))
"""Muscle 1's range for D = 0, 1, 2 (thesis 4.3.1)."""


_POSITIVE = Interval(float, 0, closed="neither")


@dataclass
class WormConfig:
    """Constants of the worm, the water and the task. Every field is also a ``WormEnv``
    keyword argument. Units: length in stick lengths' units (m), time in s, mass in kg."""

    offset: float = 0.0
    """Target direction at reset (degrees, counter-clockwise from +x): 0 = +x, 180 = -x."""
    offset_rate: float = 0.0
    """Change of the target direction per step (degrees/step), for the circle task."""
    lateral_penalty: float = 0.33
    """The 0.33 in reward = dx - 0.33 |dy| (thesis 4.3.1)."""
    cycles_per_step: int = 1
    """Gait cycles per learning step (the thesis: one)."""
    substeps_per_cycle: int = 40
    """Physics sub-steps per gait cycle (dt = cycle_period / substeps_per_cycle)."""
    cycle_period: float = 2.0
    """Duration of one gait cycle (s)."""
    stick_length: float = 1.0
    """Length of each of the four sticks (m)."""
    stick_mass: float = 1.0
    """Mass of each stick (kg); the moment of inertia is that of a thin rod, m L^2 / 12."""
    c_parallel: float = 5.0
    """Drag per unit length against velocity along a stick (N s / m^2)."""
    c_perpendicular: float = 10.0
    """Drag per unit length against velocity across a stick (N s / m^2); twice c_parallel,
    the slender-body ratio of resistive-force theory. Also sets the angular drag."""
    muscle_tracking: float = 1.0
    """Fraction of a joint's angle error (at the start of a sub-step) its servo removes
    within the sub-step, on top of following the target's motion (1 = dead-beat)."""
    muscle_max_torque: float = 1.0e3
    """Strength of a muscle: the largest torque its servo may apply (N m)."""
    solver_iterations: int = 10
    """pymunk constraint-solver iterations per sub-step."""
    mirror: bool = False
    """Negate every muscle angle: the mirror image of each gait (swims with dy negated)."""
    render_size: int = 400
    """Side of the square ``rgb_array`` image (pixels)."""
    render_scale: float = 50.0
    """Pixels per metre in the rendered image (centred on the worm's centre of mass)."""

    constraints: ClassVar[dict[str, Constraint]] = {
        "offset": Interval(float), "offset_rate": Interval(float),
        "lateral_penalty": Interval(float), "cycles_per_step": Interval(int, 1),
        "substeps_per_cycle": Interval(int, 1), "cycle_period": _POSITIVE,
        "stick_length": _POSITIVE, "stick_mass": _POSITIVE, "c_parallel": _POSITIVE,
        "c_perpendicular": _POSITIVE, "muscle_tracking": Interval(float, 0, 1),
        "muscle_max_torque": _POSITIVE, "solver_iterations": Interval(int, 1),
        "render_size": Interval(int, 1), "render_scale": _POSITIVE}

    def __post_init__(self) -> None:
        check(self)
        if not self.c_parallel <= self.c_perpendicular:
            raise FieldError("c_perpendicular", f"must be >= c_parallel ({self.c_parallel:g}), "
                                                f"got {self.c_perpendicular:g}")

    def unread(self) -> dict[str, str]:
        """The settings ``mpq run`` leaves unread: it never renders the worm (its logs and
        the report draw the trajectories from the logged positions)."""
        return {f"env.{k}": "read only by WormEnv.render(), which mpq run never calls"
                for k in ("render_size", "render_scale")}


# pymunk's property setters, called directly on the physics loop's path (see _substep);
# pymunk types the properties as overloads, so mypy does not see their fset
_set_force = pymunk.Body.force.fset  # type: ignore[attr-defined]
_set_torque = pymunk.Body.torque.fset  # type: ignore[attr-defined]
_set_rate = pymunk.SimpleMotor.rate.fset  # type: ignore[attr-defined]

_log = logging.getLogger(__name__)
_problem: str | None = None
_checked = False


def _dynamic_problem() -> str | None:
    """Two fresh worms, one stepped by ``worm_cycles`` and one by the pymunk-API sub-step:
    None if every body and motor ends the same to the bit."""
    config = WormConfig(substeps_per_cycle=8, cycle_period=0.4, cycles_per_step=2)
    worms = []
    for compiled in (True, False):
        env = WormEnv(config=config)
        env.reset(options={"heading": 25.0})
        for action in (37, 61):
            if compiled:
                env._compiled_cycles(action)
            else:
                env._api_cycles(action)
        worms.append(env)

    def reading(env: WormEnv) -> bytes:
        values = [v for b in env._sticks for v in (*b.position, b.angle, *b.velocity,
                                                   b.angular_velocity, *b.force, b.torque)]
        values += [m.rate for m in env._motors]
        return np.array(values, dtype=np.float64).tobytes()
    if reading(worms[0]) != reading(worms[1]):
        return "the compiled sub-steps differ from pymunk's API"
    return None


def compiled_physics_problem() -> str | None:
    """Why the worm's sub-steps cannot run compiled in this process (None: they can).

    Checked once, at the first compiled step: pymunk's batch iterators, the C functions'
    types, the batch packing of the fields, the ``pmFloatArray`` offsets (read back from a
    known array), then a few sub-steps both ways on fresh worms, compared to the bit.
    When a check fails, one warning says so and every worm runs the pymunk-API sub-step."""
    global _problem, _checked
    if not _checked:
        _checked = True
        try:
            _problem = static_problem() or _dynamic_problem()
        except LayoutError as exc:
            _problem = str(exc)
        except Exception as exc:  # e.g. a count worm_cycles checks, a struct cffi lacks
            _problem = f"{type(exc).__name__}: {exc}"
        if _problem is not None:
            _log.warning("worm: compiled sub-steps off (%s); using pymunk's Python API",
                         _problem)
    return _problem


def decode_action(action: int) -> tuple[int, int, int]:
    """``D*25 + phase1*5 + phase2`` -> (D, phase1, phase2)."""
    a = int(action)
    if not 0 <= a < N_ACTIONS:
        raise ValueError(f"action {action} outside 0..{N_ACTIONS - 1}")
    return a // 25, (a // 5) % 5, a % 5


def encode_action(d: int, phase1: int, phase2: int) -> int:
    return int(d) * 25 + int(phase1) * 5 + int(phase2)


def heading_bin(relative_deg: float) -> int:
    """Bin of a heading relative to the target, as thesis 4.3.1 numbers them: bin k holds
    (-180 + 36k, -144 + 36k] degrees, counter-clockwise (bin 4 = (-36, 0], bin 5 = (0, 36],
    bin 9 = (144, 180], facing away)."""
    r = relative_deg % 360.0
    if r > 180.0:
        r -= 360.0  # now in (-180, 180]
    return min(max(math.ceil((r + 180.0) / BIN_WIDTH_DEG) - 1, 0), N_BINS - 1)


def _triangle(u: float) -> float:
    """Triangle wave of period 1 in [-1, 1]: 0 at u = 0 rising to 1 at 1/4, 0 at 1/2, -1 at
    3/4."""
    return 1.0 - 4.0 * abs((u + 0.25) % 1.0 - 0.5)


class WormEnv(gym.Env):
    """
    ## Description

    The WORM of the thesis (section 4.3): four sticks of length 1 joined end to end by three
    muscles, seen from above, swimming in water. Framsticks is replaced by a planar pymunk
    model: each stick is a rigid body, consecutive sticks share a pivot joint, and each
    joint is driven along its muscle's target angle by a servo: a ``pymunk.SimpleMotor``
    whose rate, reset every sub-step, is the target's angular speed plus
    ``muscle_tracking`` times the angle error per sub-step, with its torque capped at
    ``muscle_max_torque``. There is no gravity in the plane. Water is
    resistive-force-theory drag applied to every stick at every physics sub-step: with
    ``t`` the stick's unit direction and ``n`` its normal, a stick of length L moving at
    ``v`` with angular velocity ``w`` feels

        F = -L (c_parallel (v.t) t + c_perpendicular (v.n) n),
        torque = -c_perpendicular w L^3 / 12

    (the torque is the across-stick drag integrated along the rotating rod). Drag across a
    slender body is about twice that along it (``c_perpendicular = 2 c_parallel``, 10 and
    5 N s/m^2 by default); that anisotropy is what turns undulation into thrust. Stick 0 is
    the head; muscle 1 joins sticks 0 and 1.

    ## Action Space

    ``Discrete(75)``: ``action = D*25 + phase1*5 + phase2`` (thesis 4.3.1). Over one gait
    cycle each muscle sweeps its range once as a triangle wave, starting at the middle of
    its range and rising: muscle 1 with phase 0, muscle 2 delayed by phase1/5 of a cycle,
    muscle 3 by phase2/5. Ranges are (-90, 90) and (-40, 40) degrees for muscles 2 and 3;
    D = 0, 1, 2 sets muscle 1's range to [-30, 120], [-120, 120], [-120, 30] degrees.
    ``mirror=True`` negates every muscle angle (the mirror-image gait).

    ## Observation Space

    ``Discrete(10)``: the worm's heading relative to the target direction, in 10 bins of
    36 degrees. The heading is the direction from the tail end of stick 3 to the head end
    of stick 0. As in thesis 4.3.1, bin k holds relative headings in
    (-180 + 36k, -144 + 36k] degrees, counting counter-clockwise: bins 4 and 5 lie either
    side of the target ((-36, 0] and (0, 36]), bin 9 is facing away ((144, 180]).

    ## Rewards

    With the centre of mass measured in the target frame (x along the target direction at
    the start of the step, y 90 degrees counter-clockwise from it), the reward of a step is
    ``dx - lateral_penalty |dy|`` (thesis: ``dx - 0.33 |dy|``).

    ## Steps, tasks and termination

    One step runs ``cycles_per_step`` full gait cycles (default 1) of
    ``substeps_per_cycle`` physics sub-steps each (default 40, dt = 2 s / 40 = 0.05 s;
    results change by about 0.01 per cycle against 400 sub-steps). Tasks:
    ``offset=0`` swim towards +x, ``offset=180`` towards -x (the worm must turn round), and
    the circle: ``offset_rate`` degrees added to the target direction after every step.
    The worm never terminates (``terminated`` and ``truncated`` are always False); episode
    length is left to a ``TimeLimit`` wrapper.

    ## Starting State

    ``reset`` puts the worm straight, centre of mass at the origin, at rest, with heading
    uniform in [-180, 180) degrees drawn from ``self.np_random`` or given as
    ``options={"heading": degrees}`` (world frame).

    ## Info and rendering

    ``info`` holds ``x``, ``y`` (centre of mass, world frame), ``dx``, ``dy`` (last step, in
    the target frame), ``heading_deg`` (world frame), ``relative_heading_deg`` and
    ``offset`` (the target direction the next step is scored in). ``self.trajectory``
    lists, from reset on, the (5, 2) array of the sticks' end points (head first) after
    each step. ``render_mode="rgb_array"`` draws the sticks, the head (blue dot) and the
    past positions (mid-points of head and tail ends) with numpy.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: WormConfig | None = None,
                 **overrides: Any) -> None:
        self.config = with_overrides(config if config is not None else WormConfig(), overrides,
                                     "WormEnv")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} not in {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = spaces.Discrete(N_BINS)
        self.trajectory: list[np.ndarray] = []
        self._space: pymunk.Space | None = None
        self._sticks: list[pymunk.Body] = []
        self._motors: list[pymunk.SimpleMotor] = []
        self._drag = (0.0, 0.0, 0.0)
        self._commands = (np.empty(N_MUSCLES), np.empty(FORCE_FIELDS * N_STICKS))
        # the sub-steps run compiled (worm_cycles) unless pymunk lacks the batch fields, the
        # check at first use fails (compiled_physics_problem) or a subclass rewrote the
        # pymunk-API sub-step
        self._compiled = BATCH_PHYSICS and type(self)._substep is WormEnv._substep
        self._loop: BatchLoop | None = None  # made at the first step after a reset
        # muscle targets of each gait over one cycle, made once per (gait, sub-steps, config),
        # as lists (for subclasses) and as arrays for the sub-steps
        self._targets: dict[tuple[int, int], list[list[float]]] = {}
        self._target_arrays: dict[tuple[int, int], np.ndarray] = {}
        self._targets_config = self.config
        self._offset = self.config.offset
        self._last = (0.0, 0.0)

    # ---------------------------------------------------------------- physics set-up
    def _build(self, heading_deg: float) -> None:
        c = self.config
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = c.solver_iterations
        L = c.stick_length
        h = math.radians(heading_deg)
        ux, uy = math.cos(h), math.sin(h)
        sticks = []
        for i in range(N_STICKS):
            body = pymunk.Body(c.stick_mass, c.stick_mass * L * L / 12.0)
            s = (1.5 - i) * L  # centre of stick i along the heading, head (i = 0) in front
            body.position = (s * ux, s * uy)
            body.angle = h
            sticks.append(body)
            space.add(body)
        motors = []
        for i in range(N_MUSCLES):
            a, b = sticks[i], sticks[i + 1]
            pivot = pymunk.PivotJoint(a, b, (-L / 2, 0.0), (L / 2, 0.0))
            # SimpleMotor(b, a, rate) holds b.w - a.w = rate: the joint angle's speed
            motor = pymunk.SimpleMotor(b, a, 0.0)
            motor.max_force = c.muscle_max_torque
            space.add(pivot, motor)
            motors.append(motor)
        self._space, self._sticks, self._motors = space, sticks, motors
        self._loop = None
        self._commands = (np.empty(N_MUSCLES), np.empty(FORCE_FIELDS * N_STICKS))
        # resistive-force coefficients of a stick: along it, across it, and of its spin
        self._drag = (c.c_parallel * L, c.c_perpendicular * L,
                      c.c_perpendicular * L ** 3 / 12.0)
        self._t = 0.0

    def _muscle_targets(self, action: int, u: float) -> list[float]:
        """Target angles (rad) of the three muscles at cycle fraction u."""
        d, p1, p2 = decode_action(action)
        ranges = (D_RANGES_DEG[d],) + MUSCLE_RANGES_DEG[1:]
        sign = -1.0 if self.config.mirror else 1.0
        out = []
        for (lo, hi), phase in zip(ranges, (0, p1, p2), strict=True):
            mid, amp = math.radians((lo + hi) / 2), math.radians((hi - lo) / 2)
            out.append(sign * (mid + amp * _triangle(u - phase / 5.0)))
        return out

    def _cycle_targets(self, action: int, n: int) -> list[list[float]]:
        """``_muscle_targets`` at cycle fractions ``k / n`` for ``k = 0 .. n + 1``."""
        if self._targets_config is not self.config:
            self._targets, self._target_arrays = {}, {}
            self._targets_config = self.config
        targets = self._targets.get((action, n))
        if targets is None:
            targets = [self._muscle_targets(action, k / n) for k in range(n + 2)]
            self._targets[(action, n)] = targets
        return targets

    def _cycle_target_array(self, action: int, n: int) -> np.ndarray:
        """``_cycle_targets`` as an ``(n + 2, 3)`` float64 array (the same floats)."""
        targets = self._cycle_targets(action, n)  # first: it drops stale caches
        array = self._target_arrays.get((action, n))
        if array is None:
            array = np.array(targets, dtype=np.float64)
            self._target_arrays[(action, n)] = array
        return array

    def _cycles(self, action: int) -> None:
        """Run ``cycles_per_step`` gait cycles of gait ``action``: compiled
        (``_compiled_cycles``, about 12 times faster) unless the check at first use failed or
        a subclass rewrote the sub-step, else through pymunk's API (``_api_cycles``). The two
        make the same calls of pymunk's C library with the same floats."""
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        if self._compiled and compiled_physics_problem() is not None:
            self._compiled = False
        if self._compiled and (self._loop is None or self._loop.space is not self._space):
            try:
                self._loop = BatchLoop(self._space, self._sticks, self._motors)
            except LayoutError as exc:  # this worm's space only (the check's passed)
                _log.warning("worm: compiled sub-steps off for this worm (%s)", exc)
                self._compiled = False
        if self._compiled:
            self._compiled_cycles(action)
        else:
            self._api_cycles(action)

    def _compiled_cycles(self, action: int) -> None:
        """The gait cycles of ``_cycles`` as one ``worm_cycles`` call."""
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        c = self.config
        n = c.substeps_per_cycle
        loop = self._loop
        if loop is None or loop.space is not self._space:
            loop = self._loop = BatchLoop(self._space, self._sticks, self._motors)
        kpar, kperp, kang = self._drag
        # float(): an int from a caller would compile another signature (exact: the
        # pymunk-API sub-step turns it into the same float)
        worm_cycles(loop.handles, loop.bodies, loop.motors, loop.layout,
                    self._cycle_target_array(action, n), int(c.cycles_per_step),
                    float(c.cycle_period / n), float(c.muscle_tracking), float(kpar),
                    float(kperp), float(kang))

    def _api_cycles(self, action: int) -> None:
        """The gait cycles of ``_cycles``, one ``_substep`` call a sub-step."""
        c = self.config
        n = c.substeps_per_cycle
        dt = c.cycle_period / n
        targets = self._cycle_target_array(action, n)
        for _ in range(c.cycles_per_step):
            for k in range(n):
                self._substep(dt, targets[k + 1], targets[k + 2])

    def _substep(self, dt: float, then: np.ndarray, after: np.ndarray) -> None:
        """One physics sub-step of length dt through pymunk's API, with the muscles due at
        targets ``then`` at its end and ``after`` one sub-step later: the sticks' state read
        through pymunk's properties, the motor rates and drag from ``substep_commands`` (the
        arithmetic ``worm_cycles`` runs), written through pymunk's property setters (called
        directly: pymunk's typing mixin adds a ``__setattr__`` call to each write)."""
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        sticks = self._sticks
        state: list[float] = []
        for body in sticks:
            velocity = body.velocity
            state += (body.angle, velocity.x, velocity.y, body.angular_velocity)
        kpar, kperp, kang = self._drag
        rates, forces = self._commands
        substep_commands(np.array(state), np.asarray(then), np.asarray(after), float(dt),
                         float(self.config.muscle_tracking), float(kpar), float(kperp),
                         float(kang), rates, forces)
        for motor, rate in zip(self._motors, rates.tolist(), strict=True):
            _set_rate(motor, rate)
        f = forces.tolist()
        for b, body in enumerate(sticks):
            _set_force(body, (f[FORCE_FIELDS * b], f[FORCE_FIELDS * b + 1]))
            _set_torque(body, f[FORCE_FIELDS * b + 2])
        self._space.step(dt)

    # ---------------------------------------------------------------- measurements
    def points(self) -> np.ndarray:
        """The sticks' end points, head end first: a (5, 2) array (m, world frame)."""
        return self._points(*self._pose())

    def centre_of_mass(self) -> tuple[float, float]:
        xs, ys = self._centres()
        return sum(xs) / N_STICKS, sum(ys) / N_STICKS

    def heading_deg(self) -> float:
        """Direction from the tail to the head, degrees in [-180, 180) (world frame)."""
        return _heading(self.points())

    def _centres(self) -> tuple[list[float], list[float]]:
        """x and y of the sticks' centres, head first."""
        positions = [body.position for body in self._sticks]
        return [p.x for p in positions], [p.y for p in positions]

    def _pose(self) -> tuple[list[float], list[float], list[float]]:
        """``_centres`` and the sticks' angles."""
        return *self._centres(), [body.angle for body in self._sticks]

    def _points(self, xs: list[float], ys: list[float], angles: list[float]) -> np.ndarray:
        """``points`` of the pose ``_pose`` read."""
        half = self.config.stick_length / 2
        pts = [(x + half * math.cos(a), y + half * math.sin(a))
               for x, y, a in zip(xs, ys, angles, strict=True)]
        pts.append((xs[-1] - half * math.cos(angles[-1]), ys[-1] - half * math.sin(angles[-1])))
        return np.array(pts, dtype=np.float64)

    def _observe(self, pose: tuple[list[float], list[float], list[float]], dx: float,
                 dy: float) -> tuple[int, dict[str, float]]:
        """The observation and ``info`` of the worm in ``pose`` (``_pose``'s reading of it
        now), ``dx`` and ``dy`` the last step's; appends its points to ``trajectory``. One
        reading serves all (points, centre of mass and heading used to read the bodies
        seven times a step: a third of the step's time once the sub-steps were compiled)."""
        xs, ys, angles = pose
        points = self._points(xs, ys, angles)
        self.trajectory.append(points)
        heading = _heading(points)
        relative = _wrap(heading - self._offset)
        info = {"x": sum(xs) / N_STICKS, "y": sum(ys) / N_STICKS, "dx": dx, "dy": dy,
                "heading_deg": heading, "relative_heading_deg": relative,
                "offset": float(self._offset)}
        return heading_bin(relative), info

    # ---------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: int | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[int, dict[str, float]]:
        super().reset(seed=seed)
        options = dict(options or {})
        if "heading" in options:
            heading = float(options["heading"])
        else:
            heading = float(self.np_random.uniform(-180.0, 180.0))
        self._offset = self.config.offset
        self._build(heading)
        self.trajectory = []
        return self._observe(self._pose(), 0.0, 0.0)

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, float]]:
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        action = int(action)
        decode_action(action)
        c = self.config
        x0, y0 = self.centre_of_mass()
        self._cycles(action)
        pose = self._pose()
        x1, y1 = sum(pose[0]) / N_STICKS, sum(pose[1]) / N_STICKS
        t = math.radians(self._offset)
        ct, st = math.cos(t), math.sin(t)
        dx = (x1 - x0) * ct + (y1 - y0) * st
        dy = -(x1 - x0) * st + (y1 - y0) * ct
        reward = dx - c.lateral_penalty * abs(dy)
        self._offset = self._offset + c.offset_rate
        obs, info = self._observe(pose, dx, dy)
        return obs, float(reward), False, False, info

    def __getstate__(self) -> dict[str, Any]:
        # the compiled loop's cffi objects do not pickle; the next step makes them anew
        state = self.__dict__.copy()
        state["_loop"] = None
        return state

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._space is None:
            raise RuntimeError("call reset() before render()")
        c = self.config
        size = c.render_size
        img = np.empty((size, size, 3), dtype=np.uint8)
        img[:] = (200, 225, 255)  # water
        cx, cy = self.centre_of_mass()

        def to_px(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            col = np.round((xy[:, 0] - cx) * c.render_scale + size / 2).astype(int)
            row = np.round(size / 2 - (xy[:, 1] - cy) * c.render_scale).astype(int)
            return row, col

        def stamp(xy: np.ndarray, radius: int, colour: tuple[int, int, int]) -> None:
            row, col = to_px(xy)
            for dr in range(-radius, radius + 1):
                for dc in range(-radius, radius + 1):
                    if dr * dr + dc * dc > radius * radius:
                        continue
                    r, q = row + dr, col + dc
                    ok = (r >= 0) & (r < size) & (q >= 0) & (q < size)
                    img[r[ok], q[ok]] = colour

        if len(self.trajectory) > 1:  # past centres of mass, approximated by the mean point
            trail = np.array([p[[0, -1]].mean(axis=0) for p in self.trajectory])
            stamp(trail, 1, (120, 120, 160))
        pts = self.points()
        s = np.linspace(0.0, 1.0, max(2, int(c.stick_length * c.render_scale)))[:, None]
        body = np.concatenate([a + s * (b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)])
        stamp(body, 2, (200, 60, 30))
        stamp(pts[:1], 5, (0, 0, 255))  # the head
        return img


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _heading(points: np.ndarray) -> float:
    """``WormEnv.heading_deg`` of the worm with end points ``points``."""
    dx, dy = points[0] - points[-1]
    return _wrap(math.degrees(math.atan2(dy, dx)))


def best_fixed_gaits(env_kwargs: Mapping[str, Any] | None = None, cycles: int = 4,
                     headings: Iterable[float] | None = None) -> dict[int, tuple[int, float]]:
    """The best fixed gait per heading bin, by exhaustive search over the 75 actions.

    For each start heading (degrees relative to the target direction; default the centres
    of the 10 bins, -162, -126, ..., 162) and each action, a straight worm starts with that
    heading and swims ``cycles`` steps with the action fixed; its speed is the mean reward
    per step. Speeds are averaged over the start headings that fall into the same bin.
    Returns ``{bin: (best action, its speed)}`` for every bin with a start heading.

    A reset to a given heading draws nothing at random, so the search is a function of its
    arguments: its answer is kept in this process for each set of them (up to
    ``_BEST_KEPT``), and every run of a sweep's worker on the same worm reuses it. (The search
    takes 0.5-1 s, as long as a short run's learning; the final evaluation of every worm run
    with a reference made it.)
    """
    kwargs = dict(env_kwargs or {})
    heads = (list(headings) if headings is not None
             else [BIN_WIDTH_DEG * k - 162.0 for k in range(N_BINS)])
    key = repr((sorted(kwargs.items()), int(cycles), [float(h) for h in heads]))
    found = _BEST.get(key)
    if found is None:
        found = _search_fixed_gaits(kwargs, int(cycles), heads)
        if len(_BEST) >= _BEST_KEPT:
            _BEST.clear()
        _BEST[key] = found
    return dict(found)


_BEST: dict[str, dict[int, tuple[int, float]]] = {}
_BEST_KEPT = 32


def _search_fixed_gaits(kwargs: dict[str, Any], cycles: int,
                        heads: list[float]) -> dict[int, tuple[int, float]]:
    """:func:`best_fixed_gaits`'s search itself."""
    env = WormEnv(**kwargs)
    totals: dict[int, np.ndarray] = {}
    counts: dict[int, int] = {}
    for rel in heads:
        b = heading_bin(rel)
        speeds = np.zeros(N_ACTIONS)
        for action in range(N_ACTIONS):
            env.reset(options={"heading": env.config.offset + rel})
            speeds[action] = np.mean([env.step(action)[1] for _ in range(cycles)])
        totals[b] = totals.get(b, np.zeros(N_ACTIONS)) + speeds
        counts[b] = counts.get(b, 0) + 1
    out = {}
    for b in sorted(totals):
        mean = totals[b] / counts[b]
        best = int(np.argmax(mean))
        out[b] = (best, float(mean[best]))
    return out


def make_worm(config: WormConfig) -> tuple[WormEnv, Domain]:
    """The worm ``config`` describes and the learners' domain: the heading bin, then the gait
    code (categorical: unordered codes)."""
    return WormEnv(config=config), Domain([Dim("heading_bin", 0, N_BINS - 1, 1)],
                                          [Dim("gait", 0, N_ACTIONS - 1, 1, categorical=True)])
