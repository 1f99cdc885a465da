"""The kinematics node: body twist commands to wheel setpoints, encoders to wheel odometry.

    cmd/twist        → cmd/wheels   inverse kinematics, saturated, sent at a steady `rate`;
                                    zeros once cmd/twist has been silent for `deadman_timeout`
    sensors/encoders → odom/wheel   WheelOdometry: pose in `odom`, twist in `base_link`

All timing uses the node clock (sim time under the simulator), so the deadman behaves the same
at any speed-up. The maths lives in `omnizen.stack.core.kinematics`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.kinematics import OmniKinematics, WheelOdometry
from omnizen.stack.core.robot import declare_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"


class KinematicsNode(Node):
    """cmd/twist → cmd/wheels (with deadman); sensors/encoders → odom/wheel."""

    def __init__(self, name: str = "kinematics", **kw: Any) -> None:
        super().__init__(name, **kw)
        spec = declare_robot(self)
        self.rate = self.declare_param("rate", 50.0, "Hz, cmd/wheels output rate")
        self.deadman_timeout = self.declare_param(
            "deadman_timeout", 0.5, "s of cmd/twist silence (node clock) before sending zeros"
        )
        max_speed = self.declare_param(
            "max_wheel_speed", 0.0, "rad/s wheel speed limit; 0: the robot description's"
        )
        slip = self.declare_param("slip_variance", 1e-3, "rad² wheel-angle variance per rad turned")
        floor = self.declare_param("floor_variance_rate", 1e-6, "rad²/s wheel-angle variance floor")
        if not self.rate > 0 or not self.deadman_timeout > 0 or max_speed < 0:
            raise ConfigError(
                f"node '{name}': rate and deadman_timeout must be > 0 and max_wheel_speed >= 0"
            )

        self.kin = OmniKinematics.from_robot(spec)
        self.wheel_limit = float(max_speed) if max_speed > 0 else spec.max_wheel_speed
        self.odometry = WheelOdometry(self.kin, slip_variance=slip, floor_variance_rate=floor)

        self._twist: FloatArray = np.zeros(3)
        self._twist_received: float | None = None  # node-clock time of the last cmd/twist
        self._twist_stamp = -math.inf  # its header stamp: the data time it was computed for
        self._stopped = True  # the deadman state, for logging its transitions
        self.saturated = 0  # setpoints scaled down to the wheel limit

        self.wheels = self.publisher("cmd/wheels")
        self.odom = self.publisher("odom/wheel", frame=ODOM_FRAME)
        self.subscribe("cmd/twist", self.on_twist)
        self.subscribe("sensors/encoders", self.on_encoders)
        self.timer(1.0 / self.rate, self.on_tick)

    # -- commands ------------------------------------------------------------------------

    def on_twist(self, msg: msgs.Twist) -> None:
        self._twist = np.array([msg.vx, msg.vy, msg.wz])
        self._twist_received = self.now()
        self._twist_stamp = msg.header.stamp
        self.on_tick()  # forward at once: waiting for the next tick only adds latency

    def setpoint(self, now: float) -> FloatArray:
        """The wheel speeds to send at time `now`: the saturated command, or zeros if stale."""
        age = None if self._twist_received is None else now - self._twist_received
        # A negative age means the clock went back (simulator reset): treat as stale.
        fresh = age is not None and 0.0 <= age <= self.deadman_timeout
        if fresh == self._stopped:  # the deadman changes state
            self._stopped = not fresh
            self.log.info("deadman: stopping" if self._stopped else "deadman: commands resumed")
        if not fresh:
            return np.zeros(3)
        speeds, scale = self.kin.saturate(self.kin.inverse_body(self._twist), self.wheel_limit)
        if scale < 1.0:
            self.saturated += 1
        return speeds

    def on_tick(self) -> None:
        speeds = self.setpoint(self.now())
        # A live command keeps the stamp of the data it was computed from, so the simulator
        # can tell how far behind the whole control chain runs (sim/sim_node.py, ControlGate).
        # A stamp on another clock (or from the future) is replaced by now.
        now = self.now()
        live = not self._stopped and now - self.deadman_timeout <= self._twist_stamp <= now
        stamp = self._twist_stamp if live else None
        self.wheels.publish(msgs.WheelSpeeds(speeds=speeds), stamp=stamp)

    def on_shutdown(self) -> None:
        self.wheels.publish(msgs.WheelSpeeds(speeds=np.zeros(3)))

    # -- odometry ------------------------------------------------------------------------

    def on_encoders(self, msg: msgs.Encoders) -> None:
        if not self.odometry.update(msg.header.stamp, msg.angles):
            return
        est = self.odometry.estimate()
        self.odom.publish(
            msgs.Odometry(
                child_frame=BASE_FRAME,
                pose=est.pose,
                twist=est.twist,
                pose_covariance=est.covariance,
                twist_covariance=est.twist_covariance,
            ),
            stamp=est.stamp,
        )
