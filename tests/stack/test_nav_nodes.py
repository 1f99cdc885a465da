"""Mapper, map server, follower and explore nodes on isolated transports: callbacks by hand."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.behaviours.explore_node import ExploreNode
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import save_map
from omnizen.stack.core.robot import load_robot
from omnizen.stack.mapping.map_server_node import MapServerNode
from omnizen.stack.mapping.mapping_node import MapperNode
from omnizen.stack.motion.follower_node import FollowerNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.testing import isolated_transport

from .raycast import cast

ROBOT = load_robot()


class Recorder:
    """Stands in for a TypedPublisher."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append(msg)


def _make(cls: type[Node], **params: Any) -> Node:
    node = cls(transport=isolated_transport(), use_sim_time=True, params=params)
    node.clock.set_sim_time(10.0)
    return node


@pytest.fixture
def nodes() -> Iterator[list[Node]]:
    made: list[Node] = []
    yield made
    for n in made:
        n.close()


def _odom(x: float, y: float, yaw: float, stamp: float) -> msgs.Odometry:
    m = msgs.Odometry(pose=[x, y, yaw])
    m.header.stamp = stamp
    return m


def test_mapper_node_maps_scans_on_the_pose_and_publishes_when_changed(nodes):
    node = _make(MapperNode, width=8.0, height=6.0, origin_x=0.0, origin_y=0.0)
    nodes.append(node)
    node.map_pub = Recorder()
    truth = walled_box(8.0, 6.0, 0.05)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    scan = msgs.LaserScan(
        angle_min=-math.pi,
        angle_increment=2 * math.pi / 360,
        range_min=0.12,
        range_max=8.0,
        ranges=cast(truth, 4.0, 3.0, angles, 8.0).astype(np.float32),
    )
    scan.header.stamp = 10.0
    node.on_scan(scan)  # no pose yet: skipped
    assert node.skipped == 1
    node.on_pose(_odom(4.0, 3.0, 0.0, 10.0))
    node.on_scan(scan)
    node.on_publish()
    node.on_publish()  # unchanged: not sent again
    assert len(node.map_pub.sent) == 1
    grid = GridMap.from_msg(node.map_pub.sent[0])
    # the ray along -x runs on the row boundary y = 3.0 and lands just below it
    assert grid.value_at(0.07, 2.98) >= 65 and grid.value_at(2.0, 2.98) <= 25
    late = msgs.Ranges(ranges=[1.0] * 3, valid=[True] * 3, yaw=list(ROBOT.sonar.yaw))
    late.header.stamp = 11.0  # a second after the newest pose: not placed
    node.on_ranges("sonar", late)
    assert node.skipped == 2


def test_mapper_node_rejects_bad_parameters():
    with pytest.raises(ConfigError, match="pose_topic"):
        MapperNode(transport=isolated_transport(), params={"pose_topic": "nowhere"})


def test_map_server_serves_the_saved_map(tmp_path, nodes):
    grid = walled_box(3.0, 2.0, 0.05)
    grid.data[10:15, 10:20] = -1
    yaml_file, _ = save_map(grid, tmp_path / "m")
    node = _make(MapServerNode, file=str(yaml_file))
    nodes.append(node)
    node.map_pub = Recorder()
    node.on_start()
    sent = GridMap.from_msg(node.map_pub.sent[0])
    assert np.array_equal(sent.data, grid.data) and sent.resolution == 0.05
    with pytest.raises(ConfigError):
        MapServerNode(
            transport=isolated_transport(), params={"file": str(tmp_path / "missing.yaml")}
        )
    with pytest.raises(ConfigError, match="exactly one"):
        MapServerNode(transport=isolated_transport(), params={})


def test_map_server_serves_a_worlds_obstacles(nodes):
    node = _make(MapServerNode, world="room")
    nodes.append(node)
    node.map_pub = Recorder()
    node.on_start()
    grid = GridMap.from_msg(node.map_pub.sent[0])
    assert grid.occupied_mask().any() and grid.free_mask().sum() > grid.occupied_mask().sum()


def _run_follower(node: FollowerNode, pose: np.ndarray, seconds: float) -> np.ndarray:
    dt = 1.0 / node.rate
    for _ in range(int(seconds / dt)):
        t = node.now() + dt
        node.clock.set_sim_time(t)
        before = len(node.twist_pub.sent)
        node.on_pose(_odom(*pose, t))  # control runs on the pose stream
        node.on_watchdog()
        if len(node.twist_pub.sent) > before:
            tw = node.twist_pub.sent[-1]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            pose = pose + dt * np.array([c * tw.vx - s * tw.vy, s * tw.vx + c * tw.vy, tw.wz])
    return pose


def test_follower_node_drives_a_path_and_reports(nodes):
    node = _make(FollowerNode)
    nodes.append(node)
    node.twist_pub, node.status_pub = Recorder(), Recorder()
    node.on_path(msgs.Path(poses=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], goal_id=7))
    pose = _run_follower(node, np.zeros(3), 10.0)
    assert np.hypot(pose[0] - 1.0, pose[1]) < 0.06
    final = node.status_pub.sent[-1]
    assert (
        final.behaviour == "follow_path" and final.state == "reached" and final.outcome == "reached"
    )
    assert final.goal_id == 7
    last = node.twist_pub.sent[-1]
    assert (last.vx, last.vy, last.wz) == (0.0, 0.0, 0.0)
    n_twists = len(node.twist_pub.sent)
    _run_follower(node, pose, 1.0)  # idle: leaves cmd/twist to others
    assert len(node.twist_pub.sent) == n_twists


