"""Planner node on an in-memory bus: goals, maps, poses and follower statuses in, paths and
status out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.planners.planner_node import PlannerNode, goal_in_pose_frame
from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe


class Rig:
    """A planner on the probe's bus at sim time 5, and the paths and statuses it sends."""

    def __init__(self, probe: Probe, **params) -> None:
        self.probe = probe
        self.node = probe.start(PlannerNode, params=params)
        self.paths, self.statuses = probe.record("plan/path"), probe.record("status/planner")
        probe.tick(5.0)

    def map(self, grid) -> None:
        self.probe.publish("map", grid.to_msg())

    def pose(self, x: float, y: float) -> None:
        self.probe.publish("state/pose", msgs.Odometry(pose=[x, y, 0.0]))

    def goal(self, **fields) -> None:
        self.probe.publish("goal", msgs.Goal(**fields))

    def follower(self, **fields) -> None:
        self.probe.publish("behaviour/status", msgs.BehaviourStatus(behaviour="follow_path", **fields))

    def ready(self) -> None:
        """An open room and the robot in it."""
        self.map(walled_box(6.0, 4.0, 0.05))
        self.pose(1.0, 2.0)


@pytest.fixture
def rig(probe: Probe) -> Rig:
    return Rig(probe, algorithm="astar")


def test_plans_once_goal_map_and_pose_are_known(rig: Rig):
    rig.goal(x=5.0, y=2.0, goal_id=3)
    assert rig.paths == []  # nothing to plan on yet
    rig.ready()
    path = rig.paths[-1]
    assert path.goal_id == 3 and len(path.poses) >= 2 and path.header.frame == "map"
    assert path.poses[0][:2] == pytest.approx((1.0, 2.0)) and path.poses[-1][:2] == pytest.approx(
        (5.0, 2.0)
    )
    assert rig.statuses[-1].level == "ok"


def test_a_goal_sent_again_is_not_planned_again(rig: Rig):
    rig.ready()
    rig.goal(x=5.0, y=2.0, goal_id=3)
    rig.goal(x=5.0, y=2.0, goal_id=3)  # repeated until acknowledged
    assert len(rig.paths) == 1
    rig.goal(x=5.0, y=1.0, goal_id=3)  # another place: planned
    rig.goal(x=5.0, y=1.0, goal_id=4)  # another id: planned
    assert len(rig.paths) == 3


def test_no_path_publishes_an_empty_path_and_a_warning(rig: Rig):
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.9, 0.0, 3.1, 4.0)  # a wall right across
    rig.map(grid)
    rig.pose(1.0, 2.0)
    rig.goal(x=5.0, y=2.0, goal_id=4)
    path = rig.paths[-1]
    assert path.goal_id == 4 and len(path.poses) == 0
    status = rig.statuses[-1]
    assert status.level == "warn" and "no path" in status.message


def test_replans_when_the_map_blocks_the_path_and_when_the_follower_is_blocked(rig: Rig):
    rig.ready()
    rig.goal(x=5.0, y=2.0, goal_id=5)
    first = rig.paths[-1].poses
    assert np.allclose(first[:, 1], 2.0)  # straight across
    rig.map(walled_box(6.0, 4.0, 0.05))  # same map: no re-plan
    assert len(rig.paths) == 1
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.9, 1.5, 3.1, 2.5)  # an obstacle appears on the path
    rig.map(grid)
    assert len(rig.paths) == 2
    second = rig.paths[-1].poses
    assert np.abs(second[:, 1] - 2.0).max() > 0.5  # goes around it
    rig.probe.tick(10.0)
    rig.follower(state="blocked", goal_id=5)
    assert len(rig.paths) == 3
    rig.follower(state="blocked", goal_id=5)  # within replan_period: no storm of re-plans
    rig.follower(state="blocked", goal_id=4)  # another goal's: not ours
    assert len(rig.paths) == 3
    rig.follower(state="reached", outcome="reached", goal_id=5)
    assert rig.node.goal is None
    rig.probe.tick(20.0)
    rig.follower(state="blocked", goal_id=5)  # the goal is over: nothing to re-plan
    assert len(rig.paths) == 3


