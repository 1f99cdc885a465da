"""Holonomic path following: follow a planned path, output body-frame twists (vx, vy, wz).

Translation and heading are independent (the base is omnidirectional):
- translation follows the path tangent `lead` metres ahead of the robot's projection on the
  path, plus cross_track_gain × the offset back to the path (so it does not cut inside
  curves, as chasing a distant look-ahead point would), then heads straight for the goal for
  the last `lead` metres; speed is capped by max_speed, by √(2·a·remaining) so it can
  stop at the goal, and by position_gain × remaining for the final approach;
- heading tracks the path tangent at the look-ahead point (mode "tangent") and turns to the
  final pose's yaw for the last `lookahead` metres, or holds the final yaw all along ("goal").
Velocity changes are limited by max_accel (translation, as a vector) and max_yaw_accel.

Safety: range readings (sonar/IR) are fed in with their stamps and mount radius. Each fresh,
valid echo is placed in the body frame (for a cone: at its axis and both edges, since the echo
may come from anywhere across it). If one lies in the corridor the robot sweeps moving
straight on (half-width robot_radius + corridor_margin) and the robot would touch it within
`stop_distance` of travel, the follower stops at once (no ramp) and stays "blocked" until a
new path is set. (A bearing cone test would miss an obstacle 30° off the motion direction,
where a 0.25 m robot still hits it, and this robot has only one forward-facing IR.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]

IDLE, FOLLOWING, BLOCKED, REACHED = "idle", "following", "blocked", "reached"
HEADING_MODES = ("tangent", "goal")


@dataclass(frozen=True)
class FollowerConfig:
    lookahead: float = param(0.4, "m: heading reference ahead on the path; final approach distance")
    lead: float = 0.05  # m: the translation follows the tangent this far ahead of the robot
    cross_track_gain: float = 3.0  # 1/s: pull back onto the path
    max_speed: float = param(0.35, "m/s")
    max_accel: float = param(0.6, "m/s²")
    max_yaw_rate: float = param(1.5, "rad/s")
    max_yaw_accel: float = 4.0  # rad/s²
    yaw_gain: float = 2.5  # 1/s
    position_gain: float = 1.5  # 1/s, final approach
    goal_tolerance: float = param(0.05, "m")
    yaw_tolerance: float = param(0.05, "rad")
    heading_mode: str = param("tangent", f"one of {HEADING_MODES}")
    stop_distance: float = param(0.2, "m of travel to an echo in the way that stops the robot")
    robot_radius: float = 0.25  # m, the footprint that sweeps the corridor
    corridor_margin: float = 0.02  # m added to the corridor's half-width (< the planner's margin)
    reading_max_age: float = param(0.3, "s; older readings are ignored")
    min_moving_speed: float = 0.02  # m/s; below this the motion direction is the look-ahead

    def __post_init__(self) -> None:
        if self.heading_mode not in HEADING_MODES:
            raise ValueError(f"heading_mode {self.heading_mode!r}: expected one of {HEADING_MODES}")
        if (
            min(
                self.lookahead,
                self.max_speed,
                self.max_accel,
                self.max_yaw_rate,
                self.max_yaw_accel,
            )
            <= 0
        ):
            raise ValueError("follower lookahead, speed and acceleration limits must be positive")


@dataclass
class FollowerOutput:
    vx: float
    vy: float
    wz: float
    state: str
    remaining: float  # m of path left
    reason: str = ""


@dataclass
class _Readings:
    bearing: FloatArray  # body frame, rad
    ranges: FloatArray
    valid: npt.NDArray[np.bool_]
    half_cone: float
    stamp: float
    mount_radius: float


class PathFollower:
    """Stateful path follower; call `step(pose, now)` at the control rate."""

    def __init__(self, config: FollowerConfig | None = None) -> None:
        self.config = config or FollowerConfig()
        self._path = np.zeros((0, 3))
        self._cum = np.zeros(0)
        self._seg = 0
        self.state = IDLE
        self._v = np.zeros(2)  # last commanded world-frame velocity
        self._w = 0.0
        self._last_time: float | None = None
        self._readings: dict[str, _Readings] = {}
        self.block_reason = ""

    @property
    def path(self) -> FloatArray:
        """The path being followed, (N, 3); empty when idle."""
        return self._path

    # --- inputs -----------------------------------------------------------------------------
    def set_path(self, poses: npt.ArrayLike) -> None:
        """Follow a new path (N, 3) x, y, yaw; the last yaw is the final heading. Unblocks."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        self._path = p
        seg = np.hypot(*np.diff(p[:, :2], axis=0).T) if len(p) > 1 else np.zeros(0)
        self._cum = np.concatenate(([0.0], np.cumsum(seg)))
        self._seg = 0
        self.state = FOLLOWING if len(p) else IDLE
        self.block_reason = ""

    def clear(self) -> None:
        """Drop the path (e.g. on a stop command): the next step brakes to zero."""
        self.set_path(np.zeros((0, 3)))

    def observe_ranges(
        self,
        source: str,
        bearings: npt.ArrayLike,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        stamp: float,
        cone: float = 0.0,
        mount_radius: float | None = None,
    ) -> None:
        """Latest reading of a sensor ring: bearings in base_link (rad), ranges from each
        sensor's mount on a circle of `mount_radius` (default: robot_radius, the chassis edge)."""
        self._readings[source] = _Readings(
            np.asarray(bearings, dtype=np.float64),
            np.asarray(ranges, dtype=np.float64),
            np.asarray(valid, dtype=bool),
            0.5 * cone,
            float(stamp),
            self.config.robot_radius if mount_radius is None else float(mount_radius),
        )

    # --- geometry -----------------------------------------------------------------------------
    def _project(self, xy: FloatArray) -> float:
        """Arc length of the robot's projection on the path, searched forward from the last one."""
        p = self._path[:, :2]
        if len(p) < 2:
            return 0.0
        # Look only a bounded distance ahead so a path that loops back is not short-cut.
        s_now = self._cum[self._seg]
        last = int(
            np.searchsorted(self._cum, s_now + 2.0 * self.config.lookahead + 0.5, side="right")
        )
        idx = np.arange(self._seg, min(last, len(p) - 2) + 1)
        a, b = p[idx], p[idx + 1]
        ab = b - a
        denom = np.maximum((ab**2).sum(axis=1), 1e-12)
        t = np.clip(((xy - a) * ab).sum(axis=1) / denom, 0.0, 1.0)
        d = np.hypot(*(a + t[:, None] * ab - xy).T)
        k = int(np.argmin(d))
        self._seg = int(idx[k])
        return float(self._cum[self._seg] + t[k] * math.sqrt(denom[k]))

    def _point_at(self, s: float) -> tuple[FloatArray, float]:
        """Point and tangent heading at arc length s (clamped to the path)."""
        p = self._path[:, :2]
        if len(p) == 1:
            return p[0].copy(), float(self._path[0, 2])
        s = min(max(s, 0.0), float(self._cum[-1]))
        i = min(int(np.searchsorted(self._cum, s, side="right")) - 1, len(p) - 2)
        seg = p[i + 1] - p[i]
        length = float(self._cum[i + 1] - self._cum[i])
        t = (s - self._cum[i]) / length if length > 0 else 0.0
        return p[i] + t * seg, math.atan2(seg[1], seg[0])

    def _blocked(self, direction_body: float, now: float) -> str:
        """Why moving along `direction_body` (rad, base_link) would soon hit an echo, or ""."""
        cfg = self.config
        half = cfg.robot_radius + cfg.corridor_margin
        for name, r in self._readings.items():
            if now - r.stamp > cfg.reading_max_age or not r.valid.any():
                continue
            # echo points (axis and cone edges) relative to the motion direction
            mx = r.mount_radius * np.cos(r.bearing)
            my = r.mount_radius * np.sin(r.bearing)
            spread = np.array([0.0, -r.half_cone, r.half_cone]) if r.half_cone > 0 else np.zeros(1)
            ang = r.bearing[:, None] + spread[None, :] - direction_body
            rng = r.ranges[:, None]
            c, s = math.cos(direction_body), math.sin(direction_body)
            ex = (mx * c + my * s)[:, None] + rng * np.cos(ang)
            ey = (-mx * s + my * c)[:, None] + rng * np.sin(ang)
            # travel until the round footprint touches the point (if it lies in the corridor)
            in_corridor = (np.abs(ey) < half) & (ex > 0)
            reach = ex - np.sqrt(np.maximum(cfg.robot_radius**2 - ey**2, 0.0))
            hit = in_corridor & (reach < cfg.stop_distance) & r.valid[:, None]
            if hit.any():
                k = int(np.flatnonzero(hit.any(axis=1))[0])
                return f"{name}[{k}] reads {r.ranges[k]:.2f} m, in the way"
        return ""

    # --- control --------------------------------------------------------------------------------
    def _zero(self, remaining: float, reason: str = "") -> FollowerOutput:
        self._v = np.zeros(2)
        self._w = 0.0
        return FollowerOutput(0.0, 0.0, 0.0, self.state, remaining, reason)

    def step(self, pose: npt.ArrayLike, now: float) -> FollowerOutput:
        """One control step at time `now` (s) from the current pose (x, y, yaw) in the path frame."""
        cfg = self.config
        x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64)[:3])
        dt = 0.0 if self._last_time is None else max(now - self._last_time, 0.0)
        self._last_time = now
        if self.state == IDLE or len(self._path) == 0:
            self.state = IDLE
            return self._zero(0.0)
        if self.state == BLOCKED:
            return self._zero(float(self._cum[-1]), self.block_reason)
        xy = np.array([x, y])
        goal = self._path[-1, :2]
        goal_yaw = float(self._path[-1, 2])
        s = self._project(xy)
        # Remaining distance: along the path beyond the projection, never less than the
        # straight distance to the goal (the robot may be off the path).
        remaining = max(float(self._cum[-1]) - s, float(np.hypot(*(goal - xy))))

        dist_goal = float(np.hypot(*(goal - xy)))
        yaw_err_goal = float(wrap_angle(goal_yaw - yaw))
        if self.state == REACHED or (
            dist_goal <= cfg.goal_tolerance and abs(yaw_err_goal) <= cfg.yaw_tolerance
        ):
            self.state = REACHED
            return self._zero(0.0)

        # --- translation: along the path tangent just ahead of the projection, pulled back onto
        # the path by the cross-track error; straight at the goal for the last `lead` metres.
        # (Chasing a far look-ahead point would cut inside curves by ≈ L²/8R, more than the
        # planner's safety margin around an inflated corner.)
        speed = min(
            cfg.max_speed, math.sqrt(2.0 * cfg.max_accel * remaining), cfg.position_gain * remaining
        )
        if dist_goal <= cfg.goal_tolerance:
            speed = 0.0
        _, tangent = self._point_at(s + cfg.lookahead)
        if remaining <= cfg.lead or dist_goal <= cfg.lead:
            to_target = goal - xy
            dist_target = float(np.hypot(*to_target))
            v_des = to_target / dist_target * speed if dist_target > 1e-9 else np.zeros(2)
        else:
            on_path, _ = self._point_at(s)
            _, lead_heading = self._point_at(s + cfg.lead)
            direction = np.array([math.cos(lead_heading), math.sin(lead_heading)])
            v_des = speed * direction + cfg.cross_track_gain * (on_path - xy)
            n = float(np.hypot(*v_des))
            if n > speed > 0:
                v_des *= speed / n
            to_target = v_des

        # --- heading: tangent (then the final yaw near the end) or the final yaw throughout
        yaw_ref = goal_yaw if cfg.heading_mode == "goal" or remaining <= cfg.lookahead else tangent
        w_des = float(
            np.clip(cfg.yaw_gain * wrap_angle(yaw_ref - yaw), -cfg.max_yaw_rate, cfg.max_yaw_rate)
        )

        # --- safety stop: readings in the direction we are (about to be) moving
        moving = v_des if np.hypot(*v_des) >= cfg.min_moving_speed else to_target
        if np.hypot(*moving) > 1e-9:
            direction_body = float(wrap_angle(math.atan2(moving[1], moving[0]) - yaw))
            reason = self._blocked(direction_body, now)
            if reason:
                self.state = BLOCKED
                self.block_reason = reason
                return self._zero(remaining, reason)

        # --- acceleration limits (a vector limit on translation)
        if dt > 0:
            dv = v_des - self._v
            n = float(np.hypot(*dv))
            if n > cfg.max_accel * dt:
                dv *= cfg.max_accel * dt / n
            v_cmd = self._v + dv
            w_cmd = self._w + float(
                np.clip(w_des - self._w, -cfg.max_yaw_accel * dt, cfg.max_yaw_accel * dt)
            )
        else:
            v_cmd, w_cmd = self._v.copy(), self._w
        self._v, self._w = v_cmd, w_cmd
        c, s_ = math.cos(yaw), math.sin(yaw)
        vx_body = c * v_cmd[0] + s_ * v_cmd[1]
        vy_body = -s_ * v_cmd[0] + c * v_cmd[1]
        return FollowerOutput(vx_body, vy_body, w_cmd, self.state, remaining)
