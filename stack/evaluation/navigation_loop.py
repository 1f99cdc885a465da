"""Map-based navigation against an in-process simulator: plan + follow, map + explore.

What the planner, follower, mapper and explore nodes do together, in one process and faster
than real time, for tests and benchmarks: the simulator's range readings feed the mapper
and the follower's stop check, the planner plans on the known map (or the growing one),
the follower's twist goes through the inverse kinematics to the wheels.

The pose is the simulator's ground truth by default (`pose="truth"`), so the run measures
mapping, planning and following, not localisation; `pose="odometry"` uses the wheel
odometry + compass EKF instead (drifts like the real robot without a localiser).

`sim` is anything with the `omnizen.sim.Simulator` interface; this module does not import it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnizen.planners.clearance import despeckle
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.stack.behaviours.frontier import FrontierConfig, FrontierExplorer
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.estimation.fusion import PoseEKF
from omnizen.stack.mapping.mapping import OccupancyMapper
from omnizen.stack.motion.follower import BLOCKED, REACHED, FollowerConfig, PathFollower


@dataclass
class NavResult:
    outcome: str  # reached | no_path | timed_out | explored | stuck
    sim_time: float
    wall_time: float
    truth: FloatArray  # (N, 3) ground-truth poses, one per control step
    collisions: int  # contact episodes during the run
    min_clearance: float  # m, chassis edge to the nearest obstacle, over the run
    plans: int
    path: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))  # last planned path
    targets: int = 0  # exploration goals sent

    @property
    def distance(self) -> float:
        """Length driven (m)."""
        return (
            float(np.hypot(*np.diff(self.truth[:, :2], axis=0).T).sum())
            if len(self.truth) > 1
            else 0.0
        )


class NavigationLoop:
    """One simulated robot with planner, follower and (optionally) a mapper."""

    def __init__(
        self,
        sim: Any,
        planner: PlannerConfig | None = None,
        follower: FollowerConfig | None = None,
        mapper: OccupancyMapper | None = None,
        pose: str = "truth",
        control_period: float = 0.05,
        replan_period: float = 1.0,
    ) -> None:
        if pose not in ("truth", "odometry"):
            raise ValueError(f"pose {pose!r}: expected 'truth' or 'odometry'")
        self.sim = sim
        self.robot = sim.robot
        self.kin = OmniKinematics.from_robot(self.robot)
        self.planner = Planner(planner)
        self.follower = PathFollower(
            follower or FollowerConfig(robot_radius=self.robot.chassis_radius)
        )
        self.mapper = mapper
        self.pose_source = pose
        self.control_period = control_period
        self.replan_period = replan_period
        self.arrival_blacklist = 1.0  # m of a frontier given up when reaching it did not clear it
        self.ekf = PoseEKF.from_robot(self.robot)
        self.ekf.reset(sim.truth())
        self._enc: tuple[FloatArray, float] | None = None
        self.truth: list[FloatArray] = []
        self.min_clearance = math.inf
        self.plans = 0
        self.path_margin: float | None = None  # the clearance the current path was planned with

    # -- plumbing -----------------------------------------------------------------------------
    def pose(self) -> FloatArray:
        return (
            np.asarray(self.sim.truth(), dtype=np.float64)
            if self.pose_source == "truth"
            else self.ekf.pose
        )

    def _tick(self) -> None:
        """Advance one control period: sensors → mapper/follower, follower → wheels."""
        for name, r in self.sim.step(self.control_period):
            if name == "encoders":
                if self._enc is not None:
                    self.ekf.predict_wheels(r.angles - self._enc[0], r.stamp - self._enc[1])
                self._enc = (r.angles.copy(), r.stamp)
            elif name == "compass" and self.pose_source == "odometry":
                self.ekf.update_compass(r.yaw, r.variance)
            elif name in ("sonar", "ir"):
                spec = self.robot.sonar if name == "sonar" else self.robot.ir
                self.follower.observe_ranges(
                    name, r.yaw, r.ranges, r.valid, r.stamp, r.cone, spec.mount_radius
                )
                if self.mapper is not None:
                    fresh = r.beam_stamps >= r.stamp - 1e-9  # sonars ping one beam at a time
                    self.mapper.update_ranges(self.pose(), spec, r.ranges, r.valid, use=fresh)
            elif name == "scan" and self.mapper is not None:
                angles = r.angle_min + r.angle_increment * np.arange(len(r.ranges))
                self.mapper.update_scan(self.pose(), angles, r.ranges, r.range_min, r.range_max)
        pose = self.pose()
        if self.mapper is not None:
            self.mapper.clear_footprint(pose, self.robot.chassis_radius)
        out = self.follower.step(pose, self.sim.time)
        self.sim.set_wheel_speeds(self.kin.inverse_body(np.array([out.vx, out.vy, out.wz])))
        self.truth.append(np.asarray(self.sim.truth(), dtype=np.float64))
        self.min_clearance = min(self.min_clearance, float(self.sim.contacts().clearance))

    def current_map(self) -> GridMap:
        assert self.mapper is not None
        return despeckle(self.mapper.to_gridmap())

    def _plan(self, goal: tuple[float, float, float]) -> bool:
        res = self.planner.plan(self.pose(), goal)
        self.plans += 1
        if res.ok:
            self.follower.set_path(res.poses)
            self.path_margin = float(res.details["margin"])
        else:
            self.follower.clear()
        return res.ok

    def _result(self, outcome: str, t0: float, targets: int = 0) -> NavResult:
        self.sim.set_wheel_speeds(np.zeros(3))
        return NavResult(
            outcome=outcome,
            sim_time=self.sim.time,
            wall_time=time.perf_counter() - t0,
            truth=np.array(self.truth).reshape(-1, 3),
            collisions=int(self.sim.contacts().events),
            min_clearance=self.min_clearance,
            plans=self.plans,
            path=self.follower.path.copy(),
            targets=targets,
        )

    # -- tasks --------------------------------------------------------------------------------
    def go_to(
        self, goal: tuple[float, float], max_time: float, grid: GridMap | None = None
    ) -> NavResult:
        """Plan to `goal` on `grid` (a known map) or on the mapper's map, re-planning on it."""
        t0 = time.perf_counter()
        target = (float(goal[0]), float(goal[1]), math.nan)
        if grid is not None:
            self.planner.set_map(grid)
        elif self.mapper is not None:
            self.planner.set_map(self.current_map())
        else:
            raise ValueError("go_to needs a known map or a mapper")
        if not self._plan(target):
            return self._result("no_path", t0)
        last_check = self.sim.time
        while self.sim.time < max_time:
            self._tick()
            if self.follower.state == REACHED:
                return self._result("reached", t0)
            if self.sim.time - last_check >= self.replan_period:
                last_check = self.sim.time
                if grid is None:
                    self.planner.set_map(self.current_map())
                blocked = self.follower.state == BLOCKED or self.planner.path_blocked(
                    self.follower.path, margin=self.path_margin
                )
                if blocked and not self._plan(target):
                    return self._result("no_path", t0)
        return self._result("timed_out", t0)

    def look_around(self, rate: float = 0.8, turn: float = 2.0 * math.pi) -> None:
        """Turn in place by `turn` rad at `rate` rad/s, mapping as it goes (no path followed)."""
        self.follower.clear()
        end = self.sim.time + turn / rate
        while self.sim.time < end:
            self._tick()  # the idle follower commands zero; override with a pure rotation
            self.sim.set_wheel_speeds(self.kin.inverse_body(np.array([0.0, 0.0, rate])))
        self.sim.set_wheel_speeds(np.zeros(3))

    def explore(
        self, max_time: float, explorer: FrontierExplorer | None = None, max_look_arounds: int = 3
    ) -> NavResult:
        """Frontier exploration on the mapper's map until no reachable frontier remains.

        It starts by turning once on the spot (three narrow sonars and six short IRs see little
        at once), and turns again whenever frontiers remain but none is reachable (boxed in
        by uncertain cells), up to `max_look_arounds` times in a row before concluding.
        """
        if self.mapper is None:
            raise ValueError("explore needs a mapper")
        ex = explorer or FrontierExplorer(FrontierConfig(inflation=self.planner.config.inflation))
        t0 = time.perf_counter()
        targets = 0
        current = None
        started = -math.inf
        self.look_around()
        looks = 1
        arrived_look = False
        while self.sim.time < max_time:
            grid = self.current_map()
            self.planner.set_map(grid)
            step = ex.step(grid, self.pose()[:2])
            if step.done:
                # Frontiers left but none reachable may be the robot boxed in by uncertain
                # cells around it: look around (firming up the map nearby) before concluding.
                if step.unreachable and looks < max_look_arounds:
                    self.look_around()
                    looks += 1
                    continue
                return self._result("explored", t0, targets)
            reached = arrived_look or self.follower.state == REACHED  # (looking clears the path)
            stale = current is not None and not any(
                math.hypot(f.target[0] - current.target[0], f.target[1] - current.target[1]) < 0.5
                for f in step.frontiers
            )
            timed_out = current is not None and self.sim.time - started > 60.0
            blocked = self.follower.state == BLOCKED or (
                current is not None and self.planner.path_blocked(self.follower.path, margin=self.path_margin)
            )
            if reached and not stale and not arrived_look:
                self.look_around()  # arrived: give the narrow sensors a full view first
                arrived_look = True
                continue
            if current is None or reached or stale or timed_out:
                if current is not None and (reached or timed_out) and not stale:
                    # still open after looking from there: that part cannot be seen from here
                    ex.mark_failed(current, near=None if timed_out else self.arrival_blacklist)
                    step = ex.step(grid, self.pose()[:2])
                    if step.done:
                        return self._result("explored", t0, targets)
                arrived_look = False
                current = step.best
                if current is None:  # frontiers exist, none reachable from here yet
                    if looks >= max_look_arounds:
                        return self._result("stuck", t0, targets)
                    self.look_around()
                    looks += 1
                    continue
                looks = 0
                targets += 1
                started = self.sim.time
                if not self._plan((*current.target, math.nan)):
                    ex.mark_failed(current)
                    current = None
                    continue
            elif blocked and not self._plan((*current.target, math.nan)):
                ex.mark_failed(current)
                current = None
                continue
            t_next = self.sim.time + self.replan_period
            while self.sim.time < min(t_next, max_time) and self.follower.state != REACHED:
                self._tick()
        return self._result("timed_out", t0, targets)
