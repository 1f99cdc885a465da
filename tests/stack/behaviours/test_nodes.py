"""The Bug2 and wall-follow nodes on isolated transports, callbacks called by hand."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from omnizen.stack.behaviours.bug2_node import Bug2Node
from omnizen.stack.behaviours.wallfollow_node import WallFollowNode
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.testing import isolated_transport

ROBOT = load_robot()


class Recorder:
    """Stands in for a TypedPublisher."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append(msg)


@pytest.fixture
def make() -> Iterator[Any]:
    made: list[Node] = []

    def build(cls: type[Node], **params: Any) -> Any:
        node = cls(transport=isolated_transport(), use_sim_time=True, params=params)
        node.clock.set_sim_time(10.0)
        node.twist_pub, node.status_pub = Recorder(), Recorder()
        made.append(node)
        return node

    yield build
    for n in made:
        n.close()


def odom(x: float, y: float, yaw: float = 0.0, stamp: float = 10.0) -> msgs.Odometry:
    m = msgs.Odometry(pose=[x, y, yaw])
    m.header.stamp = stamp
    return m


def ranges(r, valid, stamp: float) -> msgs.Ranges:
    m = msgs.Ranges(ranges=np.asarray(r, float), valid=np.asarray(valid, bool), yaw=np.zeros(len(r)))
    m.header.stamp = stamp
    return m


def free_ir(stamp: float) -> msgs.Ranges:
    return ranges([0.8] * 6, [False] * 6, stamp)


def goal(x: float, y: float, command: str = "go", goal_id: int = 1) -> msgs.Goal:
    return msgs.Goal(x=x, y=y, command=command, goal_id=goal_id)


def tick(node: Any, t: float) -> None:
    """One control period: a reading, then the pose stamped t (which runs the control step)."""
    node.clock.set_sim_time(t)
    node.on_ir(free_ir(t))
    node.on_pose(odom(*node._test_pose, stamp=t))
    node.on_watchdog()


def test_bug2_node_drives_to_a_goal_and_reports_its_state(make) -> None:
    node = make(Bug2Node)
    node.on_goal(goal(3.0, 0.0))  # before any pose: waits for one
    node.on_watchdog()
    assert node.twist_pub.sent == []
    assert node.status_pub.sent[-1].message == "waiting for a pose"
    node._test_pose = (0.0, 0.0, 0.0)
    for k in range(40):
        tick(node, 10.0 + 0.05 * k)
    twist = node.twist_pub.sent[-1]
    assert twist.vx > 0.1 or np.hypot(twist.vx, twist.vy) > 0.1  # heading for the goal
    status = node.status_pub.sent[-1]
    assert (status.behaviour, status.state, status.outcome, status.goal_id) == ("bug2", "motion_to_goal", "", 1)
    assert status.goal == pytest.approx([3.0, 0.0])
    assert status.distance_to_goal == pytest.approx(3.0)


def test_bug2_node_stop_command_aborts_and_sends_one_zero_twist(make) -> None:
    node = make(Bug2Node)
    node._test_pose = (0.0, 0.0, 0.0)
    node.on_pose(odom(0.0, 0.0))
    node.on_goal(goal(3.0, 0.0))
    for k in range(10):
        tick(node, 10.0 + 0.05 * k)
    node.on_goal(goal(0.0, 0.0, command="stop"))
    assert node.status_pub.sent[-1].outcome == "aborted"
    sent = len(node.twist_pub.sent)
    for k in range(10):
        tick(node, 11.0 + 0.05 * k)
    after = node.twist_pub.sent[sent:]
    assert len(after) == 1 and (after[0].vx, after[0].vy, after[0].wz) == (0.0, 0.0, 0.0)


def test_bug2_node_a_new_goal_pre_empts_and_the_old_one_is_reported_aborted(make) -> None:
    node = make(Bug2Node)
    node._test_pose = (0.0, 0.0, 0.0)
    node.on_pose(odom(0.0, 0.0))
    node.on_goal(goal(3.0, 0.0, goal_id=1))
    tick(node, 10.05)
    node.on_goal(goal(0.0, 3.0, goal_id=2))
    reports = [(s.goal_id, s.outcome) for s in node.status_pub.sent]
    assert (1, "aborted") in reports
    assert node.status_pub.sent[-1].goal_id == 2 and node.status_pub.sent[-1].outcome == ""


def test_bug2_node_a_goal_sent_again_does_not_restart_the_run(make) -> None:
    node = make(Bug2Node)
    node._test_pose = (0.0, 0.0, 0.0)
    node.on_pose(odom(0.0, 0.0))
    node.on_goal(goal(3.0, 0.0, goal_id=1))
    for k in range(10):
        tick(node, 10.0 + 0.05 * k)
    started = node.bug.started_at
    reports = len(node.status_pub.sent)
    node.on_goal(goal(3.0, 0.0, goal_id=1))  # the sender had not seen our status yet
    assert all(s.outcome != "aborted" for s in node.status_pub.sent[reports:])
    assert node.status_pub.sent[-1].goal_id == 1  # answered with the run's status
    assert node.bug.started_at == started
    node.on_goal(goal(2.0, 0.0, goal_id=1))  # same id, another place: a new goal
    assert (1, "aborted") in [(s.goal_id, s.outcome) for s in node.status_pub.sent[reports:]]


def test_a_stale_pose_stops_the_robot(make) -> None:
    node = make(Bug2Node, pose_timeout=0.3)
    node._test_pose = (0.0, 0.0, 0.0)
    node.on_pose(odom(0.0, 0.0))
    node.on_goal(goal(3.0, 0.0))
    for k in range(10):
        tick(node, 10.0 + 0.05 * k)
    node.clock.set_sim_time(11.0)  # no pose for 0.55 s
    node.on_watchdog()
    last = node.twist_pub.sent[-1]
    assert (last.vx, last.vy, last.wz) == (0.0, 0.0, 0.0)
    assert node.status_pub.sent[-1].message == "waiting for a pose"


def test_repeated_sonar_beams_are_not_remembered_twice(make) -> None:
    node = make(Bug2Node)
    node.on_pose(odom(0.0, 0.0))
    node.on_sonar(ranges([1.0, 2.0, 3.0], [True] * 3, 10.0))
    node.on_sonar(ranges([1.0, 2.0, 3.1], [True] * 3, 10.02))  # only the third beam pinged
    assert len(node.bug.memory.body_points((0, 0, 0), "sonar")) == 4


def test_wallfollow_node_reports_reached_and_stops_at_its_goal(make) -> None:
    node = make(WallFollowNode, autostart=True)
    node.on_start()
    node._test_pose = (0.0, 0.0, 0.0)
    for k in range(5):
        tick(node, 10.0 + 0.05 * k)
    assert node.status_pub.sent[-1].state == "seek"
    assert node.twist_pub.sent[-1].vx > 0.0
    node.on_goal(goal(0.1, 0.0))  # within goal_tolerance of where it stands
    tick(node, 10.5)
    status = node.status_pub.sent[-1]
    assert (status.behaviour, status.outcome, status.state) == ("wallfollow", "reached", "done")
    last = node.twist_pub.sent[-1]
    assert (last.vx, last.vy, last.wz) == (0.0, 0.0, 0.0)


def test_bad_parameters_are_config_errors(make) -> None:
    with pytest.raises(ConfigError, match="side"):
        make(Bug2Node, side="middle")
    with pytest.raises(ConfigError, match="pose_topic"):
        make(WallFollowNode, pose_topic="sim/truth")
    with pytest.raises(ConfigError, match="max_speed"):
        make(WallFollowNode, max_speed=-1.0)
