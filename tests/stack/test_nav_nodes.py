"""Mapper, map server, follower and explore nodes on an in-memory bus: readings, poses, paths
and statuses in, maps, twists, goals and statuses out, timers driven by clock messages."""

from __future__ import annotations

import math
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
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe

from .raycast import cast

ROBOT = load_robot()
POSE = "state/pose"


def _start(probe: Probe, cls: type[Any], **params: Any) -> Any:
    node = probe.start(cls, params=params)
    probe.tick(10.0)
    return node


def _odom(x: float, y: float, yaw: float) -> msgs.Odometry:
    return msgs.Odometry(pose=[x, y, yaw])


def test_mapper_node_maps_scans_on_the_pose_and_publishes_when_changed(probe: Probe):
    node = probe.start(MapperNode, params={"width": 8.0, "height": 6.0, "origin_x": 0.0, "origin_y": 0.0},
                       sensors="robot+lidar")  # scans are mapped when the run has a lidar
    probe.tick(10.0)
    maps = probe.record("map")
    truth = walled_box(8.0, 6.0, 0.05)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    scan = msgs.LaserScan(
        angle_min=-math.pi,
        angle_increment=2 * math.pi / 360,
        range_min=0.12,
        range_max=8.0,
        ranges=cast(truth, 4.0, 3.0, angles, 8.0).astype(np.float32),
    )
    probe.publish("sensors/scan", scan)  # no pose yet: skipped
    assert node.skipped == 1
    probe.publish(POSE, _odom(4.0, 3.0, 0.0))
    probe.publish("sensors/scan", scan)
    assert maps == []  # the map goes out on the publishing timer
    probe.tick(11.0)
    probe.tick(12.0)  # unchanged: not sent again
    assert len(maps) == 1 and maps[0].header.frame == "map"
    grid = GridMap.from_msg(maps[0])
    # the ray along -x runs on the row boundary y = 3.0 and lands just below it
    assert grid.value_at(0.07, 2.98) >= 65 and grid.value_at(2.0, 2.98) <= 25
    late = msgs.Ranges(ranges=[1.0] * 3, valid=[True] * 3, yaw=list(ROBOT.sonar.yaw))
    probe.publish("sensors/sonar", late, stamp=11.0)  # a second after the newest pose: not placed
    assert node.skipped == 2


def test_a_second_mapper_publishes_its_map_on_its_own_topic(probe: Probe):
    # beside the SLAM node, the odometry-only mapper of a scenario run (map_topic = map_odom)
    probe.start(MapperNode, params={"width": 4.0, "height": 3.0, "origin_x": 0.0, "origin_y": 0.0,
                                    "map_topic": "map_odom"})
    probe.tick(10.0)
    on_map = probe.record("map")
    probe.publish(POSE, _odom(2.0, 1.5, 0.0))
    probe.tick(11.0)
    late: list[msgs.OccupancyGrid] = []  # latched: a late subscriber has it too
    probe.node.subscribe("map_odom", late.append, msgs.OccupancyGrid, latched=True)
    assert on_map == [] and len(late) == 1
    assert GridMap.from_msg(late[0]).value_at(2.0, 1.5) <= 25  # the footprint, cleared


def test_mapper_node_rejects_bad_parameters():
    with pytest.raises(ConfigError, match="pose_topic"):
        MapperNode(bus=MemoryBus(), params={"pose_topic": "nowhere"})


def test_map_server_serves_the_saved_map_to_late_subscribers(probe: Probe, tmp_path):
    grid = walled_box(3.0, 2.0, 0.05)
    grid.data[10:15, 10:20] = -1
    yaml_file, _ = save_map(grid, tmp_path / "m")
    probe.start(MapServerNode, params={"file": str(yaml_file)})
    maps = probe.record("map")  # after the map went out: the latched copy
    assert len(maps) == 1
    sent = GridMap.from_msg(maps[0])
    assert np.array_equal(sent.data, grid.data) and sent.resolution == 0.05
    with pytest.raises(ConfigError):
        MapServerNode(bus=MemoryBus(), params={"file": str(tmp_path / "missing.yaml")})
    with pytest.raises(ConfigError, match="exactly one"):
        MapServerNode(bus=MemoryBus(), params={})


def test_map_server_serves_a_worlds_obstacles(probe: Probe):
    maps = probe.record("map")
    probe.start(MapServerNode, params={"world": "room"})
    grid = GridMap.from_msg(maps[0])
    assert grid.occupied_mask().any() and grid.free_mask().sum() > grid.occupied_mask().sum()


