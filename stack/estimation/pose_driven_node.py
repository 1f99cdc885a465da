"""A node that drives the robot on the pose stream: the base of the behaviour and follower nodes.

    state/pose (or state/pose_map, odom/wheel) → cmd/twist, behaviour/status

Control runs at `rate` in the poses' own time (`DataRate`): `control_step(pose, stamp)` is
called for the pose it rests on, and stamps its twist with that pose's stamp. The recent
poses are kept (`PoseFeed`) so that readings can be placed on the pose at their own stamps.
A timer at `rate` on the node clock is only the watchdog: `on_watchdog()` must stop the
robot when `poses.alive(now)` says the pose stream has fallen silent.

Parameters: robot, rate, pose_topic, pose_timeout.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.robot import declare_robot
from omnizen.stack.estimation.pose_history import PoseFeed
from omnizen.stack.estimation.pose_source import PoseMessage, declare_pose_topic, subscribe_pose
from omnizen.stack.runtime.clock import DataRate
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node


class PoseDrivenNode(Node):
    """Base of the nodes that command the robot; see the module docstring."""

    def __init__(self, name: str, **kw: Any) -> None:
        super().__init__(name, **kw)
        self.robot = declare_robot(self)
        self.rate = self.declare_param("rate", 20.0, "Hz, control rate")
        self.pose_topic = declare_pose_topic(self)
        self.pose_timeout = self.declare_param("pose_timeout", 0.5, "s; an older pose stops the robot")
        if not (self.rate > 0 and self.pose_timeout > 0):
            raise ConfigError(f"node '{name}': rate and pose_timeout must be > 0")
        self.poses = PoseFeed(self.pose_timeout)
        self._control_rate = DataRate(self.rate)
        self.twist_pub = self.publisher("cmd/twist", frame="base_link")
        self.status_pub = self.publisher("behaviour/status")
        subscribe_pose(self, self.pose_topic, self.on_pose)
        self.timer(1.0 / self.rate, self.on_watchdog)

    def on_pose(self, msg: PoseMessage) -> None:
        self.poses.add_message(msg, self.now())
        if self._control_rate.due(msg.header.stamp):
            self.control_step(np.asarray(msg.pose, dtype=np.float64), msg.header.stamp)

    def control_step(self, pose: FloatArray, stamp: float) -> None:
        """One control cycle on the pose at `stamp` (data time)."""
        raise NotImplementedError

    def on_watchdog(self) -> None:
        """Every 1/rate s of node time: stop the robot if the poses have stopped."""
        raise NotImplementedError
