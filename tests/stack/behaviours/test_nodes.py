"""The Bug2 and wall-follow nodes on an in-memory bus: goals, poses and range readings in,
twists and behaviour statuses out, the watchdog timer driven by clock messages."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from omnizen.stack.behaviours.bug2_node import Bug2Node
from omnizen.stack.behaviours.wallfollow_node import WallFollowNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe

ORIGIN = (0.0, 0.0, 0.0)


class Rig:
    """A behaviour node on the probe's bus, started at sim time 10, and what it sends."""

    def __init__(self, probe: Probe, cls: type[Any], **params: Any) -> None:
        self.probe = probe
        self.node = probe.start(cls, params=params)
        self.twists, self.statuses = probe.record("cmd/twist"), probe.record("behaviour/status")
        probe.tick(10.0)

    def pose(self, pose: tuple[float, float, float] = ORIGIN) -> None:
        self.probe.publish("state/pose", msgs.Odometry(pose=list(pose)))

    def goal(self, x: float, y: float, command: str = "go", goal_id: int = 1) -> None:
        self.probe.publish("goal", msgs.Goal(x=x, y=y, command=command, goal_id=goal_id))

    def tick(self, t: float, pose: tuple[float, float, float] = ORIGIN) -> None:
        """One control period: the clock (the watchdog runs), a free IR reading, the pose."""
        self.probe.tick(t)
        self.probe.publish("sensors/ir", ranges([0.8] * 6, [False] * 6))
        self.pose(pose)

    def run(self, t0: float, periods: int) -> None:
        for k in range(periods):
            self.tick(t0 + 0.05 * k)


@pytest.fixture
def make(probe: Probe) -> Any:
    return lambda cls, **params: Rig(probe, cls, **params)


def ranges(r, valid) -> msgs.Ranges:
    return msgs.Ranges(ranges=np.asarray(r, float), valid=np.asarray(valid, bool), yaw=np.zeros(len(r)))


def stopped(twist: msgs.Twist) -> bool:
    return (twist.vx, twist.vy, twist.wz) == (0.0, 0.0, 0.0)


def test_bug2_node_drives_to_a_goal_and_reports_its_state(make) -> None:
    rig = make(Bug2Node)
    rig.goal(3.0, 0.0)  # before any pose: waits for one
    rig.probe.tick(10.05)
    assert rig.twists == []
    assert rig.statuses[-1].message == "waiting for a pose"
    rig.run(10.1, 40)
    twist = rig.twists[-1]
    assert twist.vx > 0.1 or np.hypot(twist.vx, twist.vy) > 0.1  # heading for the goal
    status = rig.statuses[-1]
    assert (status.behaviour, status.state, status.outcome, status.goal_id) == ("bug2", "motion_to_goal", "", 1)
    assert status.goal == pytest.approx([3.0, 0.0])
    assert status.distance_to_goal == pytest.approx(3.0)


def test_bug2_node_stop_command_aborts_and_sends_one_zero_twist(make) -> None:
    rig = make(Bug2Node)
    rig.pose()
    rig.goal(3.0, 0.0)
    rig.run(10.0, 10)
    rig.goal(0.0, 0.0, command="stop")
    assert rig.statuses[-1].outcome == "aborted"
    sent = len(rig.twists)
    rig.run(11.0, 10)
    after = rig.twists[sent:]
    assert len(after) == 1 and stopped(after[0])


def test_bug2_node_a_new_goal_pre_empts_and_the_old_one_is_reported_aborted(make) -> None:
    rig = make(Bug2Node)
    rig.pose()
    rig.goal(3.0, 0.0, goal_id=1)
    rig.tick(10.05)
    rig.goal(0.0, 3.0, goal_id=2)
    assert (1, "aborted") in [(s.goal_id, s.outcome) for s in rig.statuses]
    assert rig.statuses[-1].goal_id == 2 and rig.statuses[-1].outcome == ""


def test_bug2_node_a_goal_sent_again_does_not_restart_the_run(make) -> None:
    rig = make(Bug2Node)
    rig.pose()
    rig.goal(3.0, 0.0, goal_id=1)
    rig.run(10.0, 10)
    started = rig.node.bug.started_at
    reports = len(rig.statuses)
    rig.goal(3.0, 0.0, goal_id=1)  # the sender had not seen our status yet
    assert all(s.outcome != "aborted" for s in rig.statuses[reports:])
    assert rig.statuses[-1].goal_id == 1  # answered with the run's status
    assert rig.node.bug.started_at == started
    rig.goal(2.0, 0.0, goal_id=1)  # same id, another place: a new goal
    assert (1, "aborted") in [(s.goal_id, s.outcome) for s in rig.statuses[reports:]]


def test_a_stale_pose_stops_the_robot(make) -> None:
    rig = make(Bug2Node, pose_timeout=0.3)
    rig.pose()
    rig.goal(3.0, 0.0)
    rig.run(10.0, 10)
    assert not stopped(rig.twists[-1])
    rig.probe.tick(11.0)  # no pose for 0.55 s
    assert stopped(rig.twists[-1])
    assert rig.statuses[-1].message == "waiting for a pose"


