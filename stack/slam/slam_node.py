"""The SLAM node: pose-graph SLAM on the robot's range sensors → map, pose and map → odom.

    state/pose (or odom/wheel)    odometry (`odom_topic`), frame odom
    sensors/sonar, sensors/ir     the rings the run has (multiscans of sparse echoes)
    sensors/scan                  a lidar, if fitted
    initialpose                   PoseEstimate: start a new graph there (frame map)
    map              ← 1 Hz       OccupancyGrid re-summed from the optimised keyframes (latched)
    state/pose_map   ← `rate`     PoseEstimate: pose in map, covariance, map → odom
    slam/loops                    LoopClosure: every closure tried, accepted or rejected
    status/<name>    ← 1 Hz       keyframes, matches, loops_accepted, loops_rejected, resets,
                                  converged (1 once the graph has started: navigate's gate)

The maths is `omnizen.stack.slam.slam.PoseGraphSlam`. No ground truth, GPS or compass is
read: the graph starts where it is told (or at the odom origin) and corrects odometry with
what the range sensors see.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from omnizen.stack.core.geometry import compose
from omnizen.stack.core.robot import declare_robot, node_sensors
from omnizen.stack.estimation.likelihood import Beams
from omnizen.stack.mapping.mapping import MapperConfig
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node
from omnizen.stack.slam.slam import LoopAttempt, PoseGraphSlam, SlamConfig, matching_models

ODOM_TOPICS = ("state/pose", "odom/wheel")


class SlamNode(Node):
    """Pose-graph SLAM; see the module docstring."""

    def __init__(self, name: str = "slam", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.robot = declare_robot(self)
        grid = self.declare_params(MapperConfig)
        origin_x = self.declare_param("origin_x", grid.origin[0], "m, x of the map's lower-left corner")
        origin_y = self.declare_param("origin_y", grid.origin[1], "m, y of the map's lower-left corner")
        fitted = node_sensors(self, self.robot)
        # Scan-to-map matching pays with a lidar. With three sonars and six IR rangers it
        # pulled the pose off in the simulator (0.22 m RMSE exploring the room where the
        # encoders alone stay within a few cm): there only verified loop closures correct.
        config = self.declare_params(SlamConfig, base=SlamConfig(footprint_radius=self.robot.chassis_radius,
                                                                 scan_match="lidar" in fitted))
        odom_topic = self.declare_param("odom_topic", "state/pose", f"odometry, one of {ODOM_TOPICS}")
        self.rate = self.declare_param("rate", 20.0, "Hz, state/pose_map output rate")
        self.publish_rate = self.declare_param("publish_rate", 1.0, "Hz, map publishing when changed")
        self.lidar_beams = self.declare_param("lidar_beams", 60, "scan beams used in matching")
        self.ir_rate = self.declare_param("ir_rate", 25.0, "Hz, IR readings used (of the ring's 50)")
        if odom_topic not in ODOM_TOPICS:
            raise ConfigError(f"node '{name}': odom_topic must be one of {ODOM_TOPICS}, got {odom_topic!r}")
        if not (self.rate > 0 and self.publish_rate > 0 and self.lidar_beams > 0 and self.ir_rate > 0):
            raise ConfigError(f"node '{name}': rate, publish_rate, lidar_beams and ir_rate must be > 0")
        self.slam = PoseGraphSlam(replace(config, grid=replace(grid, origin=(origin_x, origin_y, 0.0))))
        self.models = matching_models(self.robot)
        self._beam_times: dict[str, np.ndarray] = {}
        self._last_ir = -math.inf
        self._published_version = -1
        self._loops_sent = 0

        self.map_pub = self.publisher("map", frame="map")
        self.pose_pub = self.publisher("state/pose_map", frame="map")
        self.loop_pub = self.publisher("slam/loops", frame="map")
        self.status_pub = self.publisher(f"status/{name}", msgs.Status)
        self.compute_s = 0.0  # CPU seconds spent in this node's callbacks (its real-time budget)
        self._first_stamp: float | None = None
        self.subscribe(odom_topic, self._timed(self.on_odom), msgs.Odometry)
        self.subscribe("initialpose", self.on_initialpose, msgs.PoseEstimate)
        if "sonar" in fitted:
            self.subscribe("sensors/sonar", self._timed(lambda m: self.on_ring("sonar", m)))
        if "ir" in fitted:
            self.subscribe("sensors/ir", self._timed(lambda m: self.on_ring("ir", m)))
        if "lidar" in fitted:
            self.subscribe("sensors/scan", self._timed(self.on_scan))
        self.timer(1.0 / self.rate, self._timed(self.on_tick))
        self.timer(1.0 / self.publish_rate, self._timed(self.on_publish))
        self.timer(1.0, self.on_status)

    def _timed(self, callback: Callable[..., None]) -> Callable[..., None]:
        """`callback`, with the CPU time it takes added to `compute_s`."""
        def run(*args: object) -> None:
            start = time.thread_time()
            try:
                callback(*args)
            finally:
                self.compute_s += time.thread_time() - start
        return run

    # -- inputs ----------------------------------------------------------------------------
    def on_initialpose(self, msg: msgs.PoseEstimate) -> None:
        """A new graph, starting at the given pose (frame map; an odom pose goes through the
        current map → odom)."""
        pose = np.asarray(msg.pose, dtype=np.float64)
        if msg.header.frame == "odom":
            pose = compose(self.slam.map_to_odom(), pose)
        cov = np.asarray(msg.covariance, dtype=np.float64)
        sym = 0.5 * (cov + cov.T)
        self.slam.reset(pose, sym if np.all(np.linalg.eigvalsh(sym) > 0) else None)
        self._beam_times.clear()
        self._last_ir = -math.inf
        self.log.info("new map from a given start pose", x=float(pose[0]), y=float(pose[1]),
                      yaw=float(pose[2]))

    def on_odom(self, msg: msgs.Odometry) -> None:
        if self._first_stamp is None:
            self._first_stamp = msg.header.stamp
        self.slam.add_odometry(msg.header.stamp, msg.pose)
        if len(self.slam.loops) > self._loops_sent:
            self._send_loops()

    def on_ring(self, ring: str, msg: msgs.Ranges) -> None:
        spec = self.robot.sonar if ring == "sonar" else self.robot.ir
        if len(msg.ranges) != spec.count:
            return
        if ring == "ir":  # 6 mm apart at 0.3 m/s: every other reading is plenty, at half the cost
            if msg.header.stamp - self._last_ir < 0.999 / self.ir_rate:
                return
            self._last_ir = msg.header.stamp
        groups = msg.measured_since(self._beam_times.get(ring))
        self._beam_times[ring] = msg.beam_times()
        for stamp, use in groups:
            beams = Beams.from_ring(msg.ranges[use], msg.valid[use], msg.yaw[use], spec.mount_radius,
                                    msg.min_range, msg.max_range, msg.cone, self.models[ring])
            self.slam.add_ring(ring, stamp, spec, msg.ranges, msg.valid, use, beams)

    def on_scan(self, msg: msgs.LaserScan) -> None:
        angles = msg.angle_min + msg.angle_increment * np.arange(len(msg.ranges))
        beams = Beams.from_scan(msg.angle_min, msg.angle_increment, msg.ranges, msg.range_min,
                                msg.range_max, self.models["scan"], self.lidar_beams)
        self.slam.add_scan(msg.header.stamp, angles, msg.ranges, msg.range_min, msg.range_max, beams)

    # -- outputs ---------------------------------------------------------------------------
    def _send_loops(self) -> None:
        for attempt in self.slam.loops[self._loops_sent:]:
            self.loop_pub.publish(self._loop_message(attempt))
        self._loops_sent = len(self.slam.loops)
        self.on_status()

    def _loop_message(self, a: LoopAttempt) -> msgs.LoopClosure:
        return msgs.LoopClosure(current=a.current, match=a.match, current_stamp=a.current_stamp,
                                match_stamp=a.match_stamp, relative=a.relative, covariance=a.covariance,
                                score=a.fit, accepted=a.accepted, reason=a.reason,
                                accepted_total=self.slam.accepted, rejected_total=self.slam.rejected)

    def on_tick(self) -> None:
        now = self.slam.pose()
        if now is None:
            return
        stamp, pose, cov = now
        self.pose_pub.publish(msgs.PoseEstimate(pose=pose, covariance=cov, map_to_odom=self.slam.map_to_odom()),
                              stamp=stamp)

    def on_publish(self) -> None:
        if self.slam.map_version == self._published_version or not self.slam.started:
            return
        self._published_version = self.slam.map_version
        self.map_pub.publish(self.slam.grid().to_msg())

    def on_status(self) -> None:
        s = self.slam
        counters = {"keyframes": float(len(s.keyframes)), "matches": float(s.matches),
                    "loops_accepted": float(s.accepted), "loops_rejected": float(s.rejected),
                    "odom_resets": float(s.odom_resets), "skipped_readings": float(s.skipped),
                    # the navigate node's gate (localizer_status = "status/slam"): the map pose
                    # is meaningful once the graph has started
                    "converged": float(s.started)}
        counters["compute_s"] = self.compute_s
        if self._first_stamp is not None and self.compute_s > 0:
            # sim (or wall) seconds of odometry handled per CPU second of this node
            counters["realtime_factor"] = (s.history.latest_stamp - self._first_stamp) / self.compute_s
        now = s.pose()
        if now is not None:
            counters["std_xy"] = math.sqrt(max(float(np.linalg.eigvalsh(now[2][:2, :2])[-1]), 0.0))
        self.status_pub.publish(msgs.Status(node=self.name, level="ok" if s.started else "warn",
                                            message="mapping" if s.started else "no odometry yet",
                                            counters=counters))
