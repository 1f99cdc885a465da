"""Fusion and localization as real processes next to the simulator, on the robot's own sensors
(encoders, sonar, IR), told the start pose with `omnizen pose set`: topics, rates, accuracy."""

from __future__ import annotations

import time

import numpy as np
import pytest

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.introspect import open_session
from omnizen.stack.runtime.node import topic_key

from .test_runtime import Collector, Liveliness

pytestmark = pytest.mark.timeout(120)

GROUP = """
[group]
name = "estimation"
use_sim_time = true
[nodes.sim]
class = "omnizen.sim.sim_node:SimNode"
required = true
params = { world = "maze", speed = 1.0, seed = 0 }
[nodes.kinematics]
class = "omnizen.stack.motion.kinematics_node:KinematicsNode"
after = ["sim"]
[nodes.fusion]
class = "omnizen.stack.estimation.fusion_node:FusionNode"
after = ["sim"]
[nodes.map_server]
class = "omnizen.stack.mapping.map_server_node:MapServerNode"
params = { world = "maze" }
[nodes.localization]
class = "omnizen.stack.estimation.localization_node:LocalizationNode"
after = ["map_server", "kinematics"]
params = { seed = 1 }
"""


def test_the_estimators_follow_the_simulated_robot(network, launch) -> None:
    group = launch(GROUP)
    with open_session(network.transport) as s:
        alive = Liveliness(s, network.ns)
        for node in ("sim", "fusion", "localization"):
            alive.wait(("alive", node), timeout=30.0)
        pose = Collector(s, network.ns, "state/pose")
        pose_map = Collector(s, network.ns, "state/pose_map")
        truth = Collector(s, network.ns, "sim/truth")
        cmd = s.declare_publisher(topic_key(network.ns, "cmd/twist"))
        assert pose.wait(lambda items: len(items) > 10, timeout=20.0), "no state/pose"
        told = network.cli("pose", "set", "0.5", "0.5", "0", "--std", "0.05", "0.05", "0.05")
        assert told.returncode == 0, told.stderr
        assert pose.wait(lambda items: np.allclose(items[-1].pose[:2], [0.5, 0.5], atol=0.02), 10.0), \
            "fusion did not take the initial pose"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 4.0:  # 0.2 m/s up the first corridor
            cmd.put(msgs.Twist(vy=0.2).encode())
            time.sleep(0.05)
        assert pose_map.wait(lambda items: len(items) > 10, timeout=10.0), group.output()[-3000:]
        time.sleep(0.5)
    assert group.proc.poll() is None

    stamps = np.array([m.header.stamp for m in pose.items])
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert rate >= 45.0  # 50 Hz of sim time
    assert all(m.header.frame == "odom" and m.child_frame == "base_link" for m in pose.items)

    def truth_at(t: float) -> np.ndarray:
        k = int(np.argmin([abs(m.header.stamp - t) for m in truth.items]))
        return truth.items[k].pose

    last = pose.items[-1]
    moved = np.linalg.norm(truth_at(last.header.stamp)[:2] - [0.5, 0.5])
    assert moved > 0.4
    # told the start pose, odom is the world frame up to the wheels' drift
    assert np.linalg.norm(last.pose[:2] - truth_at(last.header.stamp)[:2]) < 0.1
    est = pose_map.items[-1]
    assert est.header.frame == "map"
    assert np.linalg.norm(est.pose[:2] - truth_at(est.header.stamp)[:2]) < 0.1