def test_sonar_beams_are_remembered_once_each_on_the_pose_at_their_ping(make) -> None:
    rig = make(Bug2Node)
    for t, x in ((10.0, 0.0), (10.1, 0.1), (10.2, 0.2)):  # driving along x at 1 m/s
        rig.probe.publish("state/pose", msgs.Odometry(pose=[x, 0.0, 0.0]), stamp=t)
    # one cycle, sent at 10.1: the beams pinged at 10.025, 10.05, 10.075
    sonar = ranges([1.0, 2.0, 3.0], [True] * 3)
    sonar.beam_stamps = np.array([10.025, 10.05, 10.075])
    rig.probe.publish("sensors/sonar", sonar, stamp=10.1)
    spec = rig.node.robot.sonar
    along = (spec.mount_radius + np.array([1.0, 2.0, 3.0])) * np.cos(spec.yaw)  # robot.toml's boresights
    assert rig.node.bug.memory.points[:, 0] == pytest.approx(np.array([0.025, 0.05, 0.075]) + along)
    # The next message renews the third beam only: one new point
    again = ranges([1.0, 2.0, 3.1], [True] * 3)
    again.beam_stamps = np.array([10.025, 10.05, 10.175])
    rig.probe.publish("sensors/sonar", again, stamp=10.2)
    assert len(rig.node.bug.memory.body_points((0, 0, 0), "sonar")) == 4


def test_wallfollow_node_reports_reached_and_stops_at_its_goal(make) -> None:
    rig = make(WallFollowNode, autostart=True)  # starts following when the node starts
    rig.run(10.0, 5)
    assert rig.statuses[-1].state == "seek"
    assert rig.twists[-1].vx > 0.0
    rig.goal(0.1, 0.0)  # within goal_tolerance of where it stands
    rig.tick(10.5)
    status = rig.statuses[-1]
    assert (status.behaviour, status.outcome, status.state) == ("wallfollow", "reached", "done")
    assert stopped(rig.twists[-1])


def test_bad_parameters_are_config_errors(make) -> None:
    with pytest.raises(ConfigError, match="side"):
        make(Bug2Node, side="middle")
    with pytest.raises(ConfigError, match="pose_topic"):
        make(WallFollowNode, pose_topic="sim/truth")
    with pytest.raises(ConfigError, match="max_speed"):
        make(WallFollowNode, max_speed=-1.0)


def test_bug2_node_puts_a_map_goal_through_the_localizers_correction(make) -> None:
    rig = make(Bug2Node)
    rig.pose()
    goal = msgs.Goal(x=3.0, y=1.0, goal_id=1)
    goal.header.frame = "map"
    rig.probe.publish("goal", goal)  # no localizer: map and odom are one frame
    assert rig.statuses[-1].goal == pytest.approx([3.0, 1.0])
    # a localizer says odom sits 1 m along map's x, turned 90°: map (3, 1) is odom (1, -2)
    rig.probe.publish("state/pose_map", msgs.PoseEstimate(pose=np.array([1.0, 0.0, np.pi / 2]),
                                                          map_to_odom=np.array([1.0, 0.0, np.pi / 2])))
    goal = msgs.Goal(x=3.0, y=1.0, goal_id=2)
    goal.header.frame = "map"
    rig.probe.publish("goal", goal)
    assert rig.statuses[-1].goal_id == 2 and rig.statuses[-1].goal == pytest.approx([1.0, -2.0])
    odom_goal = msgs.Goal(x=3.0, y=1.0, goal_id=3)
    odom_goal.header.frame = "odom"
    rig.probe.publish("goal", odom_goal)  # already in the pose's frame: as sent
    assert rig.statuses[-1].goal_id == 3 and rig.statuses[-1].goal == pytest.approx([3.0, 1.0])


def test_a_goal_in_an_unknown_frame_is_rejected_and_the_run_goes_on(make) -> None:
    rig = make(Bug2Node)
    rig.pose()
    rig.goal(3.0, 0.0, goal_id=1)
    odd = msgs.Goal(x=0.0, y=3.0, goal_id=2)
    odd.header.frame = "base_link"
    rig.probe.publish("goal", odd)
    assert rig.statuses[-1].goal_id == 1 and rig.statuses[-1].goal == pytest.approx([3.0, 0.0])


def test_bug2_node_restarted_on_its_state_file_resumes_the_same_goal_only(make, tmp_path) -> None:
    state = tmp_path / "bug2.state"
    rig = make(Bug2Node, state_file=str(state))
    rig.pose()
    rig.goal(3.0, 0.0, goal_id=4)
    rig.run(10.0, 10)
    started = rig.node.bug.started_at
    rig.node.close()  # the process dies; the supervisor starts a new one on the same file
    again = make(Bug2Node, state_file=str(state))
    again.pose((0.5, 0.0, 0.0))
    again.goal(3.0, 0.0, goal_id=4)  # the runner sends the running goal again
    again.run(11.0, 4)
    bug = again.node.bug
    assert bug.status.goal_id == 4 and bug.started_at == started and np.allclose(bug.start, [0.0, 0.0])
    again.node.close()
    third = make(Bug2Node, state_file=str(state))
    third.pose((0.5, 0.0, 0.0))
    third.goal(0.0, 3.0, goal_id=5)  # another goal: a run of its own, from where the robot is
    third.run(12.0, 4)
    assert third.node.bug.status.goal_id == 5 and np.allclose(third.node.bug.start, [0.5, 0.0])
