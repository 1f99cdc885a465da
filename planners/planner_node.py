"""The planner node: goals on the current map → `plan/path`; re-plans when the path is blocked.

    goal (or `goal_topic`), map, state/pose (or state/pose_map), behaviour/status
        → plan/path, status/<name>

- Goals are planned in the frame of the pose (`goal_in_pose_frame`): on `state/pose_map` a
  goal in `map` (or no frame) is taken as it is and one in `odom` is moved by the pose's
  map → odom correction; on an odometry pose, `odom` and `map` goals are taken alike (such a
  group's odom starts at the map's origin, docs/architecture.md, Frames). A goal in any other
  frame is refused like an unreachable one (empty path, warning).

- A new `goal` is planned at once (or as soon as a map and a pose have arrived). A goal with
  command "stop" drops the goal and publishes an empty path, which stops the follower.
- "No path" publishes an empty path for that goal_id (the follower then reports outcome
  no_path on behaviour/status) and a `status/<name>` warning carrying the reason.
- Each new `map` is checked against the current path from the robot onward; if the robot's
  footprint would now hit an obstacle, or a path planned with the preferred margin has lost
  more than the safety margin's worth of it (`Planner.path_blocked`), it re-plans. It also re-plans (at most every
  `replan_period`) while the follower reports it is blocked by a close range reading.
- The follower's `reached` (same goal_id) ends the goal.

Reproducible paths (sim runs in lockstep): with `seed` >= 0 RRT* restarts OMPL's random
numbers from it for every query and stops after `iterations` (default then
`REPRODUCIBLE_ITERATIONS`) instead of at `time_budget`, so the same map, pose and goal give
the same path on any machine load. Without a seed, RRT* stops at the wall-time budget and
its paths vary from run to run. A* never depends on either.

The maths is `omnizen.planners.planner.Planner`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from omnizen.planners.clearance import NODE_PREFERRED_MARGIN, InflationConfig, despeckle
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.planners.rrtstar import REPRODUCIBLE_ITERATIONS, RRTStarConfig
from omnizen.stack.core.geometry import compose
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import declare_robot
from omnizen.stack.estimation.pose_source import declare_pose_topic, subscribe_pose
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

FOLLOWER_BEHAVIOUR = "follow_path"
MAP_FRAME, ODOM_FRAME = "map", "odom"


def goal_in_pose_frame(
    goal: msgs.Goal, pose_frame: str, map_to_odom: np.ndarray | None
) -> tuple[float, float, float] | None:
    """The goal's (x, y, yaw) in `pose_frame` (map or odom), or None if it cannot be put there.

    `map_to_odom` is the localizer's correction (pose_map = map_to_odom ⊕ pose_odom), known
    only on a map pose. A goal without a frame is in the pose's frame.
    """
    frame = goal.header.frame or pose_frame
    xyyaw = (goal.x, goal.y, goal.yaw)
    if frame == pose_frame or (pose_frame == ODOM_FRAME and frame == MAP_FRAME):
        return xyyaw
    if pose_frame == MAP_FRAME and frame == ODOM_FRAME and map_to_odom is not None:
        x, y, yaw = compose(map_to_odom, (goal.x, goal.y, 0.0 if math.isnan(goal.yaw) else goal.yaw))
        return float(x), float(y), goal.yaw if math.isnan(goal.yaw) else float(yaw)
    return None


class PlannerNode(Node):
    """Plans collision-free paths to goals with RRT* (OMPL) or A* on the latest map."""

    def __init__(self, name: str = "planner", **kw: Any) -> None:
        super().__init__(name, **kw)
        robot = declare_robot(self)
        config = self.declare_params(PlannerConfig)
        inflation = self.declare_params(InflationConfig, base=InflationConfig(
            robot_radius=robot.chassis_radius, preferred_margin=NODE_PREFERRED_MARGIN
        ))
        self.despeckle_width = self.declare_param(
            "despeckle_width", 0, "cells; unknown specks narrower than this count as free (0: off)"
        )
        seed = self.declare_param(
            "seed", -1, "RRT* random seed, restarted for every query; -1: OMPL's own (unseeded)"
        )
        iterations = self.declare_param(
            "iterations",
            0,
            "RRT* iterations per search, whatever the wall time; 0: stop at time_budget, or "
            f"{REPRODUCIBLE_ITERATIONS} (about as good as 1 s) when a seed is set",
        )
        self.pose_topic = declare_pose_topic(self)
        goal_topic = self.declare_param("goal_topic", "goal", "where goals come from")
        self.replan_period = self.declare_param(
            "replan_period", 2.0, "s between re-plans while blocked"
        )
        if inflation.safety_margin < 0 or not config.time_budget > 0 or not self.replan_period > 0 or iterations < 0:
            raise ConfigError(
                f"node '{name}': need safety_margin >= 0, time_budget > 0, replan_period > 0,"
                " iterations >= 0"
            )
        if seed >= 0 and iterations == 0:  # a seed asks for reproducible paths: no wall time
            iterations = REPRODUCIBLE_ITERATIONS
        rrtstar = RRTStarConfig(
            time_budget=config.time_budget, iterations=iterations, seed=seed if seed >= 0 else None
        )
        self.planner = Planner(replace(config, inflation=inflation, rrtstar=rrtstar))
        self.grid: GridMap | None = None
        self.pose: np.ndarray | None = None
        self.pose_frame = MAP_FRAME if self.pose_topic == "state/pose_map" else ODOM_FRAME
        self.map_to_odom: np.ndarray | None = None  # with a map pose: the localizer's correction
        self.goal: msgs.Goal | None = None
        self.path = np.zeros((0, 3))
        self.path_margin: float | None = None  # the clearance `path` was planned with
        self._last_plan = -math.inf
        self.plans = 0
        self.failures = 0

        self.path_pub = self.publisher("plan/path", frame="map")
        self.status_pub = self.publisher(f"status/{name}", msgs.Status)
        self.subscribe(goal_topic, self.on_goal, msgs.Goal)
        self.subscribe("map", self.on_map)
        subscribe_pose(self, self.pose_topic, self.on_pose)
        self.subscribe("behaviour/status", self.on_status)

    # -- inputs ------------------------------------------------------------------------------
    def on_pose(self, msg: msgs.Odometry | msgs.PoseEstimate) -> None:
        first = self.pose is None
        self.pose = np.asarray(msg.pose, dtype=np.float64).copy()
        if isinstance(msg, msgs.PoseEstimate):
            self.map_to_odom = np.asarray(msg.map_to_odom, dtype=np.float64).copy()
        if first and self.goal is not None and len(self.path) == 0:
            self.replan("pose arrived")

    def on_map(self, msg: msgs.OccupancyGrid) -> None:
        grid = GridMap.from_msg(msg)
        if self.despeckle_width > 1:
            grid = despeckle(grid, self.despeckle_width)
        self.grid = grid
        self.planner.set_map(grid)
        if self.goal is None:
            return
        if len(self.path) == 0:
            self.replan("map arrived")
        elif self.planner.path_blocked(self.path, self._progress_index(), self.path_margin):
            self.replan("path blocked by the new map")

    def on_goal(self, msg: msgs.Goal) -> None:
        if msg.command == "stop":
            stopped = self.goal
            self.goal = None
            self.path = np.zeros((0, 3))
            self.path_pub.publish(
                msgs.Path(poses=self.path, goal_id=stopped.goal_id if stopped else msg.goal_id)
            )
            return
        if msg.repeats(self.goal):
            return  # the same goal sent again: its path stands (re-planning is the map's business)
        self.goal = msg
        self.path = np.zeros((0, 3))
        self.replan("new goal")

    def on_status(self, msg: msgs.BehaviourStatus) -> None:
        if (
            self.goal is None
            or msg.behaviour != FOLLOWER_BEHAVIOUR
            or msg.goal_id != self.goal.goal_id
        ):
            return
        if msg.outcome == "reached":
            self.goal = None
        elif msg.state == "blocked" and self.now() - self._last_plan >= self.replan_period:
            self.replan("follower blocked")

    # -- planning ----------------------------------------------------------------------------
    def _progress_index(self) -> int:
        """Index of the path vertex the robot is nearest to (only the path ahead is checked)."""
        if self.pose is None or len(self.path) < 2:
            return 0
        d = np.hypot(*(self.path[:, :2] - self.pose[:2]).T)
        return max(int(np.argmin(d)) - 1, 0)

    def replan(self, why: str) -> None:
        if self.goal is None or self.grid is None or self.pose is None:
            return
        goal = self.goal
        self._last_plan = self.now()
        target = goal_in_pose_frame(goal, self.pose_frame, self.map_to_odom)
        if target is None:
            self.failures += 1
            self.path = np.zeros((0, 3))
            self.log.warning("goal frame refused", frame=goal.header.frame, pose_frame=self.pose_frame)
            self.path_pub.publish(msgs.Path(poses=self.path, goal_id=goal.goal_id))
            self._status("warn", f"goal {goal.goal_id}: frame {goal.header.frame!r} is not "
                                 f"{self.pose_frame!r} (nor one it can be moved from)")
            return
        res = self.planner.plan(self.pose, target)
        self.plans += 1
        if res.ok:
            self.path = res.poses
            self.path_margin = float(res.details["margin"])
            self.log.info(
                "planned",
                why=why,
                by=res.algorithm,
                length=round(res.length, 3),
                margin=res.details.get("margin"),
                time=round(res.elapsed, 3),
            )
            self.path_pub.publish(msgs.Path(poses=res.poses, goal_id=goal.goal_id))
            self._status(
                "ok", f"path to goal {goal.goal_id}: {res.length:.2f} m by {res.algorithm}"
            )
        else:
            self.failures += 1
            self.path = np.zeros((0, 3))
            self.log.warning("no path", why=why, reason=res.message)
            self.path_pub.publish(msgs.Path(poses=self.path, goal_id=goal.goal_id))
            self._status("warn", f"goal {goal.goal_id}: {res.message}")

    def _status(self, level: str, message: str) -> None:
        self.status_pub.publish(
            msgs.Status(
                node=self.name,
                level=level,
                message=message,
                counters={"plans": float(self.plans), "failures": float(self.failures)},
            )
        )
