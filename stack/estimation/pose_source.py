"""Where a node takes the robot's pose from, and goals into that pose's frame.

    state/pose      fusion's EKF estimate, frame odom (Odometry)
    state/pose_map  the localizer's estimate, frame map (PoseEstimate)
    odom/wheel      raw wheel odometry, for groups that run no fusion (Odometry)

A goal names its frame (header.frame: `map`, `odom`; empty means `map`, the frame a user
gives places in, as rviz's goal tool does). `GoalFrames` puts it into the frame of the
node's pose: a `map` goal for a node on `odom` goes through the latest map → odom correction
that a localizer (or SLAM) publishes on `state/pose_map`. With none running, map and odom
are the same frame: the estimator was told the start pose in map coordinates
(`initialpose`), as robot_localization's set_pose does, so they coincide until something
corrects odom's drift.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from omnizen.stack.core.geometry import FloatArray, compose, inverse_pose
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

POSE_TOPICS = ("state/pose", "state/pose_map", "odom/wheel")
GOAL_FRAMES = ("map", "odom")

PoseMessage = msgs.Odometry | msgs.PoseEstimate


def declare_pose_topic(node: Node) -> str:
    """Declare the node's `pose_topic` parameter (default state/pose); refuse other topics."""
    topic: str = node.declare_param("pose_topic", "state/pose", f"robot pose, one of {POSE_TOPICS}")
    if topic not in POSE_TOPICS:
        raise ConfigError(f"node '{node.name}': pose_topic {topic!r}: expected one of {POSE_TOPICS}")
    return topic


def subscribe_pose(node: Node, topic: str, callback: Callable[[Any], None]) -> None:
    """Subscribe `callback` to `topic` (one of POSE_TOPICS) with the message type it carries."""
    node.subscribe(topic, callback, msgs.PoseEstimate if topic == "state/pose_map" else msgs.Odometry)


def pose_frame(topic: str) -> str:
    """The frame the poses on `topic` (one of POSE_TOPICS) are in."""
    return "map" if topic == "state/pose_map" else "odom"


class GoalFrames:
    """Puts goals into the frame of a node's pose (see the module docstring)."""

    def __init__(self, node: Node, pose_topic: str) -> None:
        self.frame = pose_frame(pose_topic)
        self.map_to_odom: FloatArray = np.zeros(3)  # T_map_odom: identity until a localizer says
        self.corrected = False  # a map -> odom correction has been heard
        if self.frame == "odom":
            node.subscribe("state/pose_map", self._on_pose_map, msgs.PoseEstimate)

    def _on_pose_map(self, msg: msgs.PoseEstimate) -> None:
        self.map_to_odom = np.asarray(msg.map_to_odom, dtype=np.float64).copy()
        self.corrected = True

    def to_pose_frame(self, goal: msgs.Goal) -> msgs.Goal:
        """The goal in the pose's frame (a copy when it moves; the same message otherwise).
        ValueError for a frame other than GOAL_FRAMES."""
        frame = goal.header.frame or "map"
        if frame not in GOAL_FRAMES:
            raise ValueError(f"goal frame {frame!r}: expected one of {GOAL_FRAMES}")
        if frame == self.frame or not self.corrected:
            return goal
        t = self.map_to_odom if frame == "map" else inverse_pose(self.map_to_odom)
        # frame map -> pose frame odom: p_odom = T_map_odom^-1 * p_map (and the reverse)
        t = inverse_pose(t)
        yaw = 0.0 if np.isnan(goal.yaw) else goal.yaw
        x, y, th = compose(t, [goal.x, goal.y, yaw])
        out = msgs.Goal(x=float(x), y=float(y), yaw=goal.yaw if np.isnan(goal.yaw) else float(th),
                        command=goal.command, goal_id=goal.goal_id)
        out.header.stamp, out.header.seq, out.header.frame = goal.header.stamp, goal.header.seq, self.frame
        return out
