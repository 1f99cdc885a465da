"""Velocity and acceleration limits for body-twist commands.

Every behaviour ends its control step with a `TwistLimiter`: the planar speed, the turn rate,
the planar acceleration (as a vector, so a change of direction is limited too, and measured
in the world frame, so spinning alone is no acceleration) and the angular acceleration are
bounded, and, when the robot's kinematics are given, the twist is
scaled down as a whole so that no wheel exceeds its speed limit (direction kept).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param


class Twist(NamedTuple):
    """A body-frame velocity: vx, vy (m/s), wz (rad/s)."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    @property
    def speed(self) -> float:
        """Planar speed |(vx, vy)| (m/s)."""
        return math.hypot(self.vx, self.vy)


STOP = Twist(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TwistLimits:
    """Bounds on a body twist. Accelerations apply to the change between two commands."""

    max_speed: float = param(0.3, "m/s, planar speed limit (|v|)")
    max_wz: float = param(1.2, "rad/s, turn rate limit")
    max_accel: float = param(0.6, "m/s², planar (vector norm of dv/dt)")
    max_alpha: float = param(3.0, "rad/s², turn acceleration limit")

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_wz", "max_accel", "max_alpha"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"limits: {name} = {value!r}: expected a positive finite number")

    def stopping_distance(self, speed: float) -> float:
        """Distance (m) needed to stop from `speed` at max_accel."""
        return speed * speed / (2.0 * self.max_accel)

    def speed_for_distance(self, distance: float) -> float:
        """Highest speed (m/s) from which the robot still stops within `distance` (m)."""
        return math.sqrt(2.0 * self.max_accel * max(distance, 0.0))


class TwistLimiter:
    """Stateful limiter: remembers the last output so it can bound accelerations."""

    def __init__(self, limits: TwistLimits, kinematics: OmniKinematics | None = None) -> None:
        """`kinematics` with a max_wheel_speed adds the wheel-speed bound (None: skip it)."""
        self.limits = limits
        self.kinematics = kinematics
        self._last = STOP

    @property
    def last(self) -> Twist:
        """The last limited command (the robot's commanded velocity now)."""
        return self._last

    def reset(self, twist: Twist = STOP) -> None:
        """Forget the past, e.g. after a stop or when the robot is known to stand still."""
        self._last = twist

    def saturate(self, cmd: Twist) -> Twist:
        """Apply the velocity bounds only (speed, turn rate, wheel speeds)."""
        lim = self.limits
        vx, vy, wz = cmd
        speed = math.hypot(vx, vy)
        if speed > lim.max_speed:
            vx, vy = vx * lim.max_speed / speed, vy * lim.max_speed / speed
        wz = min(max(wz, -lim.max_wz), lim.max_wz)
        if self.kinematics is not None:
            wheels = self.kinematics.inverse_body(np.array([vx, vy, wz]))
            _, scale = self.kinematics.saturate(wheels)
            s = float(scale)
            vx, vy, wz = vx * s, vy * s, wz * s
        return Twist(vx, vy, wz)

    def __call__(self, cmd: Twist, dt: float) -> Twist:
        """The command closest to `cmd` reachable from the last one within `dt` seconds."""
        target = self.saturate(cmd)
        lim, last = self.limits, self._last
        dt = max(dt, 0.0)
        # The last velocity seen from the body as it is now: a body spinning under a constant
        # world-frame velocity is not accelerating, however its body-frame command turns.
        c, s = math.cos(last.wz * dt), math.sin(last.wz * dt)
        last = Twist(c * last.vx + s * last.vy, -s * last.vx + c * last.vy, last.wz)
        dvx, dvy = target.vx - last.vx, target.vy - last.vy
        dv = math.hypot(dvx, dvy)
        step = lim.max_accel * dt
        if dv > step:
            dvx, dvy = dvx * step / dv, dvy * step / dv
        dw = target.wz - last.wz
        wstep = lim.max_alpha * dt
        dw = min(max(dw, -wstep), wstep)
        out = Twist(last.vx + dvx, last.vy + dvy, last.wz + dw)
        self._last = out
        return out