def test_follower_node_stops_for_a_close_reading_and_on_no_path(nodes):
    node = _make(FollowerNode, heading_mode="goal")
    nodes.append(node)
    node.twist_pub, node.status_pub = Recorder(), Recorder()
    node.on_path(msgs.Path(poses=[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], goal_id=1))
    pose = _run_follower(node, np.zeros(3), 1.0)
    ir = msgs.Ranges(
        ranges=[0.15] + [0.8] * 5, valid=[True] + [False] * 5, yaw=list(ROBOT.ir.yaw), max_range=0.8
    )
    ir.header.stamp = node.now()
    node.on_ranges("ir", ir)
    _run_follower(node, pose, 0.2)
    assert node.status_pub.sent[-1].state == "blocked"
    tw = node.twist_pub.sent[-1]
    assert (tw.vx, tw.vy, tw.wz) == (0.0, 0.0, 0.0)
    node.on_path(msgs.Path(poses=np.zeros((0, 3)), goal_id=2))
    status = node.status_pub.sent[-1]
    assert status.outcome == "no_path" and status.goal_id == 2 and status.state == "idle"


def _explore_world() -> GridMap:
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 4.0, 0.1, 5.9, 3.9, value=-1)  # unexplored far end
    return grid


def _explore_node(nodes, grid: GridMap) -> ExploreNode:
    node = _make(ExploreNode)
    nodes.append(node)
    node.goal_pub, node.status_pub, node.twist_pub = Recorder(), Recorder(), Recorder()
    node.on_map(grid.to_msg())
    node.on_pose(_odom(1.0, 2.0, 0.0, 10.0))
    return node


def _look(node: ExploreNode) -> None:
    """Let a look-around run to its end (sim time advanced by hand), turning all the way."""
    assert node.looking
    while node.looking:
        node.on_look()
        node.clock.set_sim_time(node.now() + 0.1)
    node.on_look()


def test_explore_node_looks_around_then_sends_frontier_goals_then_finishes(nodes):
    node = _explore_node(nodes, _explore_world())
    node.on_tick()  # first: a turn on the spot
    assert node.goal_pub.sent == [] and node.status_pub.sent[-1].message == "looking around"
    _look(node)
    turning = [t.wz for t in node.twist_pub.sent]
    assert turning[0] == node.look_rate and turning[-1] == 0.0
    assert sum(turning) * 0.1 == pytest.approx(2 * math.pi, abs=0.1)
    node.on_tick()
    goal = node.goal_pub.sent[-1]
    assert goal.command == "go" and 3.0 < goal.x < 4.0
    assert node.status_pub.sent[-1].state == "exploring"
    # the follower reports no path to it: the frontier is given up, nothing else is left
    node.on_status(
        msgs.BehaviourStatus(behaviour="follow_path", goal_id=goal.goal_id, outcome="no_path")
    )
    node.on_tick()
    assert node.goal_pub.sent[-1].command == "stop"
    final = node.status_pub.sent[-1]
    assert final.state == "done" and final.outcome == "reached"


def test_explore_node_looks_on_arrival_and_gives_up_what_stays_unseen(nodes):
    node = _explore_node(nodes, _explore_world())
    node.on_tick()
    _look(node)
    node.on_tick()
    goal = node.goal_pub.sent[-1]
    node.on_pose(_odom(goal.x, goal.y, 0.0, node.now()))
    node.on_status(
        msgs.BehaviourStatus(behaviour="follow_path", goal_id=goal.goal_id, outcome="reached")
    )
    node.on_tick()
    assert node.looking  # arrived: look around before deciding
    _look(node)
    node.on_tick()  # the (static) frontier is still there: given up within 1 m of the target
    nxt = node.goal_pub.sent[-1]
    assert nxt.command == "go" and nxt.goal_id == goal.goal_id + 1
    assert math.hypot(nxt.x - goal.x, nxt.y - goal.y) > 0.5  # another part of the long frontier


def test_explore_node_is_done_at_once_on_a_complete_map(nodes):
    node = _explore_node(nodes, walled_box(6.0, 4.0, 0.05))
    node.on_tick()
    _look(node)
    node.on_tick()
    assert node.done and node.goal_pub.sent[-1].command == "stop"


def test_mapper_node_counts_each_sequenced_sonar_ping_once(nodes):
    node = _make(MapperNode, width=8.0, height=6.0, origin_x=0.0, origin_y=0.0, use_ir=False)
    nodes.append(node)
    node.on_pose(_odom(4.0, 3.0, 0.0, 10.0))
    base = node.mapper.logodds.copy()

    def ping(ranges):
        m = msgs.Ranges(ranges=ranges, valid=[True] * 3, yaw=list(ROBOT.sonar.yaw), max_range=4.0)
        m.header.stamp = 10.0
        node.on_ranges("sonar", m)
        return node.mapper.logodds - base

    first = ping([1.0, 2.0, 3.0]).copy()
    again = ping([1.0, 2.0, 3.0])  # the same three readings repeated: nothing new
    assert np.array_equal(first, again)
    again = again.copy()
    changed = ping([1.0, 2.5, 3.0])  # only the second sonar pinged
    diff = changed != again
    assert diff.any()
    # every cell that changed lies in the second sonar's cone (boresight +60 degrees)
    xs, ys = node.mapper.to_gridmap().cell_centres()
    bearing = np.degrees(np.arctan2(ys[diff] - 3.0, xs[diff] - 4.0))
    assert np.all(np.abs(bearing - 60.0) < 15.0)
