"""Bug2 navigation (Lumelsky & Stepanov, 1987) on the fused pose (pure core, no transport).

    idle ──goal──▶ motion_to_goal ──obstacle on the M-line──▶ boundary_following
                        ▲                                          │
                        └──── M-line point closer than the hit ────┘
                              point, goal not behind the wall

The M-line runs from where the goal was given to the goal. Along it the robot translates
towards the goal with a cross-track correction, the body turning as the wall follower's
(spinning at its `scan_rate` to sweep the blind strips of the sensor ring, see
docs/behaviours.md, or facing the goal). When the obstacle memory shows something within `hit_gap` of the swept
corridor ahead (or within `side_gap` of the chassis front), the robot stops and watches:
once that obstacle has stood still for `static_time` (a patrolling obstacle is waited for,
up to `hit_wait`), the pose is the hit point H and the wall follower takes over with that
obstacle on one side: with `side_choice = "auto"` the side the obstacle, as far as the
remembered echoes within `side_radius` of its nearest point show it, does not extend to (so
the walk starts round its nearer end: a wall end on the M-line is rounded, not followed
back along its length); where it extends about equally both ways, the follower's `side`. It hands back at the first M-line crossing at least
`leave_margin` closer to the goal than H from which the goal does not lie behind the
followed wall (the angle between the goal and the wall is at least `leave_angle`); another
obstacle in the way then simply makes the next hit, as for Bug2's point robot. The walk is
anchored `anchor_after` metres after H (H itself lies hit_gap off the followed path):
coming back within `return_radius` of the anchor, going the same way (within
`loop_angle`), means the boundary encloses the goal or the robot: unreachable.

Outcomes: reached (within goal_tolerance), unreachable, timed_out (`timeout` for the whole
run or `follow_timeout` for one boundary walk), aborted (stop command or a new goal).
Everything is in the frame of the pose estimate (odom); the goal must be given in it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from omnizen.stack.behaviours import loop_closure
from omnizen.stack.behaviours.limits import STOP, Twist, TwistLimiter, TwistLimits
from omnizen.stack.behaviours.loop_closure import LoopClosure
from omnizen.stack.behaviours.ranges import (
    RINGS,
    FloatArray,
    ObstacleMemory,
    first_contact,
)
from omnizen.stack.behaviours.wallfollow import WallFollower, WallFollowParams
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param

IDLE = "idle"
MOTION_TO_GOAL = "motion_to_goal"
BOUNDARY_FOLLOWING = "boundary_following"
DONE = "done"

REACHED = "reached"
UNREACHABLE = "unreachable"
TIMED_OUT = "timed_out"
ABORTED = "aborted"
SIDE_CHOICES = ("auto", "fixed")


@dataclass(frozen=True)
class Bug2Params:
    """Bug2 tuning. Gaps are between the chassis edge and an obstacle."""

    goal_tolerance: float = param(0.15, "m")
    timeout: float = param(600.0, "s per goal; 0: none")
    follow_timeout: float = param(0.0, "s per boundary walk; 0: none")
    speed: float = param(0.3, "m/s along the M-line")
    creep_speed: float = 0.05  # m/s: speed on reaching hit_gap from an obstacle
    hit_gap: float = param(0.3, "m: an obstacle this close ahead on the M-line is a hit")
    side_gap: float = 0.1  # m: so is anything this close to the front half of the chassis
    pass_gap: float = 0.1  # m: obstacles beside the M-line are passed no closer than this
    leave_angle: float = param(math.radians(80.0), "rad between goal and wall directions to leave")
    leave_margin: float = 0.1  # m: a leave point is at least this much closer than the hit
    mline_tolerance: float = 0.05  # m: on the M-line when this close (or when crossing it)
    # The boundary walk's loop-closure test (omnizen.stack.behaviours.loop_closure).
    return_radius: float = loop_closure.RETURN_RADIUS
    anchor_after: float = loop_closure.ANCHOR_AFTER
    loop_angle: float = loop_closure.LOOP_ANGLE
    static_time: float = 1.0  # s an obstacle ahead must stand still before it counts as a hit
    hit_wait: float = param(8.0, "s at most to wait for a moving obstacle to clear the M-line")
    moved: float = 0.05  # m: the obstacle ahead moved when its nearest point shifts this much
    fresh_age: float = 0.3  # s: only echoes this recent tell whether the obstacle ahead moves
    k_cross: float = 1.5  # 1/s, pulls the robot back onto the M-line
    max_cross_speed: float = 0.15  # m/s
    side_choice: str = param("auto", "'auto': round the blocking obstacle's nearer end; 'fixed': the follower's side")
    side_radius: float = 0.8  # m: the echoes round the blocking point that show which way it extends
    side_margin: float = 0.05  # m: a mean offset from the M-line smaller than this is no preference

    def __post_init__(self) -> None:
        for name in ("goal_tolerance", "speed", "creep_speed", "hit_gap", "side_gap", "pass_gap", "leave_angle", "mline_tolerance",
                     "return_radius", "anchor_after", "loop_angle", "k_cross", "max_cross_speed", "moved", "fresh_age"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"bug2: {name} = {value!r}: expected a positive number")
        if self.side_choice not in SIDE_CHOICES:
            raise ConfigError(f"bug2: side_choice = {self.side_choice!r}: expected one of {SIDE_CHOICES}")
        for name in ("timeout", "follow_timeout", "leave_margin", "static_time", "hit_wait"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"bug2: {name} = {value!r}: expected a number >= 0")


@dataclass
class Bug2Status:
    """What Bug2 is doing; `outcome` is "" until the run ends."""

    state: str = IDLE
    outcome: str = ""
    goal: tuple[float, float] | None = None
    goal_id: int = 0
    distance_to_goal: float = math.nan
    hit_points: list[tuple[float, float]] = field(default_factory=list)
    leave_points: list[tuple[float, float]] = field(default_factory=list)
    message: str = ""


class Bug2:
    """The Bug2 state machine driving a WallFollower; see the module docstring."""

    def __init__(
        self,
        robot: RobotSpec,
        params: Bug2Params | None = None,
        follow: WallFollowParams | None = None,
        limits: TwistLimits | None = None,
        memory: ObstacleMemory | None = None,
        kinematics: OmniKinematics | None = None,
    ) -> None:
        self.params = params or Bug2Params()
        self.memory = memory if memory is not None else ObstacleMemory(robot)
        self.follower = WallFollower(robot, follow, limits, self.memory, kinematics)
        self._follow_params = self.follower.params  # the configured side; a walk may take the other
        p = self.params
        self.loop = LoopClosure(p.anchor_after, p.return_radius, p.loop_angle)
        self.limiter = TwistLimiter(limits or TwistLimits(), kinematics or OmniKinematics.from_robot(robot))
        self.radius = robot.chassis_radius
        self.status = Bug2Status()
        self._last_t: float | None = None
        self._block: tuple[float, FloatArray | None, float] | None = None

    # -- inputs --------------------------------------------------------------------------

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

    def set_goal(self, goal: npt.ArrayLike, pose: npt.ArrayLike, t: float, goal_id: int = 0) -> None:
        """Start for `goal` (x, y in odom) from `pose`; a running goal ends as aborted."""
        if self.active:
            self._finish(ABORTED, t, "pre-empted by a new goal")
        g = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        if not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be finite, got {goal!r}")
        self.goal: FloatArray = g
        self.start: FloatArray = np.asarray(pose, dtype=np.float64)[:2].copy()
        self.status = Bug2Status(state=MOTION_TO_GOAL, goal=(float(g[0]), float(g[1])), goal_id=goal_id)
        self.started_at = t
        self._cross_prev: float | None = None
        self._block = None
        self.follower.reset()

    def snapshot(self) -> dict[str, Any] | None:
        """What a restarted Bug2 needs to carry on with the running goal (JSON-friendly), or
        None when no goal runs: the M-line, the state and, in a boundary walk, the hit point,
        the wall side and the point of the obstacle it follows (odom: in a corner the nearest
        wall is not always the one it was walking along). The obstacle memory, which the
        sensors give back within a second, is not kept."""
        if not self.active:
            return None
        st = self.status
        snap: dict[str, Any] = {"goal": self.goal.tolist(), "goal_id": st.goal_id, "start": self.start.tolist(),
                                "state": st.state, "started_at": self.started_at,
                                "hit_points": st.hit_points, "leave_points": st.leave_points}
        if st.state == BOUNDARY_FOLLOWING:
            followed = self.follower.followed
            snap.update(hit_xy=self.hit_xy.tolist(), hit_distance=self.hit_distance, hit_t=self.hit_t,
                        side=self.follower.params.side,
                        followed=None if followed is None else [float(v) for v in followed])
        return snap

    def resume(self, snap: dict[str, Any], pose: npt.ArrayLike, t: float) -> None:
        """Carry on with the goal of `snapshot()` with the robot now at `pose`: the same M-line,
        run time and, in a boundary walk, hit point and wall side. The walk's loop check is
        anchored afresh where it resumes (a full loop from there without a leave point is a
        full loop of the boundary). Raises ValueError for a snapshot that is not one."""
        try:
            self.set_goal(snap["goal"], snap["start"], float(snap["started_at"]), int(snap["goal_id"]))
            st = self.status
            st.hit_points = [(float(x), float(y)) for x, y in snap["hit_points"]]
            st.leave_points = [(float(x), float(y)) for x, y in snap["leave_points"]]
            if snap["state"] == BOUNDARY_FOLLOWING:
                pose = np.asarray(pose, dtype=np.float64)
                self.hit_xy = np.asarray(snap["hit_xy"], dtype=np.float64).reshape(2)
                self.hit_distance, self.hit_t = float(snap["hit_distance"]), float(snap["hit_t"])
                side = str(snap["side"])
                self.follower.params = replace(self._follow_params, side=side)
                self.loop.start(pose[:2])
                followed = snap.get("followed")
                self.follower.engage(pose, None if followed is None else np.asarray(followed, dtype=np.float64))
                st.state = BOUNDARY_FOLLOWING
                st.message = f"resumed the boundary walk, wall on the {side}"
            else:
                st.message = "resumed motion to the goal"
        except (KeyError, TypeError, ValueError) as exc:
            self.status = Bug2Status()
            raise ValueError(f"not a Bug2 snapshot: {exc}") from exc

    def stop(self, t: float) -> None:
        """Stop now; a running goal ends as aborted."""
        if self.active:
            self._finish(ABORTED, t, "stopped")
        else:
            self.status.state = DONE if self.status.outcome else IDLE

    @property
    def active(self) -> bool:
        return self.status.state in (MOTION_TO_GOAL, BOUNDARY_FOLLOWING)

    # -- control -------------------------------------------------------------------------

    def step(self, pose: npt.ArrayLike, t: float) -> Twist:
        """The limited body twist for the robot at `pose` (odom) at time t."""
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        pose = np.asarray(pose, dtype=np.float64)
        self.memory.forget(pose, t)
        if not self.active:
            return self.limiter(STOP, dt)
        p, st = self.params, self.status
        xy = pose[:2]
        d_goal = float(np.hypot(*(self.goal - xy)))
        st.distance_to_goal = d_goal
        if d_goal <= p.goal_tolerance:
            self._finish(REACHED, t, f"within {d_goal:.2f} m of the goal")
            return self.limiter(STOP, dt)
        if p.timeout and t - self.started_at > p.timeout:
            self._finish(TIMED_OUT, t, f"no arrival within {p.timeout:g} s")
            return self.limiter(STOP, dt)
        if "ir" in self.memory.stale(t):
            st.message = "waiting for IR readings"
            return self.limiter(STOP, dt)

        if st.state == MOTION_TO_GOAL:
            cmd = self._motion_to_goal(pose, d_goal, t)
        else:
            cmd = self._boundary_following(pose, d_goal, t, dt)
        return self.limiter(cmd, dt) if self.active else self.limiter(STOP, dt)

    def _mline(self, xy: FloatArray) -> tuple[FloatArray, float, float]:
        """Unit direction of the M-line, signed cross-track distance, distance along it."""
        line = self.goal - self.start
        length = float(np.hypot(*line))
        u = line / length if length > 1e-9 else np.array([1.0, 0.0])
        rel = xy - self.start
        return u, float(u[0] * rel[1] - u[1] * rel[0]), float(rel @ u)

    def _motion_to_goal(self, pose: FloatArray, d_goal: float, t: float) -> Twist:
        p, fp = self.params, self.follower.params
        yaw = float(pose[2])
        u, cross, along = self._mline(pose[:2])
        if along > float(np.hypot(*(self.goal - self.start))):
            u = -u  # past the goal (an overshoot): come back along the line
        heading = math.atan2(u[1], u[0])
        ahead_b = wrap_angle(heading - yaw)
        pts = self.memory.body_points(pose, "ir")
        free, blocker = first_contact(pts, ahead_b, self.radius + p.pass_gap)
        grazing = self._grazing(pts, ahead_b)
        if grazing >= 0 and (free >= p.hit_gap or blocker < 0):
            free, blocker = 0.0, grazing
        wz, factor = self.follower.turn(ahead_b)
        if free >= d_goal - p.goal_tolerance:
            free = math.inf  # whatever is there lies beyond the goal
        if free < p.hit_gap:
            point = self._fresh_blocker(pts, ahead_b, t)
            if self._blocked_by_static(point, t):
                return self._hit(pose, d_goal, t, point)
            return Twist(0.0, 0.0, wz)
        self._block = None
        # Arrive at hit_gap already slow, so that stopping there to watch the obstacle
        # does not carry the robot into it.
        approach = max(p.creep_speed, math.sqrt(2.0 * fp.brake_accel * max(free - p.hit_gap, 0.0)))
        v = min(p.speed * factor, approach, math.sqrt(2.0 * fp.brake_accel * d_goal))
        v_cross = float(np.clip(-p.k_cross * cross, -p.max_cross_speed, p.max_cross_speed))
        normal = np.array([-u[1], u[0]])
        world = v * u + v_cross * normal
        c, s = math.cos(yaw), math.sin(yaw)
        return Twist(c * world[0] + s * world[1], -s * world[0] + c * world[1], wz)

    def _grazing(self, pts: FloatArray, ahead_b: float) -> int:
        """Index of an IR point ahead that is closer than side_gap to the chassis, or -1.

        The swept-corridor test only sees points that rays put inside the corridor; a face
        met at a shallow angle is first seen by the ±60° rays, beside the corridor.
        """
        if not pts.shape[0]:
            return -1
        ahead = pts[:, 0] * math.cos(ahead_b) + pts[:, 1] * math.sin(ahead_b) > 0.0
        gap = np.hypot(pts[:, 0], pts[:, 1]) - self.radius
        close = np.flatnonzero(ahead & (gap < self.params.side_gap))
        return int(close[np.argmin(gap[close])]) if close.size else -1

    def _fresh_blocker(self, pts: FloatArray, ahead_b: float, t: float) -> FloatArray | None:
        """The nearest point in the way seen within `fresh_age` (odom), or None.

        Whether the obstacle stands still is judged on fresh echoes only: a patrolling
        obstacle leaves points behind where no later ray happens to clear them, and such a
        point "stands still" while the obstacle itself moves on.
        """
        p = self.params
        ir = np.flatnonzero(self.memory.source == RINGS.index("ir"))
        fresh = self.memory.stamps[ir] >= t - p.fresh_age
        if not fresh.any():
            return None
        _, k = first_contact(pts[fresh], ahead_b, self.radius + p.pass_gap)
        if k < 0:
            k = self._grazing(pts[fresh], ahead_b)
        return None if k < 0 else self.memory.points[ir[np.flatnonzero(fresh)[k]]]

    def _blocked_by_static(self, blocker: FloatArray | None, t: float) -> bool:
        """Whether the obstacle ahead (its nearest point, in odom) is a static one.

        Moving obstacles (the `moving` world's patrols) would turn Bug2 into a chase along
        their boundary, so the robot first stands and watches: the obstacle counts as static
        once that point has stayed within `moved` for `static_time`, and as an obstacle
        anyway after `hit_wait`.
        """
        p = self.params
        if self._block is None:
            self._block = (t, None if blocker is None else blocker.copy(), t)
            self.status.message = "obstacle ahead: waiting to see whether it moves"
            return p.static_time == 0.0 and blocker is not None
        since, ref, ref_t = self._block
        # No fresh echo in the way (only points left behind) counts as moved: static
        # needs the obstacle confirmed where it was for the whole of static_time.
        if blocker is None or ref is None or float(np.hypot(*(blocker - ref))) > p.moved:
            self._block = (since, None if blocker is None else blocker.copy(), t)
            ref_t = t
        return t - ref_t >= p.static_time or t - since >= p.hit_wait

    def _hit(self, pose: FloatArray, d_goal: float, t: float, point: FloatArray | None) -> Twist:
        """Start a boundary walk round the obstacle that `point` (odom) belongs to."""
        st = self.status
        self.hit_xy = pose[:2].copy()
        self.hit_distance = d_goal
        self.hit_t = t
        self.loop.start(pose[:2])
        self._cross_prev = None
        st.hit_points.append((float(pose[0]), float(pose[1])))
        st.state = BOUNDARY_FOLLOWING
        self._block = None
        st.message = f"hit at ({pose[0]:.2f}, {pose[1]:.2f}), {d_goal:.2f} m from the goal"
        side = self._choose_side(pose[:2], point)
        self.follower.params = replace(self._follow_params, side=side)
        st.message += f", wall on the {side}"
        self.follower.reset()
        self.follower.engage(pose, point)
        return STOP

    def _choose_side(self, xy: FloatArray, point: FloatArray | None) -> str:
        """Which side to keep the obstacle at `point` (odom) on for the walk (see the module
        docstring): the side it extends to, measured across the M-line from the echoes near it.
        No point (a hit declared after `hit_wait` with no fresh echo in the way): the default."""
        p, default = self.params, self._follow_params.side
        if p.side_choice == "fixed" or point is None:
            return default
        pts = self.memory.points
        near = pts[np.sum((pts - point) ** 2, axis=1) <= p.side_radius**2]
        if not near.shape[0]:
            return default
        u, _, _ = self._mline(xy)
        rel = near - xy
        left = float(np.mean(u[0] * rel[:, 1] - u[1] * rel[:, 0]))  # > 0: it extends to the left
        if abs(left) < p.side_margin:
            return default
        return "left" if left > 0 else "right"

    def _boundary_following(self, pose: FloatArray, d_goal: float, t: float, dt: float) -> Twist:
        p, st = self.params, self.status
        xy = pose[:2]
        from_hit = float(np.hypot(*(xy - self.hit_xy)))
        if self.loop.update(xy, self.follower.travel):
            self._finish(UNREACHABLE, t, "the boundary walk came back to where it began")
            return STOP
        if p.follow_timeout and t - self.hit_t > p.follow_timeout:
            self._finish(TIMED_OUT, t, f"boundary walk longer than {p.follow_timeout:g} s")
            return STOP

        _, cross, along = self._mline(xy)
        crossed = self._cross_prev is not None and (cross > 0) != (self._cross_prev > 0)
        self._cross_prev = cross
        length = float(np.hypot(*(self.goal - self.start)))
        on_line = (abs(cross) < p.mline_tolerance or crossed) and 0.0 < along < length
        if on_line and d_goal < self.hit_distance - p.leave_margin and self._moved_off_hit(from_hit):
            # Leave unless the goal lies behind the followed wall. Another obstacle in the
            # way is fine: it becomes the next hit, as for Bug2's point robot.
            wall = self.follower.wall
            to_goal = math.atan2(self.goal[1] - xy[1], self.goal[0] - xy[0]) - float(pose[2])
            if wall.mode == "none" or abs(wrap_angle(to_goal - wall.normal)) >= p.leave_angle:
                st.leave_points.append((float(xy[0]), float(xy[1])))
                st.state = MOTION_TO_GOAL
                st.message = f"left the boundary at ({xy[0]:.2f}, {xy[1]:.2f})"
                return self._motion_to_goal(pose, d_goal, t)
        return self.follower.command(pose, dt)

    def _moved_off_hit(self, from_hit: float) -> bool:
        """A leave needs the robot to have moved off the hit point first."""
        return self.loop.left_anchor or from_hit > self.params.return_radius

    def _finish(self, outcome: str, t: float, message: str) -> None:
        st = self.status
        st.state, st.outcome, st.message = DONE, outcome, message
        self.finished_at = t
