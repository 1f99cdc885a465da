"""The node clock: simulation time when the simulator drives it, wall time otherwise.

Every timer, timeout and filter of a node reads `Clock.now()`, so a node behaves the same at
any simulator speed-up. With sim time, the clock stands still until the first `clock`
message arrives, and moves only when the simulator says so.
"""

from __future__ import annotations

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
