"""What a process the supervisor starts (a node, the router) needs to end on time.

Kept free of heavy imports: the router imports it before it installs its signal handlers.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import threading
import time
from collections.abc import Callable

# After SIGINT/SIGTERM a node has this long to shut down cleanly before the kernel ends it.
# A supervisor escalates to SIGKILL itself; this covers a node whose supervisor is gone
# (killed: its children get SIGTERM through PR_SET_PDEATHSIG) and nobody is left to.
SHUTDOWN_DEADLINE_S = 3
# Set by the supervisor to its pid: a node whose parent is no longer that pid shuts down,
# in case the death signal was lost (a SIGTERM that lands between fork and exec is taken by
# the supervisor's own handler, copied into the child, and never acted on).
SUPERVISOR_PID_ENV = "OMNIZEN_SUPERVISOR_PID"


class StopFlag:
    """A stop request that signal handlers may set, and threads may wait for.

    `threading.Event.set()` takes a lock: a handler that runs in the main thread while that
    thread holds the same lock (inside `Event.wait`, or inside the handler itself when a second
    signal lands) never returns. Here setting is a plain store and a `SimpleQueue.put`, which
    CPython documents as reentrant.
    """

    def __init__(self) -> None:
        self._set = False
        self._wake: queue.SimpleQueue[None] = queue.SimpleQueue()

    def set(self) -> None:
        self._set = True
        self._wake.put(None)

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Block until set (or `timeout` s pass); return whether it is set."""
        if self._set:
            return True
        try:
            self._wake.get(timeout=timeout)
        except queue.Empty:
            return self._set
        self._wake.put(None)  # hand the wake-up on to the next waiter
        return True


def watch_parent(pid: int, on_gone: Callable[[], None], period: float = 0.2) -> threading.Thread:
    """Call `on_gone()` (from a daemon thread) once this process's parent is no longer `pid`."""

    def watch() -> None:
        while os.getppid() == pid:
            time.sleep(period)
        on_gone()

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread


class DeadlineShutdown:
    """Ends a supervised process: `stop()` asks for a clean shutdown, and the first request arms
    the kernel deadline (SIGALRM's default action after SHUTDOWN_DEADLINE_S)."""

    def __init__(self, stop: Callable[[], None], say: Callable[[str], None]) -> None:
        self.stop, self.say = stop, say
        self.armed = False

    def install(self) -> None:
        """Take SIGINT and SIGTERM; SIGALRM keeps its default action, which ends the process."""
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, self.request)
        signal.signal(signal.SIGTERM, self.request)

    def request(self, *_signal: object) -> None:
        """A signal handler (and safe from other threads): shut down, with a deadline.

        The deadline is armed before anything else runs, and only once: `stop` must be
        signal-safe, but if it ever blocks, the kernel still ends the process on time."""
        if self.armed:
            return
        self.armed = True
        # SIGALRM's default action ends the process in the kernel, whatever its threads are
        # doing: no Python needs to run, so a shutdown hung in a C call or a lock ends too.
        signal.alarm(SHUTDOWN_DEADLINE_S)
        self.stop()

    def supervisor_gone(self) -> None:
        self.request()
        with contextlib.suppress(OSError):  # its stderr was a pipe to the supervisor
            self.say("supervisor gone: shutting down")
