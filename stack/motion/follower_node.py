"""The path follower node: `plan/path` + pose + sonar/IR → `cmd/twist`, and its behaviour status.

    plan/path, state/pose (or state/pose_map), sensors/sonar, sensors/ir, goal (or
    `goal_topic`: where the planner's goals come from) → cmd/twist, behaviour/status
    (behaviour "follow_path")

Control runs on the pose stream (`PoseDrivenNode`, as the behaviour nodes). Twists are sent
while a path is followed (zeros while blocked), plus one zero twist when the path ends, so
other behaviours can drive when this one is idle. An empty path means "no path" from the
planner: the robot stops and the status outcome is no_path. A goal with command "stop"
stops it too. The maths is `omnizen.stack.motion.follower.PathFollower`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from omnizen.stack.estimation.pose_driven_node import PoseDrivenNode
from omnizen.stack.motion.follower import (
    BLOCKED,
    FOLLOWING,
    IDLE,
    REACHED,
    FollowerConfig,
    PathFollower,
)
from omnizen.stack.runtime import msgs

BEHAVIOUR = "follow_path"


class FollowerNode(PoseDrivenNode):
    """Drives the robot along the planned path (holonomic path following)."""

    def __init__(self, name: str = "follower", **kw: Any) -> None:
        super().__init__(name, **kw)
        config = self.declare_params(
            FollowerConfig, base=FollowerConfig(robot_radius=self.robot.chassis_radius)
        )
        goal_topic = self.declare_param("goal_topic", "goal", "goals (for their stop command)")
        self.follower = PathFollower(config)
        self.goal_id = 0
        self.outcome = ""
        self._last_state = ""
        self._last_status = -np.inf
        self._remaining = float("nan")

        self.subscribe("plan/path", self.on_path)
        self.subscribe("sensors/sonar", lambda m: self.on_ranges("sonar", m))
        self.subscribe("sensors/ir", lambda m: self.on_ranges("ir", m))
        self.subscribe(goal_topic, self.on_goal, msgs.Goal)

    # -- inputs ------------------------------------------------------------------------------
    def on_path(self, msg: msgs.Path) -> None:
        self.goal_id = msg.goal_id
        if len(msg.poses) == 0:
            self.follower.clear()
            self.outcome = "no_path"
        else:
            self.follower.set_path(msg.poses)
            self.outcome = ""
        self.publish_status(force=True)

    def on_ranges(self, ring: str, msg: msgs.Ranges) -> None:
        spec = self.robot.sonar if ring == "sonar" else self.robot.ir
        self.follower.observe_ranges(
            ring, msg.yaw, msg.ranges, msg.valid, msg.header.stamp, msg.cone, spec.mount_radius
        )

    def on_goal(self, msg: msgs.Goal) -> None:
        if msg.command == "stop" and self.follower.state in (FOLLOWING, BLOCKED):
            self.follower.clear()
            self.outcome = "aborted"
            self.twist_pub.publish(msgs.Twist())
            self.publish_status(force=True)

    # -- control -----------------------------------------------------------------------------
    def control_step(self, pose: np.ndarray, stamp: float) -> None:
        """One cycle on the pose at `stamp` (data time); the twist carries that stamp."""
        active = self.follower.state in (FOLLOWING, BLOCKED)
        out = self.follower.step(pose, stamp)
        self._remaining = out.remaining
        if out.state in (FOLLOWING, BLOCKED):
            self.twist_pub.publish(msgs.Twist(vx=out.vx, vy=out.vy, wz=out.wz), stamp=stamp)
        elif active:  # just reached (or dropped): one final stop
            self.twist_pub.publish(msgs.Twist())
        if out.state == REACHED and self.outcome == "":
            self.outcome = "reached"
        self.publish_status(message=out.reason)

    def on_watchdog(self) -> None:
        if not self.poses.alive(self.now()):
            if self.follower.state in (FOLLOWING, BLOCKED):
                self.twist_pub.publish(msgs.Twist())  # no pose: stand still
            self.publish_status(message="waiting for a pose")

    def publish_status(self, force: bool = False, message: str = "") -> None:
        state = self.follower.state
        now = self.now()
        if not force and state == self._last_state and now - self._last_status < 0.5:
            return
        if state != self._last_state and state == BLOCKED:
            self.log.info("blocked", reason=message)
        self._last_state, self._last_status = state, now
        goal = self.follower.path[-1, :2] if len(self.follower.path) else np.full(2, np.nan)
        remaining = self._remaining if state != IDLE else float("nan")
        self.status_pub.publish(
            msgs.BehaviourStatus(
                behaviour=BEHAVIOUR,
                state=state,
                outcome=self.outcome,
                goal_id=self.goal_id,
                goal=goal,
                distance_to_goal=remaining,
                message=message,
            )
        )
