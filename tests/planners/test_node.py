"""Planner node on an isolated transport: goals, maps and poses fed by hand."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from omnizen.planners.planner_node import PlannerNode
from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import isolated_transport


class Recorder:
    def __init__(self) -> None:
        self.sent: list[Any] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append(msg)


@pytest.fixture
def node():
    n = PlannerNode(
        transport=isolated_transport(), use_sim_time=True, params={"algorithm": "astar"}
    )
    n.clock.set_sim_time(5.0)
    n.path_pub, n.status_pub = Recorder(), Recorder()
    yield n
    n.close()


def _pose(x: float, y: float) -> msgs.Odometry:
    return msgs.Odometry(pose=[x, y, 0.0])


def test_plans_once_goal_map_and_pose_are_known(node):
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=3))
    assert node.path_pub.sent == []  # nothing to plan on yet
    node.on_map(walled_box(6.0, 4.0, 0.05).to_msg())
    node.on_pose(_pose(1.0, 2.0))
    path = node.path_pub.sent[-1]
    assert path.goal_id == 3 and len(path.poses) >= 2
    assert path.poses[0][:2] == pytest.approx((1.0, 2.0)) and path.poses[-1][:2] == pytest.approx(
        (5.0, 2.0)
    )
    assert node.status_pub.sent[-1].level == "ok"


def test_a_goal_sent_again_is_not_planned_again(node):
    node.on_map(walled_box(6.0, 4.0, 0.05).to_msg())
    node.on_pose(_pose(1.0, 2.0))
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=3))
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=3))  # repeated until acknowledged
    assert len(node.path_pub.sent) == 1
    node.on_goal(msgs.Goal(x=5.0, y=1.0, goal_id=3))  # another place: planned
    node.on_goal(msgs.Goal(x=5.0, y=1.0, goal_id=4))  # another id: planned
    assert len(node.path_pub.sent) == 3


def test_no_path_publishes_an_empty_path_and_a_warning(node):
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.9, 0.0, 3.1, 4.0)  # a wall right across
    node.on_map(grid.to_msg())
    node.on_pose(_pose(1.0, 2.0))
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=4))
    path = node.path_pub.sent[-1]
    assert path.goal_id == 4 and len(path.poses) == 0
    status = node.status_pub.sent[-1]
    assert status.level == "warn" and "no path" in status.message


def test_replans_when_the_map_blocks_the_path_and_when_the_follower_is_blocked(node):
    node.on_map(walled_box(6.0, 4.0, 0.05).to_msg())
    node.on_pose(_pose(1.0, 2.0))
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=5))
    first = node.path_pub.sent[-1].poses
    assert np.allclose(first[:, 1], 2.0)  # straight across
    node.on_map(walled_box(6.0, 4.0, 0.05).to_msg())  # same map: no re-plan
    assert len(node.path_pub.sent) == 1
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.9, 1.5, 3.1, 2.5)  # an obstacle appears on the path
    node.on_map(grid.to_msg())
    assert len(node.path_pub.sent) == 2
    second = node.path_pub.sent[-1].poses
    assert np.abs(second[:, 1] - 2.0).max() > 0.5  # goes around it
    blocked = msgs.BehaviourStatus(behaviour="follow_path", state="blocked", goal_id=5)
    node.clock.set_sim_time(10.0)
    node.on_status(blocked)
    assert len(node.path_pub.sent) == 3
    node.on_status(blocked)  # within replan_period: no storm of re-plans
    assert len(node.path_pub.sent) == 3
    node.on_status(
        msgs.BehaviourStatus(behaviour="follow_path", state="reached", outcome="reached", goal_id=5)
    )
    assert node.goal is None


def test_replans_when_the_map_takes_the_room_a_path_was_planned_with(node):
    node.on_map(walled_box(6.0, 4.0, 0.05).to_msg())
    node.on_pose(_pose(1.0, 2.0))
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=6))
    assert node.path_margin == 0.15  # the node's preferred margin: the room was there
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.95, 2.0 + 0.32, 3.05, 4.0)  # a wall's end 0.32 m beside the path
    node.on_map(grid.to_msg())
    assert len(node.path_pub.sent) == 2  # outside the footprint and the safety margin: re-planned all the same
    second = node.path_pub.sent[-1].poses[:, :2]
    t = np.linspace(0.0, 1.0, 50)[:, None, None]
    points = (second[:-1] + t * (second[1:] - second[:-1])).reshape(-1, 2)  # along every segment
    dx = np.maximum(np.abs(points[:, 0] - 3.0) - 0.05, 0.0)
    dy = np.maximum(2.32 - points[:, 1], 0.0)
    assert np.hypot(dx, dy).min() > 0.25 + 0.15 - 0.05  # the preferred room again (within a cell)
    node.on_map(grid.to_msg())  # the same map again: that path stands
    assert len(node.path_pub.sent) == 2


def test_stop_goal_sends_an_empty_path(node):
    node.on_map(walled_box(6.0, 4.0, 0.05).to_msg())
    node.on_pose(_pose(1.0, 2.0))
    node.on_goal(msgs.Goal(x=5.0, y=2.0, goal_id=6))
    node.on_goal(msgs.Goal(command="stop", goal_id=6))
    assert len(node.path_pub.sent[-1].poses) == 0 and node.goal is None


def test_rrtstar_node_and_bad_parameters():
    n = PlannerNode(
        transport=isolated_transport(), params={"algorithm": "rrtstar", "time_budget": 0.5}
    )
    try:
        n.path_pub, n.status_pub = Recorder(), Recorder()
        grid = walled_box(6.0, 4.0, 0.05)
        add_box(grid, 2.9, 0.0, 3.1, 2.5)
        n.on_map(grid.to_msg())
        n.on_pose(_pose(1.0, 1.0))
        n.on_goal(msgs.Goal(x=5.0, y=1.0, yaw=math.pi, goal_id=1))
        poses = n.path_pub.sent[-1].poses
        assert len(poses) >= 3 and poses[-1][2] == pytest.approx(math.pi)
    finally:
        n.close()
    with pytest.raises(ConfigError, match="algorithm"):
        PlannerNode(transport=isolated_transport(), params={"algorithm": "dijkstra"})
