"""The worm's physics reference: ``WormEnv`` with its sub-step written in plain Python
through pymunk's public attributes, as it was before the sub-steps were compiled. The
package holds one copy of the sub-step's arithmetic (``_worm_kernels.substep_commands``);
this is the copy the tests hold it to, to the bit."""

from __future__ import annotations

import math

import numpy as np
import pymunk

from mpq_cli.envs.worm import N_STICKS, WormEnv, heading_bin

_set_force = pymunk.Body.force.fset
_set_torque = pymunk.Body.torque.fset
_set_rate = pymunk.SimpleMotor.rate.fset


class ReferenceWorm(WormEnv):
    """``WormEnv`` written the plain way: the Python sub-step and step loop the compiled
    ones replaced, drag coefficients and muscle targets recomputed from the config (none of
    the env's caches), and measurements that each read the bodies themselves."""

    def _substep(self, dt, then, after):
        c = self.config
        L = c.stick_length
        kpar, kperp = c.c_parallel * L, c.c_perpendicular * L
        kang = c.c_perpendicular * L ** 3 / 12.0
        sticks = self._sticks
        angles = [body.angle for body in sticks]
        spins = [body.angular_velocity for body in sticks]
        k = self.config.muscle_tracking
        for i, motor in enumerate(self._motors):
            ends_at = angles[i + 1] - angles[i] + (spins[i + 1] - spins[i]) * dt
            _set_rate(motor, (after[i] - then[i] + k * (then[i] - ends_at)) / dt)
        for body, angle, spin in zip(sticks, angles, spins, strict=True):
            ca, sa = math.cos(angle), math.sin(angle)
            vx, vy = body.velocity
            vpar = vx * ca + vy * sa
            vperp = -vx * sa + vy * ca
            fpar, fperp = -kpar * vpar, -kperp * vperp
            _set_force(body, (fpar * ca - fperp * sa, fpar * sa + fperp * ca))
            _set_torque(body, -kang * spin)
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
        targets = [self._muscle_targets(action, k / n) for k in range(n + 2)]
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
