"""Where a node takes the robot's pose from: the `pose_topic` parameter every consumer shares.

    state/pose      fusion's EKF estimate, frame odom (Odometry)
    state/pose_map  the localizer's estimate, frame map (PoseEstimate)
    odom/wheel      raw wheel odometry, for groups that run no fusion (Odometry)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

POSE_TOPICS = ("state/pose", "state/pose_map", "odom/wheel")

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
