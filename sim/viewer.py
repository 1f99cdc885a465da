"""MuJoCo's own window on the simulation: `omnizen sim run --viewer` (docs/simulator.md).

The passive viewer (`mujoco.viewer.launch_passive`) draws the simulator's model and data in
a window of its own, on its own thread; the simulator node calls `sync()` after each step
(at most `MAX_SYNC_RATE` times a wall second) and stops when the window is closed. It needs a
desktop: with no display (no DISPLAY or WAYLAND_DISPLAY on Linux) `require_display` raises a
ConfigError saying so, before anything starts.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from omnizen.stack.runtime.errors import ConfigError

MAX_SYNC_RATE = 60.0  # Hz (wall): the window is not redrawn faster than a screen shows it
DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY")


def display_available(environ: dict[str, str] | None = None, platform: str = sys.platform) -> bool:
    """Whether a window can open: on Linux and the BSDs, a DISPLAY or WAYLAND_DISPLAY is set;
    macOS and Windows always have their desktop."""
    env = os.environ if environ is None else environ
    if platform == "darwin" or platform.startswith("win"):
        return True
    return any(env.get(name) for name in DISPLAY_VARIABLES)


def require_display() -> None:
    """Raise ConfigError, with what to do instead, when no window can open here."""
    if not display_available():
        raise ConfigError(
            "--viewer needs a display: MuJoCo's viewer opens a window, and this session has none "
            "(DISPLAY and WAYLAND_DISPLAY are unset). Run it on a desktop, or forward X (ssh -X), "
            "or watch the run in Foxglove instead: omnizen launch configs/sim.toml --view (docs/viewer.md)")


class PassiveViewer:
    """MuJoCo's passive viewer on a model and its data; `sync()` after each step."""

    def __init__(self, model: Any, data: Any) -> None:
        require_display()
        import mujoco.viewer  # heavy, and only wanted here

        try:
            self.handle = mujoco.viewer.launch_passive(model, data)
        except Exception as exc:  # a DISPLAY that no server answers, no OpenGL, ...
            raise ConfigError(f"--viewer: MuJoCo's viewer could not open a window: {exc}") from exc
        self._period = 1.0 / MAX_SYNC_RATE
        self._last_sync = -float("inf")

    def is_running(self) -> bool:
        """False once the user has closed the window."""
        return bool(self.handle.is_running())

    def sync(self) -> bool:
        """Show the data's current state (throttled to MAX_SYNC_RATE); False if the window is closed."""
        if not self.is_running():
            return False
        now = time.monotonic()
        if now - self._last_sync >= self._period:
            self._last_sync = now
            self.handle.sync()
        return True

    def close(self) -> None:
        """Close the window (idempotent)."""
        self.handle.close()
