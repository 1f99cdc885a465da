"""The localization node: Monte Carlo localization on a known map → `state/pose_map`.

    map (latched) or `map_file`  the known occupancy grid (ROS map_server YAML for the file)
    initialpose                  PoseEstimate: restart around that pose (CLI `omnizen pose set`, the ROS bridge)
    odom/wheel or state/pose     odometry (`odom_topic`): motion between measurement updates
    sensors/sonar, sensors/ir    Ranges rings (`use_sonar`, `use_ir`)
    sensors/scan                 LaserScan (`use_lidar`), thinned to `lidar_beams` beams
    state/pose_map    ← timer    PoseEstimate: best-cluster pose in `map`, its covariance, and
                                 the map → odom correction; the pose is carried forward by the
                                 odometry received since the last filter update
    status/<name>     ← 1 Hz     particles, updates, resamples, injected, converged (0 or 1;
                                 also sent at once when it changes, for the navigate node),
                                 jumps (the converged estimate moved to another hypothesis;
                                 also sent at once), symmetry (k: the map looks the same from
                                 k poses), ambiguous (1: k > 1 and no pose was given, so it
                                 cannot converge)

Every `1 / update_rate` s the latest unused reading of each sensor (each sonar: their pings
are a slot apart) joins one filter update
(which runs only once the robot has moved, see `localization.py`). Readings carry their own
stamps: the update happens at the newest one, and each older set is re-placed by the
odometry between its stamp and that instant (`Beams.moved`). The maths lives in
`omnizen.stack.estimation.localization` and `omnizen.stack.estimation.likelihood`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import load_map
from omnizen.stack.core.robot import declare_robot, node_sensors
from omnizen.stack.estimation.likelihood import Beams, robot_beam_models
from omnizen.stack.estimation.localization import MCLParams, MonteCarloLocalizer, TimedLocalizer
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

MAP_FRAME = "map"
ODOM_TOPICS = ("odom/wheel", "state/pose")


class LocalizationNode(Node):
    """MCL on a known map; see the module docstring."""

    def __init__(self, name: str = "localization", **kw: Any) -> None:
        super().__init__(name, **kw)
        spec = declare_robot(self)
        map_file = self.declare_param("map_file", "", "map YAML; empty: subscribe to `map`")
        odom_topic = self.declare_param(
            "odom_topic", "odom/wheel", f"odometry: one of {ODOM_TOPICS}"
        )
        self.rate = self.declare_param("rate", 20.0, "Hz, state/pose_map output rate")
        self.update_rate = self.declare_param("update_rate", 10.0, "Hz, filter update attempts")
        self.max_age = self.declare_param("max_age", 0.3, "s, oldest reading used in an update")
        fitted = node_sensors(self, spec)  # the run's sensors: a ring not fitted is not fused
        use = {
            topic: self.declare_param(f"use_{key}", True, f"fuse {topic} (if the run has it)") and key in fitted
            for key, topic in (("sonar", "sonar"), ("ir", "ir"), ("lidar", "scan"))
        }
        self.lidar_beams = self.declare_param("lidar_beams", 60, "scan beams used per update")
        init = self.declare_param("init", "global", "'global' (uniform) or 'pose' (initial_pose)")
        initial_pose = self.declare_param(
            "initial_pose", [0.0, 0.0, 0.0], "x, y, yaw for init='pose'"
        )
        initial_std = self.declare_param(
            "initial_std", [0.1, 0.1, 0.1], "m, m, rad for init='pose'"
        )
        seed = self.declare_param("seed", -1, "random seed; -1: from the OS")
        params = self.declare_params(  # the footprint clearance defaults to 0.8 robot radii
            MCLParams,
            base=MCLParams(clearance=0.8 * spec.chassis_radius, seed=seed if seed >= 0 else None),
        )
        if odom_topic not in ODOM_TOPICS:
            raise ConfigError(
                f"node '{name}': odom_topic must be one of {ODOM_TOPICS}, got {odom_topic!r}"
            )
        if init not in ("global", "pose"):
            raise ConfigError(f"node '{name}': init must be 'global' or 'pose', got {init!r}")
        if not (
            self.rate > 0 and self.update_rate > 0 and self.max_age > 0 and self.lidar_beams > 0
        ):
            raise ConfigError(f"node '{name}': rates, max_age and lidar_beams must be > 0")
        if len(initial_pose) != 3 or len(initial_std) != 3:
            raise ConfigError(f"node '{name}': initial_pose and initial_std need 3 values")

        self.spec = spec
        self.mcl_params = params  # (self.params is the node's own parameter table)
        self.models = robot_beam_models(spec)
        self.init = init
        self.initial_pose = np.asarray(initial_pose, dtype=np.float64)
        self.initial_cov = np.diag(np.square(np.asarray(initial_std, dtype=np.float64)))
        self.timed: TimedLocalizer | None = None  # exists once the map is known
        self._beam_times: dict[str, np.ndarray] = {}  # per ring, its last message's beam times
        self._reported = (False, 0)  # (converged, jumps) as last reported on the status topic

        self.pose_pub = self.publisher("state/pose_map", frame=MAP_FRAME)
        self.status_pub = self.publisher(f"status/{name}", msgs.Status)
        if map_file:
            self.set_map(load_map(map_file))
        else:
            self.subscribe("map", self.on_map)
        self.subscribe(odom_topic, self.on_odom)
        self.subscribe("initialpose", self.on_initialpose, msgs.PoseEstimate)
        if use["sonar"]:
            self.subscribe("sensors/sonar", lambda m: self.on_ring("sonar", m))
        if use["ir"]:
            self.subscribe("sensors/ir", lambda m: self.on_ring("ir", m))
        if use["scan"]:
            self.subscribe("sensors/scan", self.on_scan)
        self.timer(1.0 / self.update_rate, self.on_update)
        self.timer(1.0 / self.rate, self.on_tick)
        self.timer(1.0, self.on_status)

    # -- inputs ----------------------------------------------------------------------------

    def set_map(self, grid: GridMap) -> None:
        if self.timed is None:
            mcl = MonteCarloLocalizer(grid, self.mcl_params)
            if self.init == "pose":
                mcl.init_pose(self.initial_pose, self.initial_cov)
            self.timed = TimedLocalizer(mcl, self.max_age)
            self.log.info("map received, localizing", init=self.init, particles=len(mcl.particles))
        else:
            self.timed.mcl.set_map(grid)

    @property
    def mcl(self) -> MonteCarloLocalizer | None:
        return None if self.timed is None else self.timed.mcl

    def on_map(self, msg: msgs.OccupancyGrid) -> None:
        try:
            self.set_map(GridMap.from_msg(msg))
        except ConfigError as exc:  # a map it cannot localize on: keep the one it has
            self.reject("map", str(exc))

    def on_initialpose(self, msg: msgs.PoseEstimate) -> None:
        """Restart around a given pose (RViz's "2D Pose Estimate", through the ROS bridge)."""
        if self.timed is None:
            self.log.warning("initial pose ignored: no map yet")
            return
        cov = np.asarray(msg.covariance, dtype=np.float64)
        sym = 0.5 * (cov + cov.T)
        if not np.all(np.linalg.eigvalsh(sym) > 0):
            sym = self.initial_cov
        self.timed.mcl.init_pose(msg.pose, sym)
        self.log.info("reinitialized at a given pose", x=float(msg.pose[0]), y=float(msg.pose[1]))

    def on_odom(self, msg: msgs.Odometry) -> None:
        if self.timed is not None:
            self.timed.add_odom(msg.header.stamp, msg.pose)

    def on_ring(self, sensor: str, msg: msgs.Ranges) -> None:
        """A ring's beams measured since its last message, each set at its own stamp (a sonar
        message carries a cycle of pings a slot apart: one set per sonar)."""
        ring = self.spec.sonar if sensor == "sonar" else self.spec.ir
        groups = msg.measured_since(self._beam_times.get(sensor))
        self._beam_times[sensor] = msg.beam_times()
        if self.timed is None:
            return
        for stamp, use in groups:
            beams = Beams.from_ring(
                msg.ranges[use],
                msg.valid[use],
                msg.yaw[use],
                ring.mount_radius,
                msg.min_range,
                msg.max_range,
                msg.cone,
                self.models[sensor],
            )
            self.timed.add_beams(f"{sensor}{int(np.flatnonzero(use)[0])}", stamp, beams)

    def on_scan(self, msg: msgs.LaserScan) -> None:
        beams = Beams.from_scan(
            msg.angle_min,
            msg.angle_increment,
            msg.ranges,
            msg.range_min,
            msg.range_max,
            self.models["scan"],
            self.lidar_beams,
        )
        if self.timed is not None:
            self.timed.add_beams("scan", msg.header.stamp, beams)

    # -- filter and outputs ------------------------------------------------------------------

    def on_update(self) -> None:
        if self.timed is not None and self.timed.step() and (
            (self.timed.mcl.estimate().converged, self.timed.mcl.jumps) != self._reported
        ):
            self.on_status()  # a change of convergence, or a jump, is reported at once

    def estimate_message(self) -> msgs.PoseEstimate | None:
        """The current estimate: the filter's, carried forward to the latest odometry."""
        now = None if self.timed is None else self.timed.current()
        if now is None:
            return None
        _, pose, cov, correction = now
        return msgs.PoseEstimate(pose=pose, covariance=cov, map_to_odom=correction)

    def on_tick(self) -> None:
        now = None if self.timed is None else self.timed.current()
        if now is not None:
            stamp, pose, cov, correction = now
            self.pose_pub.publish(
                msgs.PoseEstimate(pose=pose, covariance=cov, map_to_odom=correction), stamp=stamp
            )

    def on_status(self) -> None:
        if self.timed is None:
            self.status_pub.publish(msgs.Status(node=self.name, level="warn", message="no map yet"))
            return
        m = self.timed.mcl
        est = m.estimate()
        counters: dict[str, float] = {
            "particles": len(m.particles),
            "updates": m.updates,
            "resamples": m.resamples,
            "injected": m.injected,
            "inject_probability": m.inject_probability,
            "cluster_mass": est.mass,
            "stale_readings": self.timed.stale,
            "std_xy": math.sqrt(max(float(np.linalg.eigvalsh(est.covariance[:2, :2])[-1]), 0.0)),
            "converged": float(est.converged),
            "jumps": float(m.jumps),
            "symmetry": float(m.symmetry),
            "ambiguous": float(m.ambiguous),
        }
        self._reported = (est.converged, m.jumps)
        level, text = ("ok", "localized") if est.converged else ("warn", "not converged")
        if m.ambiguous:
            text = f"the map looks the same from {m.symmetry} poses: give an initial pose"
        self.status_pub.publish(
            msgs.Status(node=self.name, level=level, message=text, counters=counters)
        )