def test_replans_when_the_map_takes_the_room_a_path_was_planned_with(rig: Rig):
    rig.ready()
    rig.goal(x=5.0, y=2.0, goal_id=6)
    assert rig.node.path_margin == 0.15  # the node's preferred margin: the room was there
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.95, 2.0 + 0.32, 3.05, 4.0)  # a wall's end 0.32 m beside the path
    rig.map(grid)
    assert len(rig.paths) == 2  # outside the footprint and the safety margin: re-planned all the same
    second = rig.paths[-1].poses[:, :2]
    t = np.linspace(0.0, 1.0, 50)[:, None, None]
    points = (second[:-1] + t * (second[1:] - second[:-1])).reshape(-1, 2)  # along every segment
    dx = np.maximum(np.abs(points[:, 0] - 3.0) - 0.05, 0.0)
    dy = np.maximum(2.32 - points[:, 1], 0.0)
    assert np.hypot(dx, dy).min() > 0.25 + 0.15 - 0.05  # the preferred room again (within a cell)
    rig.map(grid)  # the same map again: that path stands
    assert len(rig.paths) == 2


def test_stop_goal_sends_an_empty_path(rig: Rig):
    rig.ready()
    rig.goal(x=5.0, y=2.0, goal_id=6)
    rig.goal(command="stop", goal_id=6)
    assert len(rig.paths[-1].poses) == 0 and rig.paths[-1].goal_id == 6 and rig.node.goal is None


def test_rrtstar_node_and_bad_parameters(probe: Probe):
    rig = Rig(probe, algorithm="rrtstar", time_budget=0.5)
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.9, 0.0, 3.1, 2.5)
    rig.map(grid)
    rig.pose(1.0, 1.0)
    rig.goal(x=5.0, y=1.0, yaw=math.pi, goal_id=1)
    poses = rig.paths[-1].poses
    assert len(poses) >= 3 and poses[-1][2] == pytest.approx(math.pi)
    with pytest.raises(ConfigError, match="algorithm"):
        PlannerNode(bus=MemoryBus(), params={"algorithm": "dijkstra"})


def test_goal_frames_are_honoured() -> None:
    def goal(frame: str, yaw: float = math.nan) -> msgs.Goal:
        g = msgs.Goal(x=1.0, y=0.0, yaw=yaw)
        g.header.frame = frame
        return g

    turn = np.array([2.0, 1.0, math.pi / 2])  # map -> odom: odom's origin at (2, 1), turned 90°
    x, y, yaw = goal_in_pose_frame(goal("map"), "map", turn)
    assert (x, y, math.isnan(yaw)) == (1.0, 0.0, True)  # already there
    assert goal_in_pose_frame(goal(""), "map", None)[:2] == (1.0, 0.0)  # no frame: the pose's
    x, y, yaw = goal_in_pose_frame(goal("odom", yaw=0.5), "map", turn)
    assert (x, y, yaw) == pytest.approx((2.0, 2.0, 0.5 + math.pi / 2))  # moved by the correction
    assert math.isnan(goal_in_pose_frame(goal("odom"), "map", turn)[2])  # any heading stays any
    assert goal_in_pose_frame(goal("odom"), "map", None) is None  # no correction yet
    # an odometry pose: odom starts at the map's origin, so map goals are taken as they are
    assert goal_in_pose_frame(goal("map"), "odom", None)[:2] == (1.0, 0.0)
    assert goal_in_pose_frame(goal("base_link"), "odom", None) is None
    assert goal_in_pose_frame(goal("base_link"), "map", turn) is None


def test_on_the_map_pose_goals_come_from_goal_topic_and_odom_goals_are_moved(probe: Probe) -> None:
    node = probe.start(PlannerNode, params={"algorithm": "astar", "pose_topic": "state/pose_map",
                                            "goal_topic": "plan/goal"})
    paths, statuses = probe.record("plan/path"), probe.record("status/planner")
    probe.tick(5.0)
    probe.publish("map", walled_box(6.0, 4.0, 0.05).to_msg())
    probe.publish("state/pose_map", msgs.PoseEstimate(pose=[1.0, 2.0, 0.0], map_to_odom=[1.0, 1.0, 0.0]))
    probe.publish("goal", msgs.Goal(x=5.0, y=2.0, goal_id=1))
    assert paths == [] and node.goal is None  # not its goal topic
    odom_goal = msgs.Goal(x=3.0, y=1.0, goal_id=2)
    odom_goal.header.frame = "odom"
    probe.publish("plan/goal", odom_goal)
    assert paths[-1].goal_id == 2 and paths[-1].poses[-1][:2] == pytest.approx((4.0, 2.0))
    elsewhere = msgs.Goal(x=3.0, y=1.0, goal_id=3)
    elsewhere.header.frame = "base_link"
    probe.publish("plan/goal", elsewhere)
    assert paths[-1].goal_id == 3 and len(paths[-1].poses) == 0  # refused like an unreachable goal
    assert statuses[-1].level == "warn" and "base_link" in statuses[-1].message
