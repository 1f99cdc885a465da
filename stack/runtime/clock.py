"""The node clock: simulation time when the simulator drives it, wall time otherwise.

Every timer, timeout and filter of a node reads `Clock.now()`, so a node behaves the same at
any simulator speed-up. With sim time, the clock stands still until the first `clock`
message arrives, and moves only when the simulator says so.
"""

from __future__ import annotations

import math
import threading
import time


class Clock:
    """One time source per node (thread-safe)."""

    def __init__(self, use_sim_time: bool = False) -> None:
        self.use_sim_time = use_sim_time
        self._sim_time = 0.0
        self._started = not use_sim_time
        self._changed = threading.Condition()

    def now(self) -> float:
        """Seconds: sim time, or wall time since the epoch."""
        if self.use_sim_time:
            return self._sim_time
        return time.time()

    @property
    def started(self) -> bool:
        """False while a sim-time clock has not received its first tick."""
        return self._started

    def set_sim_time(self, t: float) -> None:
        """Advance sim time (from a `clock` message or the simulator itself). Never goes back."""
        with self._changed:
            if t > self._sim_time or not self._started:
                self._sim_time = max(t, self._sim_time)
                self._started = True
                self._changed.notify_all()

    def reset_sim_time(self, t: float = 0.0) -> None:
        """Jump back (a simulator reset); timers re-arm from the new time."""
        with self._changed:
            self._sim_time = t
            self._changed.notify_all()

    def wall_seconds_until(self, t: float) -> float | None:
        """How long to wait in wall time for clock time `t`; None if unknowable (sim time)."""
        if self.use_sim_time:
            return None
        return max(0.0, t - time.time())


class DataRate:
    """Decides which samples of a stream to act on so that actions run at `rate` in *data* time.

    `due(stamp)` is true for the first sample at or after each instant of the 1/rate grid.
    Acting on sample stamps rather than on a clock timer keeps a pipeline of peers
    (encoders → fusion → behaviour → wheels) moving in lockstep with the simulator: nothing
    waits for a clock that only advances once the pipeline has answered. A stamp earlier
    than the last one acted on (a simulator reset) starts the grid afresh.
    """

    def __init__(self, rate: float) -> None:
        if not rate > 0:
            raise ValueError(f"DataRate: rate must be > 0, got {rate!r}")
        self.period = 1.0 / rate
        self._next = -math.inf
        self._last = -math.inf

    def due(self, stamp: float) -> bool:
        if stamp < self._last:
            self._next = -math.inf
        if stamp < self._next - 1e-9:
            return False
        self._last = stamp
        self._next = (math.floor(stamp / self.period + 1e-6) + 1) * self.period
        return True

    def reset(self) -> None:
        self._next = self._last = -math.inf
