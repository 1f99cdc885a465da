"""The navigate node on an in-memory bus: a goal held while it turns on the spot, released on
`plan/goal` once the localizer's status has said converged for the settle time, the path
follower's outcome relayed, stops passed on, an ambiguous map given up at once."""

from __future__ import annotations

import numpy as np
import pytest

from omnizen.stack.behaviours.navigate_node import NavigateNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe


class Rig:
    """A navigate node on odometry, started at sim time 10, and what it sends."""

    def __init__(self, probe: Probe, **params) -> None:
        self.probe = probe
        self.node = probe.start(NavigateNode, params={"pose_topic": "odom/wheel", "settle_time": 1.0,
                                                          "settle_distance": 0.0, **params})
        self.twists, self.statuses = probe.record("cmd/twist"), probe.record("behaviour/status")
        self.released = probe.record("plan/goal", msgs.Goal)
        self.yaw = 0.0
        probe.tick(10.0)

    def goal(self, goal_id: int = 1, command: str = "go", frame: str = "") -> None:
        msg = msgs.Goal(x=4.0, y=3.0, command=command, goal_id=goal_id)
        msg.header.frame = frame
        self.probe.publish("goal", msg)

    def localizer(self, converged: bool, ambiguous: bool = False) -> None:
        self.probe.publish("status/localization", msgs.Status(
            node="localization", counters={"converged": float(converged), "ambiguous": float(ambiguous)}))

    def follower(self, goal_id: int = 1, outcome: str = "", state: str = "following") -> None:
        self.probe.publish("behaviour/status", msgs.BehaviourStatus(
            behaviour="follow_path", state=state, outcome=outcome, goal_id=goal_id, distance_to_goal=2.5,
            message="on the path"))

    def run(self, seconds: float) -> None:
        """Control periods of 0.05 s: clock, a free IR reading, the odometry (turning as told)."""
        for _ in range(round(seconds / 0.05)):
            self.probe.tick(self.probe.time + 0.05)
            self.probe.publish("sensors/ir", msgs.Ranges(ranges=np.full(6, 0.8), valid=np.zeros(6, bool),
                                                         yaw=np.zeros(6)))
            if self.twists:
                self.yaw += 0.05 * self.twists[-1].wz
            self.probe.publish("odom/wheel", msgs.Odometry(pose=[0.0, 0.0, self.yaw]))

    @property
    def last(self) -> msgs.BehaviourStatus:
        """The navigate node's last status (the rig's own follower statuses left out)."""
        return [s for s in self.statuses if s.behaviour == "navigate"][-1]


@pytest.fixture
def rig(probe: Probe) -> Rig:
    return Rig(probe)


def test_holds_the_goal_and_turns_on_the_spot_until_localized_then_releases_it(rig: Rig) -> None:
    rig.goal(goal_id=7)
    rig.run(2.0)
    assert rig.released == []  # held
    assert rig.twists[-1].wz > 0.5 and rig.twists[-1].vx == rig.twists[-1].vy == 0.0
    assert (rig.last.behaviour, rig.last.state, rig.last.goal_id) == ("navigate", "spin", 7)
    assert np.isnan(rig.last.distance_to_goal)  # where the goal is from here is not known yet
    rig.localizer(True)
    rig.run(0.5)
    assert rig.released == []  # converged, but not for the settle time yet
    rig.localizer(False)
    rig.localizer(True)
    rig.run(1.2)
    assert len(rig.released) == 1
    goal = rig.released[0]
    assert (goal.x, goal.y, goal.goal_id, goal.header.frame) == (4.0, 3.0, 7, "map")  # no frame: map
    assert rig.last.state == "navigating" and "localized after" in rig.last.message
    sent = len(rig.twists)
    rig.run(1.0)
    assert len(rig.twists) == sent and rig.twists[-1].wz == 0.0  # one stop, then cmd/twist is the follower's
    rig.follower(goal_id=6, outcome="reached")  # another goal's: not ours
    rig.follower(goal_id=7)
    assert rig.last.outcome == "" and rig.last.distance_to_goal == 2.5
    rig.follower(goal_id=7, outcome="reached", state="reached")
    assert (rig.last.state, rig.last.outcome) == ("done", "reached")


def test_the_goal_frame_is_passed_on(rig: Rig) -> None:
    rig.goal(frame="odom")
    rig.localizer(True)
    rig.run(1.2)
    assert rig.released[-1].header.frame == "odom"


def test_a_repeated_goal_does_not_restart_and_a_stop_is_passed_on(rig: Rig) -> None:
    rig.goal(goal_id=2)
    rig.localizer(True)
    rig.run(1.2)
    rig.goal(goal_id=2)  # sent again before the sender saw the status
    assert len(rig.released) == 1 and rig.last.state == "navigating"
    rig.goal(goal_id=2, command="stop")
    assert rig.released[-1].command == "stop" and rig.last.outcome == "aborted"


def test_a_lost_localizer_withdraws_the_goal_and_a_found_one_releases_it_again(rig: Rig) -> None:
    rig.goal(goal_id=5)
    rig.localizer(True)
    rig.run(1.2)
    assert rig.last.state == "navigating" and len(rig.released) == 1
    rig.localizer(False)
    rig.run(1.1)
    rig.localizer(False)  # the localizer's next report: still lost after lost_time
    assert rig.released[-1].command == "stop" and rig.released[-1].goal_id == 5
    assert rig.last.state == "wander" and "again 1x" in rig.last.message
    rig.run(0.5)
    assert rig.twists[-1] != msgs.Twist()  # looking around again
    rig.follower(goal_id=5, outcome="aborted", state="idle")  # the follower's answer to the stop
    assert rig.last.outcome == ""
    rig.localizer(True)
    rig.run(1.2)
    again = rig.released[-1]
    assert (again.command, again.goal_id, again.x, again.y) == ("go", 5, 4.0, 3.0)
    assert rig.last.state == "navigating"


def test_an_ambiguous_map_is_given_up_at_once(rig: Rig) -> None:
    rig.goal()
    rig.run(0.5)
    rig.localizer(False, ambiguous=True)
    assert (rig.last.state, rig.last.outcome) == ("done", "not_localized")
    assert "looks the same" in rig.last.message
    rig.run(0.5)
    assert rig.twists[-1].wz == 0.0 and rig.released == []


def test_bad_parameters() -> None:
    with pytest.raises(ConfigError, match="odometry"):
        NavigateNode(bus=MemoryBus(), params={"pose_topic": "state/pose_map"})
    with pytest.raises(ConfigError, match="plan_goal_topic"):
        NavigateNode(bus=MemoryBus(), params={"pose_topic": "odom/wheel", "plan_goal_topic": "goal"})