def _run_follower(probe: Probe, node: FollowerNode, twists: list, pose: np.ndarray, seconds: float) -> np.ndarray:
    """Close the loop: a pose each control period, moved by the twist it answered with."""
    dt = 1.0 / node.rate
    for _ in range(int(seconds / dt)):
        probe.tick(probe.time + dt)
        before = len(twists)
        probe.publish(POSE, _odom(*pose))  # control runs on the pose stream
        if len(twists) > before:
            tw = twists[-1]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            pose = pose + dt * np.array([c * tw.vx - s * tw.vy, s * tw.vx + c * tw.vy, tw.wz])
    return pose


def test_follower_node_drives_a_path_and_reports(probe: Probe):
    node = _start(probe, FollowerNode)
    twists, statuses = probe.record("cmd/twist"), probe.record("behaviour/status")
    probe.publish("plan/path", msgs.Path(poses=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], goal_id=7))
    pose = _run_follower(probe, node, twists, np.zeros(3), 10.0)
    assert np.hypot(pose[0] - 1.0, pose[1]) < 0.06
    final = statuses[-1]
    assert (
        final.behaviour == "follow_path" and final.state == "reached" and final.outcome == "reached"
    )
    assert final.goal_id == 7
    last = twists[-1]
    assert (last.vx, last.vy, last.wz) == (0.0, 0.0, 0.0)
    n_twists = len(twists)
    _run_follower(probe, node, twists, pose, 1.0)  # idle: leaves cmd/twist to others
    assert len(twists) == n_twists


def test_follower_node_stops_for_a_close_reading_and_on_no_path(probe: Probe):
    node = _start(probe, FollowerNode, heading_mode="goal")
    twists, statuses = probe.record("cmd/twist"), probe.record("behaviour/status")
    probe.publish("plan/path", msgs.Path(poses=[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], goal_id=1))
    pose = _run_follower(probe, node, twists, np.zeros(3), 1.0)
    ir = msgs.Ranges(
        ranges=[0.15] + [0.8] * 5, valid=[True] + [False] * 5, yaw=list(ROBOT.ir.yaw), max_range=0.8
    )
    probe.publish("sensors/ir", ir)
    _run_follower(probe, node, twists, pose, 0.2)
    assert statuses[-1].state == "blocked"
    tw = twists[-1]
    assert (tw.vx, tw.vy, tw.wz) == (0.0, 0.0, 0.0)
    probe.publish("plan/path", msgs.Path(poses=np.zeros((0, 3)), goal_id=2))
    status = statuses[-1]
    assert status.outcome == "no_path" and status.goal_id == 2 and status.state == "idle"


def _explore_world() -> GridMap:
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 4.0, 0.1, 5.9, 3.9, value=-1)  # unexplored far end
    return grid


class Explore:
    """An explore node with a map and a pose, and what it sends."""

    def __init__(self, probe: Probe, grid: GridMap, **params: Any) -> None:
        self.probe = probe
        self.node: ExploreNode = _start(probe, ExploreNode, **params)
        self.goals, self.twists = probe.record("goal"), probe.record("cmd/twist")
        self._statuses = probe.record("behaviour/status")
        probe.publish("map", grid.to_msg())
        probe.publish(POSE, _odom(1.0, 2.0, 0.0))

    @property
    def statuses(self) -> list[msgs.BehaviourStatus]:
        return [s for s in self._statuses if s.behaviour == "explore"]

    def run(self, seconds: float, until: Any) -> None:
        """Sim time on in 0.1 s ticks (its decision timer: 1 s, look-around turns: 0.1 s)."""
        self.probe.advance(self.probe.time + seconds, 0.1, until=until)
        assert until(), f"not within {seconds} s"

    def first_goal(self) -> msgs.Goal:
        """The first decision is a look-around; the goal comes after it."""
        self.probe.tick(11.0)
        assert self.goals == [] and self.statuses[-1].message == "looking around"
        self.run(10.0, until=lambda: self.goals)
        return self.goals[-1]

    def follower_says(self, goal: msgs.Goal, outcome: str) -> None:
        self.probe.publish(
            "behaviour/status",
            msgs.BehaviourStatus(behaviour="follow_path", goal_id=goal.goal_id, outcome=outcome),
        )


