"""`omnizen sim run --viewer` on a machine with no display: a clear error, no traceback, and
nothing started. (The window itself needs a desktop, which CI does not have.)"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from omnizen.sim.sim_node import SimNode
from omnizen.sim.viewer import display_available
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError


@pytest.fixture
def no_display(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)


def test_sim_run_viewer_without_a_display_says_a_display_is_needed():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "omnizen.stack.cli.main", "sim", "run", "maze", "--viewer"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "needs a display" in r.stderr
    assert "Traceback" not in r.stderr
    assert "simulator ready" not in r.stderr  # refused before the simulator was built


def test_the_node_refuses_the_viewer_without_a_display(no_display: None):
    with pytest.raises(ConfigError, match="needs a display"):
        SimNode(bus=MemoryBus(), params={"viewer": True})


def test_display_detection():
    assert not display_available({}, platform="linux")
    assert display_available({"DISPLAY": ":0"}, platform="linux")
    assert display_available({"WAYLAND_DISPLAY": "wayland-0"}, platform="linux")
    assert display_available({}, platform="darwin")
