"""The hardware group against the firmware emulator: driver + kinematics as real processes.

This is the sim -> hardware swap: the same kinematics node, the driver in place of the
simulator, the emulator in place of the robot. Driven with cmd/twist like any stack.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from omnizen.drivers.emulator import BoxRoom, FirmwareEmulator
from omnizen.planners.synthetic import walled_box
from omnizen.stack.core.mapio import save_map
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.introspect import open_session
from omnizen.stack.runtime.node import topic_key

from .conftest import REPO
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
        assert sonar.items and not compass.items  # the SBU robot has no compass
        # cmd/twist goes silent: kinematics and driver deadmen stop the wheels
        assert enc.wait(lambda items: np.abs(items[-1].speeds).max() < 0.05, 3), "wheels kept turning"
        assert status.items[-1].level == "ok"


def shipped(name: str) -> str:
    return str(REPO / "configs" / name)


@pytest.fixture
def emulated_robot() -> Iterator[FirmwareEmulator]:
    """The firmware emulator behind a pty in this process: its `pose` is the robot's truth."""
    emu = FirmwareEmulator().start()
    yield emu
    emu.stop()


def wait_outcome(status: Collector, behaviour: str, timeout: float) -> msgs.BehaviourStatus:
    assert status.wait(lambda items: any(m.behaviour == behaviour and m.outcome for m in items), timeout), \
        [(m.behaviour, m.state, m.message) for m in status.items[-5:]]
    return next(m for m in status.items if m.behaviour == behaviour and m.outcome)


@pytest.mark.timeout(150)
def test_the_bug2_group_runs_on_the_driver_with_the_one_line_swap(network, launch, emulated_robot) -> None:
    # configs/hardware/bug2.toml: configs/bug2.toml + configs/hardware.toml, nothing else
    group = launch(f'[group]\nname = "bug2-emulated"\ninclude = ["{shipped("hardware/bug2.toml")}"]\n',
                   "-p", f"driver.port={emulated_robot.port}")
    with open_session(network.transport) as s:
        status = Collector(s, network.ns, "behaviour/status")
        poses = Collector(s, network.ns, "state/pose")
        assert poses.wait(lambda items: len(items) > 5, 40), group.output()[-3000:]
        assert network.cli("pose", "set", "0", "0", "0").returncode == 0  # the robot is at the room's centre
        goal = msgs.Goal(x=1.2, y=0.6, goal_id=1)
        goal.header.frame = "map"
        deadline = time.monotonic() + 30.0
        while not any(m.behaviour == "bug2" and m.goal_id == 1 for m in status.items):  # sent until heard
            assert time.monotonic() < deadline, group.output()[-3000:]
            s.put(topic_key(network.ns, "goal"), goal.encode())
            time.sleep(0.5)
        done = wait_outcome(status, "bug2", 90)
    assert done.outcome == "reached", done.message
    miss = float(np.hypot(*(emulated_robot.pose[:2] - [1.2, 0.6])))
    assert miss <= 0.25, f"the emulated robot stopped {miss:.2f} m from the goal"


@pytest.mark.timeout(150)
def test_the_localizer_tracks_the_emulated_robot_on_its_rooms_map(network, launch, emulated_robot,
                                                                  tmp_path: Path) -> None:
    room = emulated_robot.scene
    assert isinstance(room, BoxRoom)
    grid = walled_box(2 * room.half_x + 0.2, 2 * room.half_y + 0.2, 0.05)
    grid.origin = (-room.half_x - 0.1, -room.half_y - 0.1, 0.0)
    map_yaml, _ = save_map(grid, tmp_path / "emulator_room.yaml")
    group = launch(f"""
        [group]
        name = "localize-emulated"
        include = ["{shipped("hardware.toml")}"]
        [nodes.localization]
        class = "omnizen.stack.estimation.localization_node:LocalizationNode"
        after = ["kinematics"]
        params = {{ map_file = "{map_yaml}", seed = 1 }}
        """, "-p", f"driver.port={emulated_robot.port}")
    with open_session(network.transport) as s:
        estimates = Collector(s, network.ns, "state/pose_map")
        status = Collector(s, network.ns, "status/localization")
        assert status.wait(lambda items: bool(items), 40), group.output()[-3000:]
        assert network.cli("pose", "set", "0", "0", "0", "--std", "0.1", "0.1", "0.1").returncode == 0
        twist = s.declare_publisher(topic_key(network.ns, "cmd/twist"))
        end = time.monotonic() + 6.0
        while time.monotonic() < end:  # a slow arc: forward and turning
            twist.put(msgs.Twist(vx=0.15, vy=0.05, wz=0.3).encode())
            time.sleep(0.05)
        truth = emulated_robot.pose.copy()
        assert estimates.wait(lambda items: len(items) > 20, 5)
        time.sleep(0.5)
        last = estimates.items[-1]
    error = float(np.hypot(*(last.pose[:2] - truth[:2])))
    assert error <= 0.10, f"the localizer's pose is {error:.2f} m off the emulated robot ({last.pose} vs {truth})"
