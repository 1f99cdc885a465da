"""A short history of stamped poses, to look the pose up at any recent time (tf2's idea, in SE(2)).

Peers run in separate processes, so a range reading, the pose it was taken from and the
moment a command is computed are three different times, tens of milliseconds apart (more
under load, or with a simulator running many times real time). A robot spinning at 2 rad/s
turns 0.1 rad in 50 ms: readings placed on "the latest pose" smear, and commands computed
for a stale heading point the wrong way. `PoseHistory.at(t)` gives the pose *at t*:
interpolated between the two poses around it, or carried forward from the newest one with
its body twist (a circular arc) for at most `max_extrapolation` seconds.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, relative, se2_log, wrap_angle
from omnizen.stack.core.kinematics import integrate_twist


class PoseHistory:
    """Stamped (x, y, yaw) samples with body twists, kept for `horizon` seconds."""

    def __init__(self, horizon: float = 2.0, max_extrapolation: float = 0.5) -> None:
        if not (horizon > 0 and max_extrapolation >= 0):
            raise ValueError("PoseHistory: horizon must be > 0 and max_extrapolation >= 0")
        self.horizon = horizon
        self.max_extrapolation = max_extrapolation
        self._stamps: deque[float] = deque()
        self._poses: deque[FloatArray] = deque()
        self._twists: deque[FloatArray] = deque()

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def latest_stamp(self) -> float:
        return self._stamps[-1] if self._stamps else -math.inf

    def latest(self) -> FloatArray | None:
        return self._poses[-1].copy() if self._poses else None

    def clear(self) -> None:
        self._stamps.clear()
        self._poses.clear()
        self._twists.clear()

    def add(self, stamp: float, pose: npt.ArrayLike, twist_body: npt.ArrayLike | None = None) -> None:
        """Append a sample. A stamp older than the newest (a reset clock) starts afresh.

        Without `twist_body` the twist is the one that leads from the previous sample here.
        """
        if self._stamps and stamp < self._stamps[-1]:
            self.clear()
        pose = np.asarray(pose, dtype=np.float64).copy()
        if twist_body is None:
            twist = np.zeros(3)
            if self._stamps and stamp > self._stamps[-1]:
                twist = se2_log(relative(self._poses[-1], pose)) / (stamp - self._stamps[-1])
        else:
            twist = np.asarray(twist_body, dtype=np.float64).copy()
        self._stamps.append(float(stamp))
        self._poses.append(pose)
        self._twists.append(twist)
        while self._stamps[-1] - self._stamps[0] > self.horizon:
            self._stamps.popleft()
            self._poses.popleft()
            self._twists.popleft()

    def add_message(self, msg: Any) -> None:
        """An Odometry (with its body twist) or a PoseEstimate (twist from the last two)."""
        twist = getattr(msg, "twist", None)
        self.add(msg.header.stamp, msg.pose, None if twist is None else np.asarray(twist))

    def at(self, t: float) -> FloatArray | None:
        """The pose at time `t`; None when empty or `t` is older than the oldest sample."""
        stamps = self._stamps
        if not stamps or t < stamps[0]:
            return None
        if t >= stamps[-1]:
            dt = min(t - stamps[-1], self.max_extrapolation)
            if dt <= 0.0:
                return self._poses[-1].copy()
            return np.asarray(integrate_twist(self._poses[-1], self._twists[-1], dt), dtype=np.float64)
        i = bisect.bisect_right(stamps, t)  # stamps[i-1] <= t < stamps[i]
        t0, t1 = stamps[i - 1], stamps[i]
        a, b = self._poses[i - 1], self._poses[i]
        s = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        out = a + s * (b - a)
        out[2] = wrap_angle(float(a[2]) + s * float(wrap_angle(float(b[2] - a[2]))))
        return out


class PoseFeed:
    """A node's view of one pose topic: the history, and whether the stream is still alive.

    `add_message(msg, received)` is the subscription callback's body; `alive(now)` says
    whether samples keep arriving within `timeout` (node clock); `at(stamp)` places a
    reading taken at `stamp`.
    """

    def __init__(self, timeout: float, horizon: float = 2.0, max_extrapolation: float = 0.25) -> None:
        self.timeout = timeout
        self.history = PoseHistory(horizon, max_extrapolation)
        self.received = -math.inf  # node-clock time of the newest sample

    def add_message(self, msg: Any, received: float) -> None:
        self.history.add_message(msg)
        self.received = received

    @property
    def stamp(self) -> float:
        """Stamp of the newest pose: the data time a command computed now is based on."""
        return self.history.latest_stamp

    def alive(self, now: float) -> bool:
        return len(self.history) > 0 and 0.0 <= now - self.received <= self.timeout

    def latest(self) -> FloatArray | None:
        return self.history.latest()

    def at(self, stamp: float) -> FloatArray | None:
        return self.history.at(stamp)
