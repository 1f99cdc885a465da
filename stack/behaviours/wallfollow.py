"""Wall following for the holonomic three-wheeled robot (pure core, no transport).

The controller works on the obstacle memory (`ranges.ObstacleMemory`) in the robot frame:

1. **Which wall.** The IR points within reach are split into obstacles at every gap of at
   least `passage` = 2·(chassis radius + `passage_gap`) = 0.7 m (`ranges.segments`): a gap
   the robot fits through. The followed obstacle is the one holding last step's p*. Of its
   points, those on the followed side count: with the right-hand rule, those whose bearing
   relative to the travel direction τ lies in [-180°, +view_ahead]; the nearest of them is
   the wall point p*. Every other point (the open side, other obstacles) only pushes back
   when closer than the set distance (narrow corridors, doorways), unless a point of the
   followed obstacle is in the swept path within `block_gap`: then it closes the passage
   and joins the followed side. So a gap between two obstacles is passed through when it
   is at least `passage` wide and passed by when narrower, decided the same way from either
   side and whatever the set distance.
2. **Wall line.** The points within `line_radius` of p* are the recent echoes of the side
   rangers (IR at ∓60° and ∓120°, sonar at ∓60°). When they lie on a line (small residual)
   and the foot of the perpendicular from the robot falls inside them, the wall is that
   line: distance d = |foot|, angle from its direction. Otherwise (the end of a wall, a
   corner, a pole) the wall is the point p* itself.
3. **Control.** With n̂ the unit vector towards the wall and t̂ = n̂ turned by 90° (the way
   along the wall that keeps it on the chosen side), the body velocity is
       v = v_t · t̂ + k_d · (d - d_ref) · n̂
   (translation: distance loop on n̂, travel on t̂, independent because the base is
   holonomic) and the turn rate is wz = k_ψ · angle(t̂): the body turns so that x points
   along the wall, which puts the side IR pair symmetric about the wall normal (±30°, the
   best angle for these sensors) and the front IR and the two front sonars ahead.
4. **Speed.** v_t is the cruise speed, reduced while the heading lags the wall direction
   and limited so the chassis can always stop `stop_gap` short of anything remembered
   along t̂.

Corners need no special states: at a concave corner the wall ahead becomes the nearest
point and t̂ turns along it; at a convex corner (or the end of a thin wall) p* stays at the
corner and the law above orbits it at d_ref. A doorway narrower than 2·d_ref (a 0.8–0.9 m
door at the default 0.45 m) is a convex corner with the far jamb within d_ref: there the
travel direction is across the line from the nearest far-side point to p* (straight
through the opening; the orbit's tangent would head into the far jamb) and both sides push
back, which centres the robot. When every point of the wall has been forgotten the
follower turns towards the wall side on an arc (`lost`); with nothing in memory at all it
drives straight along τ until it finds a wall (`seek`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.behaviours.limits import STOP, Twist, TwistLimiter, TwistLimits
from omnizen.stack.behaviours.ranges import (
    BoolArray,
    FloatArray,
    ObstacleMemory,
    first_contact,
    free_distance,
    segments,
    to_body,
    to_odom,
)
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param

SIDES = ("right", "left")


@dataclass(frozen=True)
class WallFollowParams:
    """Tuning of the wall follower. Distances are chassis-edge gaps unless said otherwise."""

    side: str = param("right", f"wall side, one of {SIDES} (right: the right-hand rule)")
    clearance: float = param(0.2, "m, set gap between the chassis and the wall")
    speed: float = param(0.3, "m/s, cruise speed along walls")
    k_distance: float = 2.0  # 1/s, distance loop gain
    max_normal_speed: float = 0.2  # m/s, cap of the distance loop's output
    k_heading: float = 3.0  # 1/s, heading loop gain
    view_ahead: float = math.radians(20.0)  # rad: how far round to the open side the wall may reach
    block_gap: float = 0.12  # m: an open-side obstacle this close in the path joins the wall
    passage_gap: float = param(0.1, "m each side: a gap the chassis fits through with this to spare is a passage")
    line_radius: float = 0.35  # m, neighbourhood of the wall point used for the line fit
    line_residual: float = 0.025  # m, RMS distance to the line below which the wall is straight
    acquire_gap: float = 0.5  # m: seek stops when something is this close to the chassis
    lost_gap: float = 0.9  # m: a wall point farther than this means the wall is lost
    stop_gap: float = 0.08  # m: the speed limit lets the chassis stop this far from obstacles
    side_margin: float = 0.05  # m, added to the chassis radius for the swept corridor
    brake_accel: float = 0.4  # m/s², deceleration assumed by the speed limit
    heading_slowdown: float = 0.25  # speed fraction left when the heading is 180° off
    scan_rate: float = param(1.0, "rad/s body spin sweeping the sensors over the blind strips; 0: face along")

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ConfigError(f"wallfollow: side = {self.side!r}: expected one of {SIDES}")
        for name in ("clearance", "speed", "k_distance", "max_normal_speed", "k_heading",
                     "line_radius", "line_residual", "brake_accel", "passage_gap"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"wallfollow: {name} = {value!r}: expected a positive number")
        if not 0 <= self.stop_gap < self.clearance:
            raise ConfigError(
                f"wallfollow: stop_gap = {self.stop_gap!r}: expected 0 <= stop_gap < clearance"
            )
        if not self.clearance < self.acquire_gap < self.lost_gap:
            raise ConfigError("wallfollow: expected clearance < acquire_gap < lost_gap")
        if not (math.isfinite(self.scan_rate) and self.scan_rate >= 0):
            raise ConfigError(f"wallfollow: scan_rate = {self.scan_rate!r}: expected a number >= 0")
        if not 0 < self.heading_slowdown <= 1:
            raise ConfigError("wallfollow: heading_slowdown must be in (0, 1]")

    @property
    def side_sign(self) -> int:
        """-1 when the wall is on the right (negative bearings), +1 on the left."""
        return -1 if self.side == "right" else 1


@dataclass(frozen=True)
class WallEstimate:
    """The followed wall as seen from the robot (base_link)."""

    mode: str  # "line" (a straight wall), "point" (a corner or wall end) or "none"
    distance: float = math.inf  # m, from the robot centre
    normal: float = 0.0  # rad, bearing of the nearest wall point (direction of n̂)
    residual: float = math.nan  # m, RMS of the line fit


def _unit(angle: float) -> FloatArray:
    return np.array([math.cos(angle), math.sin(angle)])


class WallFollower:
    """Keeps a wall on one side at a set distance; see the module docstring for the law.

    Feed range readings with `observe`; call `step` at the control rate for a limited body
    twist, or `command` for the raw one (Bug2 uses that and limits it itself). `kinematics`
    (default: the robot's) keeps every wheel within its speed limit.
    """

    def __init__(
        self,
        robot: RobotSpec,
        params: WallFollowParams | None = None,
        limits: TwistLimits | None = None,
        memory: ObstacleMemory | None = None,
        kinematics: OmniKinematics | None = None,
    ) -> None:
        self.robot = robot
        self.params = params or WallFollowParams()
        self.memory = memory if memory is not None else ObstacleMemory(robot)
        self.limiter = TwistLimiter(limits or TwistLimits(), kinematics or OmniKinematics.from_robot(robot))
        self.radius = robot.chassis_radius
        self.d_ref = self.radius + self.params.clearance
        # The narrowest gap the robot goes through: gaps between obstacles this wide or
        # wider are passages, narrower ones close the boundary (see `_followed_obstacle`).
        self.passage = 2.0 * (self.radius + self.params.passage_gap)
        self.reset()

    def reset(self, travel: float | None = None) -> None:
        """Start over in `seek`; `travel` is the initial travel direction in odom (None: the
        robot's heading at the next step)."""
        self.state = "seek"
        self.travel = travel  # τ, rad in odom
        self.wall = WallEstimate("none")
        self.followed: FloatArray | None = None  # p* of the last step (odom): the obstacle followed
        self.distance_travelled = 0.0
        self._last_t: float | None = None
        self._last_xy: FloatArray | None = None
        self.limiter.reset()

    def observe(
        self,
        ring: str,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        pose: npt.ArrayLike,
        t: float,
        fresh: npt.ArrayLike | None = None,
    ) -> None:
        """One reading of the 'sonar' or 'ir' ring, taken with the robot at `pose` (odom)."""
        self.memory.observe(ring, ranges, valid, pose, t, fresh)

    # -- control -------------------------------------------------------------------------

    def step(self, pose: npt.ArrayLike, t: float) -> Twist:
        """The limited body twist for the robot at `pose` (odom) at time t."""
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._track(pose)
        self._last_t = t
        self.memory.forget(pose, t)
        if "ir" in self.memory.stale(t):
            self.state = "blind"
            return self.limiter(STOP, dt)
        if self.state == "blind":
            self.state = "seek" if self.wall.mode == "none" else "follow"
        return self.limiter(self.command(pose, dt), dt)

    def engage(self, pose: npt.ArrayLike, point: npt.ArrayLike | None = None) -> None:
        """Follow from now on the obstacle at `point` (odom; None: the nearest remembered)."""
        pose = np.asarray(pose, dtype=np.float64)
        self.state = "follow"
        if point is not None:
            target = to_body(np.asarray(point, dtype=np.float64).reshape(1, 2), pose)[0]
        else:
            pts = self.memory.body_points(pose, "ir")
            if not pts.shape[0]:
                return
            target = pts[int(np.argmin(np.einsum("ij,ij->i", pts, pts)))]
        self.followed = to_odom(target.reshape(1, 2), pose)[0]
        normal = math.atan2(target[1], target[0])
        self.travel = wrap_angle(float(pose[2]) + normal - self.params.side_sign * math.pi / 2)

    def command(self, pose: npt.ArrayLike, dt: float) -> Twist:
        """The unlimited body twist of the wall-following law for the robot at `pose`;
        `dt` (s) is the time since the last command."""
        p = self.params
        pose = np.asarray(pose, dtype=np.float64)
        yaw = float(pose[2])
        if self.travel is None:
            self.travel = yaw
        pts = self.memory.body_points(pose, "ir")
        travel_b = wrap_angle(self.travel - yaw)

        if self.state == "seek":
            near = np.hypot(pts[:, 0], pts[:, 1])
            if near.size and near.min() < self.radius + p.acquire_gap:
                self.engage(pose)
                travel_b = wrap_angle(self.travel - yaw)
            else:
                travel_b = self._seek_direction(pose, travel_b)
                self.travel = wrap_angle(yaw + travel_b)
                return self._drive(pts, travel_b, np.zeros(2), travel_b)

        followed_b = None if self.followed is None else to_body(self.followed.reshape(1, 2), pose)[0]
        wall, other, star = self._estimate(pts, travel_b, followed_b)
        self.wall = wall
        if wall.mode == "none" or wall.distance > self.radius + p.lost_gap:
            return self._lost(pts, travel_b, dt)
        self.state = "follow"
        assert star is not None
        self.followed = to_odom(star.reshape(1, 2), pose)[0]

        s = p.side_sign
        n_hat = _unit(wall.normal)
        across = wall.normal
        narrow = other is not None and other[0] < self.d_ref
        if narrow and wall.mode == "point":
            # A doorway narrower than 2 d_ref: the far jamb is closer than d_ref, so the
            # orbit round p* (the near jamb) would head into it. Travel across the line
            # from the far side to p* instead: straight through the opening.
            assert other is not None
            gap = star - other[0] * _unit(other[1])
            across = math.atan2(gap[1], gap[0])
        tangent = wrap_angle(across - s * math.pi / 2)
        v_n = np.clip(p.k_distance * (wall.distance - self.d_ref), -p.max_normal_speed, p.max_normal_speed)
        push = v_n * n_hat
        if narrow:
            # Narrow passage: the far side pushes back, which centres the robot.
            assert other is not None
            push += np.clip(p.k_distance * (other[0] - self.d_ref), -p.max_normal_speed, 0.0) * _unit(
                other[1]
            )
        self.travel = wrap_angle(yaw + tangent)
        return self._drive(pts, tangent, push, tangent)

    def _followed_obstacle(self, pts: FloatArray, dist: FloatArray, followed_b: FloatArray | None) -> BoolArray | None:
        """Which points (body) belong to the obstacle followed so far, or None if unknown.

        The IR points within reach of the wall estimate (radius + lost_gap) are split into
        obstacles at every gap of at least `passage` (`ranges.segments`); the followed one
        is that holding the point nearest to last step's p* (`followed_b`), if one lies
        within half a passage of it. Across a gap that wide the robot fits, so the far side
        (the other jamb of a doorway, the far wall of a corridor) is never taken for the
        followed wall: it only pushes back.
        """
        if followed_b is None:
            return None
        reach = np.flatnonzero(dist <= self.radius + self.params.lost_gap)
        if not reach.size:
            return None
        near = pts[reach]
        d2 = np.sum((near - followed_b) ** 2, axis=1)
        j = int(np.argmin(d2))
        if d2[j] > (0.5 * self.passage) ** 2:
            return None
        labels = segments(near, self.passage)
        mine = np.zeros(pts.shape[0], dtype=bool)
        mine[reach[labels == labels[j]]] = True
        return mine

    def _estimate(
        self, pts: FloatArray, travel_b: float, followed_b: FloatArray | None = None
    ) -> tuple[WallEstimate, tuple[float, float] | None, FloatArray | None]:
        """The followed wall, (distance, bearing) of the nearest point not on it, and p*
        (body), from the points `pts` (body) while travelling along `travel_b`; `followed_b`
        is last step's p* (body), None when there is none."""
        p = self.params
        if pts.shape[0] == 0:
            return WallEstimate("none"), None, None
        dist = np.hypot(pts[:, 0], pts[:, 1])
        bearing = np.arctan2(pts[:, 1], pts[:, 0])
        rel = wrap_angle(bearing - travel_b)
        mine = self._followed_obstacle(pts, dist, followed_b)
        on_side = p.side_sign * rel >= -p.view_ahead
        if mine is not None:
            on_side &= mine
        open_side = ~on_side if mine is None else mine & ~on_side
        if open_side.any():
            # Something on the open side right in the way closes the passage: it becomes
            # part of the followed boundary (a concave corner), else the robot would stop.
            # "In the way" is in the swept path, or ahead and that close to the chassis: an
            # obstacle in the blind strips beside the front IR is first seen from the side.
            # Only the followed obstacle's points close a passage: another obstacle is a
            # passage's width away, and the robot goes between the two.
            free, k = first_contact(pts[open_side], travel_b, self.radius + p.side_margin)
            if free < p.block_gap:
                on_side[np.flatnonzero(open_side)[k]] = True
            ahead = pts[:, 0] * math.cos(travel_b) + pts[:, 1] * math.sin(travel_b) > 0.0
            on_side |= open_side & ahead & (dist - self.radius < p.block_gap)
        if mine is not None and not on_side.any():
            return self._estimate(pts, travel_b)  # none of it on the wall side: start afresh
        other = None
        if (~on_side).any():
            j = int(np.flatnonzero(~on_side)[np.argmin(dist[~on_side])])
            other = (float(dist[j]), float(bearing[j]))
        if not on_side.any():
            return WallEstimate("none"), other, None
        idx = np.flatnonzero(on_side)
        i = int(idx[np.argmin(dist[idx])])
        star = pts[i]
        near = pts[idx[np.sum((pts[idx] - star) ** 2, axis=1) <= p.line_radius**2]]
        if near.shape[0] >= 5:
            centre = near.mean(axis=0)
            evals, evecs = np.linalg.eigh(np.cov((near - centre).T))
            u = evecs[:, 1]
            residual = math.sqrt(max(float(evals[0]), 0.0))
            lam = (near - centre) @ u
            lam_foot = -float(centre @ u)
            foot = centre + lam_foot * u
            inside = lam.min() - 0.05 <= lam_foot <= lam.max() + 0.05
            d_foot = float(np.hypot(*foot))
            if residual < p.line_residual and inside and d_foot > 1e-6:
                normal = math.atan2(foot[1], foot[0])
                return WallEstimate("line", d_foot, normal, residual), other, star
        return WallEstimate("point", float(dist[i]), float(bearing[i])), other, star

    def _seek_direction(self, pose: FloatArray, travel_b: float) -> float:
        """Head for the nearest sonar echo (walls up to 4 m away), else keep going."""
        far = self.memory.body_points(pose, "sonar")
        if not far.shape[0]:
            return travel_b
        i = int(np.argmin(np.einsum("ij,ij->i", far, far)))
        return math.atan2(far[i, 1], far[i, 0])

    def _lost(self, pts: FloatArray, travel_b: float, dt: float) -> Twist:
        """No wall nearby: curve towards the wall side, as if round the end of a wall."""
        self.state = "lost"
        self.wall = WallEstimate("none")
        self.followed = None
        cmd = self._drive(pts, travel_b, np.zeros(2), travel_b)
        rate = self.params.side_sign * math.hypot(cmd.vx, cmd.vy) / self.d_ref
        if self.travel is not None:
            self.travel = wrap_angle(self.travel + rate * dt)
        return Twist(cmd.vx, cmd.vy, cmd.wz + rate)

    def turn(self, heading: float) -> tuple[float, float]:
        """Turn rate for a body that should face `heading` (body frame, rad), and the
        fraction of the speed to keep meanwhile: a constant spin when scanning, else a
        heading loop that slows the robot while it lags."""
        p = self.params
        if p.scan_rate > 0.0:
            return p.scan_rate, 1.0
        return p.k_heading * heading, 1.0 - (1.0 - p.heading_slowdown) * abs(heading) / math.pi

    def _drive(self, pts: FloatArray, direction: float, push: FloatArray, heading: float) -> Twist:
        """Travel along `direction` (body, rad) plus `push`, turning the body to `heading`."""
        p = self.params
        wz, factor = self.turn(heading)
        free = free_distance(pts, direction, self.radius + p.side_margin)
        v_t = min(p.speed * factor, math.sqrt(2.0 * p.brake_accel * max(free - p.stop_gap, 0.0)))
        v = v_t * _unit(direction) + push
        return Twist(float(v[0]), float(v[1]), wz)

    def _track(self, pose: npt.ArrayLike) -> None:
        xy = np.asarray(pose, dtype=np.float64)[:2]
        if self._last_xy is not None:
            self.distance_travelled += float(np.hypot(*(xy - self._last_xy)))
        self._last_xy = xy.copy()