def test_explore_node_looks_around_then_sends_frontier_goals_then_finishes(probe: Probe):
    ex = Explore(probe, _explore_world())
    goal = ex.first_goal()
    turning = [t.wz for t in ex.twists]
    assert turning[0] == ex.node.look_rate and turning[-1] == 0.0
    assert sum(turning) * 0.1 == pytest.approx(2 * math.pi, abs=0.1)
    assert goal.command == "go" and 3.0 < goal.x < 4.0
    assert ex.statuses[-1].state == "exploring"
    # the follower reports no path to it: the frontier is given up, nothing else is left
    ex.follower_says(goal, "no_path")
    ex.run(1.0, until=lambda: ex.goals[-1].command == "stop")
    final = ex.statuses[-1]
    assert final.state == "done" and final.outcome == "reached"


def test_explore_node_looks_on_arrival_and_gives_up_what_stays_unseen(probe: Probe):
    ex = Explore(probe, _explore_world())
    goal = ex.first_goal()
    probe.publish(POSE, _odom(goal.x, goal.y, 0.0))
    ex.follower_says(goal, "reached")
    # arrived: look around before deciding
    ex.run(1.0, until=lambda: ex.statuses[-1].message == "looking around at the target")
    ex.run(10.0, until=lambda: len(ex.goals) > 1)
    # the (static) frontier is still there: given up within 1 m of the target
    nxt = ex.goals[-1]
    assert nxt.command == "go" and nxt.goal_id == goal.goal_id + 1
    assert math.hypot(nxt.x - goal.x, nxt.y - goal.y) > 0.5  # another part of the long frontier


def test_explore_node_is_done_at_once_on_a_complete_map(probe: Probe):
    ex = Explore(probe, walled_box(6.0, 4.0, 0.05))
    probe.tick(11.0)
    ex.run(10.0, until=lambda: ex.goals)
    assert ex.node.done and [g.command for g in ex.goals] == ["stop"]


def test_explore_node_explores_again_when_a_frontier_appears_after_it_was_done(probe: Probe):
    ex = Explore(probe, walled_box(6.0, 4.0, 0.05))
    probe.tick(11.0)
    ex.run(10.0, until=lambda: ex.goals)
    assert ex.node.done
    probe.publish("map", _explore_world().to_msg())  # the far end is unknown again: a door opened
    ex.run(3.0, until=lambda: ex.goals[-1].command == "go")
    assert 3.0 < ex.goals[-1].x < 4.0 and ex.statuses[-1].state == "exploring"
    assert not ex.node.done


def test_explore_node_stays_done_without_resume(probe: Probe):
    ex = Explore(probe, walled_box(6.0, 4.0, 0.05), resume=False)
    probe.tick(11.0)
    ex.run(10.0, until=lambda: ex.goals)
    probe.publish("map", _explore_world().to_msg())
    probe.advance(probe.time + 3.0, 0.1)
    assert ex.node.done and [g.command for g in ex.goals] == ["stop"]


def test_mapper_node_counts_each_sequenced_sonar_ping_once(probe: Probe):
    node = _start(probe, MapperNode, width=8.0, height=6.0, origin_x=0.0, origin_y=0.0, use_ir=False)
    probe.publish(POSE, _odom(4.0, 3.0, 0.0))
    base = node.mapper.logodds.copy()

    def ping(ranges, stamps):
        m = msgs.Ranges(ranges=ranges, valid=[True] * 3, yaw=list(ROBOT.sonar.yaw), beam_stamps=stamps,
                        max_range=4.0)
        probe.publish("sensors/sonar", m)
        return node.mapper.logodds - base

    t = probe.time + np.array([0.0, 0.026, 0.052])  # a cycle's pings, on the pose of probe.time
    first = ping([1.0, 2.0, 3.0], t).copy()
    assert first.any()
    again = ping([1.0, 2.0, 3.0], t)  # the same pings again: nothing new
    assert np.array_equal(first, again)
    again = again.copy()
    changed = ping([1.0, 2.0, 3.0], t + [0.0, 0.01, 0.0])  # only the second sonar pinged (the same range)
    diff = changed != again
    assert diff.any()
    # every cell that changed lies in the second sonar's cone (boresight +60 degrees)
    xs, ys = node.mapper.to_gridmap().cell_centres()
    bearing = np.degrees(np.arctan2(ys[diff] - 3.0, xs[diff] - 4.0))
    assert np.all(np.abs(bearing - 60.0) < 15.0)
