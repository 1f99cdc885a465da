"""The ROS 2 bridge across processes: sim + kinematics + bridge launched as a group, seen from
an independent rmw_zenoh-format client (tests/integration/ros_client.py: raw Zenoh and
rosbags only) that receives /odom, joins /map late, and drives the robot with /cmd_vel; and
a launched bridge taking the client's latched /map in to omnizen `map`.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from omnizen.sim.world import load_world
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node

from .ros_client import TYPES, RosClient, twist

pytestmark = pytest.mark.timeout(120)

GROUP = """
[group]
name = "ros-bridge-test"
use_sim_time = true
[nodes.sim]
class = "omnizen.sim.sim_node:SimNode"
params = { world = "empty", speed = 1.0 }
[nodes.kinematics]
class = "omnizen.stack.motion.kinematics_node:KinematicsNode"
after = ["sim"]
[nodes.bridge]
class = "omnizen.bridge.bridge_node:BridgeNode"
after = ["sim"]
"""


def test_independent_ros_client_sees_and_drives_the_robot(network, launch) -> None:  # type: ignore[no-untyped-def]
    group = launch(GROUP)
    group.wait_for(r"bridge up", timeout=60)

    # the omnizen side: a map server (latched `map`) and a watcher of the sim's ground truth
    omni = Node("test_side", ns=network.ns, transport=network.transport)
    truth: list[msgs.Truth] = []
    omni.subscribe("sim/truth", truth.append)
    spinner = threading.Thread(target=omni.spin, daemon=True)
    spinner.start()
    grid = load_world("room").occupancy(0.1).to_gridmap()
    omni.publisher("map").publish(msgs.OccupancyGrid(resolution=grid.resolution, origin=list(grid.origin),
                                                     data=grid.data))
    ros = RosClient(network.transport.connect)
    try:
        # the ROS graph shows the bridge node and its /odom publisher with the right type
        def graph_ready() -> bool:
            g = set(ros.graph)
            return any(t.endswith("/NN/%/%/omnizen_bridge") for t in g) and any(
                "/MP/%/%/omnizen_bridge/%odom/nav_msgs::msg::dds_::Odometry_/RIHS01_" in t for t in g)

        deadline = time.monotonic() + 20
        while not graph_ready() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert graph_ready(), sorted(ros.graph)

        odom = ros.subscribe("/odom", "nav_msgs/msg/Odometry")
        assert odom.wait(5, timeout=20), "no /odom from the bridge"
        first = odom.messages[-1]
        assert first.header.frame_id == "odom" and first.child_frame_id == "base_link"
        seqs = [a[0] for a in odom.attachments[-5:]]
        assert seqs == list(range(seqs[0], seqs[0] + 5)) and len(odom.attachments[-1][2]) == 16

        # /map: published before this subscriber existed, delivered from the bridge's cache
        time.sleep(0.5)
        the_map = ros.subscribe("/map", "nav_msgs/msg/OccupancyGrid", transient_local=True)
        assert the_map.wait(1, timeout=10), "late /map subscriber got nothing"
        m = the_map.messages[-1]
        assert (m.info.height, m.info.width) == grid.data.shape
        assert m.info.resolution == pytest.approx(grid.resolution)
        assert int((m.data == 100).sum()) == int((grid.data == 100).sum()) > 0

        # /cmd_vel from ROS moves the simulated robot
        assert truth, "no sim/truth"
        start = truth[-1].pose.copy()
        x0 = odom.messages[-1].pose.pose.position.x
        cmd = ros.publisher("/cmd_vel", "geometry_msgs/msg/Twist")
        time.sleep(0.5)
        for _ in range(25):  # 0.3 m/s forward for 2.5 s
            cmd.publish(twist(0.3))
            time.sleep(0.1)
        for _ in range(10):  # then stop
            cmd.publish(twist(0.0))
            time.sleep(0.1)
        moved = truth[-1].pose[:2] - start[:2]
        heading = start[2]
        forward = moved[0] * math.cos(heading) + moved[1] * math.sin(heading)
        assert forward > 0.4, f"robot moved {moved} (forward {forward:.2f} m) under /cmd_vel"
        assert odom.messages[-1].pose.pose.position.x - x0 == pytest.approx(forward, abs=0.25)
    finally:
        ros.close()
        omni.request_shutdown()
        spinner.join(5)
        omni.close()


BRIDGE_ONLY = """
[group]
name = "ros-map-test"
[nodes.bridge]
class = "omnizen.bridge.bridge_node:BridgeNode"
"""


def test_a_ros_map_reaches_omnizen_across_processes_and_does_not_echo(network, launch) -> None:  # type: ignore[no-untyped-def]
    """The independent client plays slam_toolbox: its latched /map, published before any
    omnizen reader exists, reaches a late reader on `map` through the launched bridge, and
    the bridge puts no /map of its own back on ROS."""
    group = launch(BRIDGE_ONLY)
    group.wait_for(r"bridge up", timeout=60)
    ros = RosClient(network.transport.connect, name="slam_toolbox")
    omni = Node("planner_side", ns=network.ns, transport=network.transport)
    got: list[msgs.OccupancyGrid] = []
    spinner = threading.Thread(target=omni.spin, daemon=True)
    try:
        deadline = time.monotonic() + 20
        while not any("/MS/%/%/omnizen_bridge/%map/" in t for t in set(ros.graph)) and time.monotonic() < deadline:
            time.sleep(0.1)
        wire = ros.subscribe("/map", "nav_msgs/msg/OccupancyGrid")  # every /map sample, live
        t = TYPES.types
        data = np.zeros(4 * 6, dtype=np.int8)
        data[:6] = -1
        data[2 * 6 + 5] = 100
        sent = t["nav_msgs/msg/OccupancyGrid"](
            header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=5, nanosec=0), frame_id="map"),
            info=t["nav_msgs/msg/MapMetaData"](
                map_load_time=t["builtin_interfaces/msg/Time"](sec=5, nanosec=0), resolution=0.05, width=6, height=4,
                origin=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=-1.0, y=2.0, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.25), w=math.cos(0.25)))),
            data=data)
        time.sleep(0.5)
        ros.publisher("/map", "nav_msgs/msg/OccupancyGrid", transient_local=True).publish(sent)
        time.sleep(1.0)  # the omnizen reader joins after the map went by
        omni.subscribe("map", got.append)
        spinner.start()
        deadline = time.monotonic() + 15
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got, f"no map on omnizen `map`:\n{group.output()[-2000:]}"
        m = got[-1]
        assert m.data.shape == (4, 6) and m.data[2, 5] == 100 and (m.data[0] == -1).all()
        assert list(m.origin) == pytest.approx([-1.0, 2.0, 0.5]) and m.resolution == 0.05
        time.sleep(1.0)
        assert len(wire.messages) == 1, "the bridge sent a /map back to ROS"
        assert len(got) == 1
    finally:
        ros.close()
        omni.request_shutdown()
        if spinner.is_alive():
            spinner.join(5)
        omni.close()
