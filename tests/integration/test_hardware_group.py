"""The hardware group against the firmware emulator: driver + kinematics as real processes.

This is the sim -> hardware swap: the same kinematics node, the driver in place of the
simulator, the emulator in place of the robot. Driven with cmd/twist like any stack.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.introspect import open_session
from omnizen.stack.runtime.node import topic_key

from .test_runtime import Collector

pytestmark = pytest.mark.timeout(120)

GROUP = """
[group]
name = "hardware-emulated"
use_sim_time = false
[nodes.robot]
command = ["{python}", "-m", "omnizen.drivers.emulator", "--link", "{link}"]
[nodes.driver]
class = "omnizen.drivers.driver_node:DriverNode"
params = {{ port = "{link}", status_period = 0.5 }}
[nodes.kinematics]
class = "omnizen.stack.motion.kinematics_node:KinematicsNode"
"""


def test_twist_drives_the_emulated_robot_and_sensors_flow(network, launch, tmp_path: Path) -> None:
    link = tmp_path / "ttyOMZ"
    group = launch(GROUP.format(python=sys.executable, link=link))
    with open_session(network.transport) as s:
        enc = Collector(s, network.ns, "sensors/encoders")
        sonar = Collector(s, network.ns, "sensors/sonar")
        compass = Collector(s, network.ns, "sensors/compass")
        odom = Collector(s, network.ns, "odom/wheel")
        status = Collector(s, network.ns, "status/driver")
        assert status.wait(lambda items: any("streaming" in m.message for m in items), 30), group.output()[-3000:]
        twist = s.declare_publisher(topic_key(network.ns, "cmd/twist"))
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            twist.put(msgs.Twist(vx=0.2).encode())
            time.sleep(0.05)
        assert enc.wait(lambda items: len(items) > 50 and np.abs(items[-1].speeds).max() > 1.0, 5)
        assert odom.wait(lambda items: items and items[-1].pose[0] > 0.15, 5), "odometry did not move forward"
        assert abs(odom.items[-1].pose[1]) < 0.05  # straight ahead, as commanded
        assert sonar.items and compass.items
        # cmd/twist goes silent: kinematics and driver deadmen stop the wheels
        assert enc.wait(lambda items: np.abs(items[-1].speeds).max() < 0.05, 3), "wheels kept turning"
        assert status.items[-1].level == "ok"
