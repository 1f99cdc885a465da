"""The fusion node: wheel encoders (+ compass, + GPS) → `state/pose` (EKF, frame `odom`).

    sensors/encoders → predict   cumulative wheel angles; each increment is one EKF prediction
    sensors/compass  → update    heading, with the variance the message carries (when the
                                 run's sensors include the compass: an add-on)
    sensors/gps      → update    x, y with the message's covariance (when they include GPS:
                                 the simulator only)
    initialpose      → reset     PoseEstimate: "the robot is here" (rviz's 2D Pose Estimate,
                                 robot_localization's set_pose): the odom pose becomes that
                                 pose, with its covariance, whichever frame it names
    state/pose       ← encoders  Odometry: pose, twist, 3×3 covariances; child base_link. It is
                                 also the odom → base_link transform. Sent after the encoder
                                 reading that completes each 1/`rate` s of sensor time, so the
                                 rate holds (in sim time) even when the process lags.
    status/<name>    ← 1 Hz      accepted / rejected / forced update counters

Which sensors are fused is the run's choice (the group's `sensors`, robot.toml's default set:
encoders, sonar and IR on the SBU robot, so odometry alone here), not a parameter of this node.

Start-up: the pose starts at the origin of `odom`, with the heading of the first compass
reading (and the position of the first GPS fix when GPS is fused), waiting at most
`init_wait` seconds for them; until then nothing is published. Without GPS and compass,
nothing but an `initialpose` tells the filter where the robot is: the scenario runner sends
the world's start pose, a user `omnizen pose set X Y YAW`. With GPS fused, `odom` is the
GPS frame (as robot_localization's odom instance with absolute positions): it no longer drifts,
but it may jump by a fix's correction. The maths lives in `omnizen.stack.estimation.fusion`.

Restart: with `state_file` set, the node writes its state there with every `state/pose`
(`omnizen.stack.estimation.checkpoint`). A node that finds one when it starts (its
predecessor was killed and the supervisor started it again) resumes from it at its first
encoder reading, integrating the wheel angles turned meanwhile, instead of starting at the
origin; an `initialpose` that arrives afterwards still resets it, being newer. A checkpoint
stamped after that first reading (sim time went back: another run's file) is ignored.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnizen.stack.core.geometry import FloatArray, wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import declare_robot, node_sensors
from omnizen.stack.estimation.checkpoint import PoseCheckpoint
from omnizen.stack.estimation.fusion import EKFParams, PoseEKF
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.clock import DataRate
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"


class FusionNode(Node):
    """EKF pose fusion; see the module docstring."""

    def __init__(self, name: str = "fusion", **kw: Any) -> None:
        super().__init__(name, **kw)
        spec = declare_robot(self)
        self.rate = self.declare_param("rate", 50.0, "Hz, state/pose output rate")
        sensors = node_sensors(self, spec)
        self.use_compass, self.use_gps = "compass" in sensors, "gps" in sensors
        self.init_wait = self.declare_param(
            "init_wait", 0.5, "s to wait for a first compass/GPS reading to set the start pose"
        )
        if not (self.rate > 0 and self.init_wait >= 0):
            raise ConfigError(f"node '{name}': rate must be > 0 and init_wait >= 0")
        # defaults: the robot description's sensor models (EKFParams.from_robot)
        params = self.declare_params(EKFParams, base=EKFParams.from_robot(spec))
        self.ekf = PoseEKF(params, OmniKinematics.from_robot(spec))

        self._angles: FloatArray | None = None  # last cumulative wheel angles
        self._stamp = math.nan  # stamp of the last encoder reading
        self._first_stamp = math.nan
        self._init_yaw: float | None = None
        self._init_xy: FloatArray | None = None
        self._publish_rate = DataRate(self.rate)  # state/pose on the encoders' time grid
        self.initialized = False
        self.encoder_restarts = 0
        self.state_file = self.declare_param(
            "state_file", "", "file the node keeps its last state in, to resume from after a restart ('': none)")
        self._resume = PoseCheckpoint.load(self.state_file) if self.state_file else None
        self.resumed = False

        self.pose_pub = self.publisher("state/pose", frame=ODOM_FRAME)
        self.status_pub = self.publisher(f"status/{name}", msgs.Status)
        self.subscribe("sensors/encoders", self.on_encoders)
        if self.use_compass:
            self.subscribe("sensors/compass", self.on_compass)
        if self.use_gps:
            self.subscribe("sensors/gps", self.on_gps)
        self.subscribe("initialpose", self.on_initial_pose)
        self.initial_poses = 0
        self.timer(1.0, self.on_status)

    # -- inputs ----------------------------------------------------------------------------

    def on_encoders(self, msg: msgs.Encoders) -> None:
        stamp, angles = msg.header.stamp, np.asarray(msg.angles, dtype=np.float64)
        if self._angles is None and self._resume is not None:
            self._resume_from(self._resume, stamp, angles)
        if self._angles is None or not stamp >= self._stamp:
            if self._angles is not None:  # the clock went back: a simulator reset
                self.encoder_restarts += 1
                self.initialized = False
                self._init_yaw = self._init_xy = None
            self._angles, self._stamp, self._first_stamp = angles, stamp, stamp
            self._publish_rate.reset()
            return
        if not self.initialized:
            self._try_initialize(stamp)
        if self.initialized and stamp > self._stamp:
            self.ekf.predict_wheels(angles - self._angles, stamp - self._stamp)
        self._angles, self._stamp = angles, stamp
        if self.initialized and self._publish_rate.due(stamp):
            self.publish_state()

    def _resume_from(self, cp: PoseCheckpoint, stamp: float, angles: FloatArray) -> None:
        """Take a predecessor's checkpoint as the state before the first reading (at `stamp`)."""
        self._resume = None
        if not (cp.stamp <= stamp and cp.wheel_angles.shape == angles.shape):
            self.log.warning("ignored a checkpoint from another run", file=self.state_file,
                             checkpoint_stamp=cp.stamp, first_reading=stamp)
            return
        self.ekf.reset(cp.pose, cp.covariance)
        self._angles, self._stamp = cp.wheel_angles, cp.stamp
        self.initialized = self.resumed = True
        self.log.info("resumed from the last state", x=round(float(cp.pose[0]), 3), y=round(float(cp.pose[1]), 3),
                      yaw=round(float(cp.pose[2]), 3), checkpoint_stamp=cp.stamp, gap_s=round(stamp - cp.stamp, 3))

    def on_compass(self, msg: msgs.Compass) -> None:
        if not self.initialized:
            self._init_yaw = msg.yaw
            return
        self.ekf.update_compass(msg.yaw, msg.variance)

    def on_gps(self, msg: msgs.Gps) -> None:
        if not self.initialized:
            self._init_xy = np.array([msg.x, msg.y])
            return
        self.ekf.update_gps([msg.x, msg.y], msg.covariance)

    def on_initial_pose(self, msg: msgs.PoseEstimate) -> None:
        pose = (float(msg.pose[0]), float(msg.pose[1]), wrap_angle(float(msg.pose[2])))
        cov = np.asarray(msg.covariance, dtype=np.float64)
        if not np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 0):
            cov = np.diag(np.square(self.ekf.params.initial_pose_std))
        self.ekf.reset(pose, cov)
        self.initialized = True
        self._resume = None  # a user's word is newer than any checkpoint
        self.initial_poses += 1
        self.log.info("initial pose set", x=pose[0], y=pose[1], yaw=pose[2], frame=msg.header.frame)
        if self._angles is not None:
            self.publish_state()

    def _try_initialize(self, stamp: float) -> None:
        have_all = (self._init_yaw is not None or not self.use_compass) and (
            self._init_xy is not None or not self.use_gps
        )
        if not (have_all or stamp - self._first_stamp >= self.init_wait):
            return
        xy = self._init_xy if self._init_xy is not None else np.zeros(2)
        yaw = self._init_yaw if self._init_yaw is not None else 0.0
        cov = np.diag(np.square(self.ekf.params.initial_pose_std))
        if self._init_xy is not None:
            cov[:2, :2] = np.eye(2) * self.ekf.params.gps_variance
        if self._init_yaw is not None:
            cov[2, 2] = self.ekf.params.compass_variance
        self.ekf.reset((xy[0], xy[1], yaw), cov)
        self.initialized = True
        self.log.info("initialized", x=float(xy[0]), y=float(xy[1]), yaw=float(yaw))

    # -- outputs ---------------------------------------------------------------------------

    def state_message(self) -> msgs.Odometry:
        return msgs.Odometry(
            child_frame=BASE_FRAME,
            pose=self.ekf.pose,
            twist=self.ekf.twist,
            pose_covariance=self.ekf.covariance,
            twist_covariance=self.ekf.twist_covariance,
        )

    def publish_state(self) -> None:
        self.pose_pub.publish(self.state_message(), stamp=self._stamp)
        if self.state_file and self._angles is not None:
            PoseCheckpoint(self._stamp, self.ekf.pose, self.ekf.covariance, self._angles).save(self.state_file)

    def on_status(self) -> None:
        counters: dict[str, float] = {
            "predictions": self.ekf.predictions,
            "rejected_predictions": self.ekf.rejected_predictions,
            "encoder_restarts": self.encoder_restarts,
            "initial_poses": self.initial_poses,
            "resumed": float(self.resumed),
        }
        for sensor, st in self.ekf.stats.items():
            counters[f"{sensor}_accepted"] = st.accepted
            counters[f"{sensor}_rejected"] = st.rejected
            counters[f"{sensor}_forced"] = st.forced
        level = "ok" if self.initialized else "warn"
        text = "tracking" if self.initialized else "waiting for sensors"
        self.status_pub.publish(
            msgs.Status(node=self.name, level=level, message=text, counters=counters)
        )
