"""The mapper node: range readings on the fused pose → the occupancy grid on `map`.

    sensors/sonar, sensors/ir, sensors/scan  +  state/pose (or state/pose_map)
        → map   (OccupancyGrid, latched, at `publish_rate` when it changed; `map_topic`)

Each reading (each range beam: `Ranges.beam_stamps`) is placed on the pose at its own stamp, interpolated in a short pose history
(or carried forward from the newest pose by at most `max_pose_lag`; readings outside that
are skipped and counted). The maths is
`omnizen.stack.mapping.mapping.OccupancyMapper`; sensor geometry comes from the robot description.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from omnizen.stack.core.robot import declare_robot, node_sensors
from omnizen.stack.estimation.pose_history import PoseHistory
from omnizen.stack.estimation.pose_source import declare_pose_topic, subscribe_pose
from omnizen.stack.mapping.mapping import NO_ECHO_POLICIES, MapperConfig, OccupancyMapper
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node


class MapperNode(Node):
    """Builds the occupancy grid from sonar, IR and (optional) lidar on the fused pose."""

    def __init__(self, name: str = "mapper", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.robot = declare_robot(self)
        declared = self.declare_params(MapperConfig)
        origin_x = self.declare_param("origin_x", declared.origin[0], "m, x of the map's lower-left corner")
        origin_y = self.declare_param("origin_y", declared.origin[1], "m, y of the map's lower-left corner")
        no_echo = {
            ring: self.declare_param(
                f"no_echo_{ring}",
                getattr(declared, ring).no_echo,
                f"{ring} readings without an echo: one of {NO_ECHO_POLICIES}",
            )
            for ring in ("sonar", "ir", "lidar")
        }
        self.pose_topic = declare_pose_topic(self)
        self.publish_rate = self.declare_param(
            "publish_rate", 1.0, "Hz, map publishing when changed"
        )
        self.max_pose_lag = self.declare_param("max_pose_lag", 0.2, "s, newest pose age allowed")
        fitted = node_sensors(self, self.robot)  # the run's sensors: a ring not fitted is not mapped
        self.use_sonar = self.declare_param("use_sonar", True, "map sonar readings (if the run has them)") \
            and "sonar" in fitted
        self.use_ir = self.declare_param("use_ir", True, "map IR readings (if the run has them)") and "ir" in fitted
        self.use_scan = self.declare_param("use_scan", True, "map lidar scans (if the run has a lidar)") \
            and "lidar" in fitted
        self.clear_footprint = self.declare_param(
            "clear_footprint", True, "mark the robot's footprint free"
        )
        self.frame = self.declare_param("frame", "map", "frame id of the published map")
        self.map_topic = self.declare_param(
            "map_topic", "map", "where the map goes (another topic for a second mapper beside SLAM)")
        if not self.publish_rate > 0 or not self.max_pose_lag > 0:
            raise ConfigError(f"node '{name}': publish_rate and max_pose_lag must be > 0")
        try:
            config = replace(
                declared,
                origin=(origin_x, origin_y, 0.0),
                sonar=replace(declared.sonar, no_echo=no_echo["sonar"]),
                ir=replace(declared.ir, no_echo=no_echo["ir"]),
                lidar=replace(declared.lidar, no_echo=no_echo["lidar"]),
            )
        except ValueError as exc:
            raise ConfigError(f"node '{name}': {exc}") from exc
        self.mapper = OccupancyMapper(config)
        self.poses = PoseHistory(horizon=2.0, max_extrapolation=self.max_pose_lag)
        self._dirty = True
        self._beam_times: dict[str, np.ndarray] = {}  # per ring, its last message's beam times
        self.skipped = 0  # readings without a recent enough pose
        self.mismatched = 0  # range messages whose sensor count differs from the robot description

        self.map_pub = self.publisher(self.map_topic, msgs.OccupancyGrid, frame=self.frame, latched=True)
        subscribe_pose(self, self.pose_topic, self.on_pose)
        if self.use_sonar:
            self.subscribe("sensors/sonar", lambda m: self.on_ranges("sonar", m))
        if self.use_ir:
            self.subscribe("sensors/ir", lambda m: self.on_ranges("ir", m))
        if self.use_scan:
            self.subscribe("sensors/scan", self.on_scan)
        self.timer(1.0 / self.publish_rate, self.on_publish)

    # -- inputs ------------------------------------------------------------------------------
    def on_pose(self, msg: msgs.Odometry | msgs.PoseEstimate) -> None:
        self.poses.add_message(msg)
        if self.clear_footprint:
            self.mapper.clear_footprint(np.asarray(msg.pose, dtype=np.float64), self.robot.chassis_radius)
            self._dirty = True

    def _pose_for(self, stamp: float) -> np.ndarray | None:
        pose = self.poses.at(stamp) if stamp - self.poses.latest_stamp <= self.max_pose_lag else None
        if pose is None:
            self.skipped += 1
        return pose

    def on_ranges(self, ring: str, msg: msgs.Ranges) -> None:
        """A sonar or IR message; `ring` is "sonar" or "ir" (geometry from the robot description)."""
        spec = self.robot.sonar if ring == "sonar" else self.robot.ir
        if len(msg.ranges) != spec.count:
            self.mismatched += 1
            return
        ranges = np.asarray(msg.ranges, dtype=np.float64)
        valid = np.asarray(msg.valid, dtype=bool)
        # Each beam once, on the pose at its own measurement time (a sonar message carries a
        # cycle of pings a slot apart).
        groups = msg.measured_since(self._beam_times.get(ring))
        self._beam_times[ring] = msg.beam_times()
        for stamp, use in groups:
            pose = self._pose_for(stamp)
            if pose is None:
                continue
            self.mapper.update_ranges(pose, spec, ranges, valid, use=use)
            self._dirty = True

    def on_scan(self, msg: msgs.LaserScan) -> None:
        pose = self._pose_for(msg.header.stamp)
        if pose is None:
            return
        angles = msg.angle_min + msg.angle_increment * np.arange(len(msg.ranges))
        self.mapper.update_scan(pose, angles, msg.ranges, msg.range_min, msg.range_max)
        self._dirty = True

    # -- output ------------------------------------------------------------------------------
    def grid_message(self) -> msgs.OccupancyGrid:
        return self.mapper.to_gridmap().to_msg()

    def on_publish(self) -> None:
        if not self._dirty:
            return
        self._dirty = False
        self.map_pub.publish(self.grid_message())
