"""The explore behaviour node: drive to frontiers until no reachable frontier remains.

    map, state/pose (or state/pose_map), behaviour/status (the follower's) → goal,
    behaviour/status (behaviour "explore")

Every `period` it looks at the latest map (FrontierExplorer): with no current target, or when
the follower reports the target reached or unreachable (no_path), or when the target's
frontier has been mapped away, it sends the best frontier's target as a new `goal` (the
planner and follower do the driving). A target that could not be reached, or was reached
without clearing its frontier, is blacklisted; one pursued longer than `goal_timeout` too.
When no reachable frontier is left it sends a stop goal and reports state "done", outcome
"reached". The frontier maths is `omnizen.stack.frontier`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnizen.planners.clearance import InflationConfig
from omnizen.stack import msgs
from omnizen.stack.errors import ConfigError
from omnizen.stack.frontier import Frontier, FrontierConfig, FrontierExplorer
from omnizen.stack.gridmap import GridMap
from omnizen.stack.node import Node
from omnizen.stack.robot import load_robot

POSE_TOPICS = ("state/pose", "state/pose_map")
BEHAVIOUR = "explore"
FOLLOWER_BEHAVIOUR = "follow_path"


class ExploreNode(Node):
    """Frontier exploration: picks goals for the planner until the map is complete."""

    def __init__(self, name: str = "explore", **kw: Any) -> None:
        super().__init__(name, **kw)
        robot_path = self.declare_param("robot", "", "robot.toml path; empty: the shipped one")
        self.period = self.declare_param("period", 1.0, "s between frontier updates")
        self.goal_timeout = self.declare_param(
            "goal_timeout", 60.0, "s before a target is given up"
        )
        margin = self.declare_param("safety_margin", 0.05, "m of clearance beyond the robot radius")
        min_size = self.declare_param("min_frontier_size", 6, "cells in the smallest frontier kept")
        gain = self.declare_param("gain_weight", 0.0, "m of path traded per m of frontier length")
        self.pose_topic = self.declare_param(
            "pose_topic", "state/pose", f"robot pose, one of {POSE_TOPICS}"
        )
        self.goal_id_base = self.declare_param("goal_id_base", 1000, "first goal_id this node uses")
        if self.pose_topic not in POSE_TOPICS or not self.period > 0 or not self.goal_timeout > 0:
            raise ConfigError(
                f"node '{name}': pose_topic one of {POSE_TOPICS}; period, goal_timeout > 0"
            )
        robot = load_robot(robot_path or None)
        self.explorer = FrontierExplorer(
            FrontierConfig(
                min_cluster_size=min_size,
                gain_weight=gain,
                inflation=InflationConfig(robot_radius=robot.chassis_radius, safety_margin=margin),
            )
        )
        self.grid: GridMap | None = None
        self.pose: np.ndarray | None = None
        self.current: Frontier | None = None
        self.goal_id = self.goal_id_base
        self._goal_sent = -math.inf
        self._follower_outcome = ""
        self.done = False
        self.targets = 0

        self.goal_pub = self.publisher("goal", frame="map")
        self.status_pub = self.publisher("behaviour/status")
        self.subscribe("map", self.on_map)
        pose_type = msgs.PoseEstimate if self.pose_topic == "state/pose_map" else msgs.Odometry
        self.subscribe(self.pose_topic, self.on_pose, pose_type)
        self.subscribe("behaviour/status", self.on_status)
        self.timer(self.period, self.on_tick)

    def on_map(self, msg: msgs.OccupancyGrid) -> None:
        self.grid = GridMap.from_msg(msg)

    def on_pose(self, msg: msgs.Odometry | msgs.PoseEstimate) -> None:
        self.pose = np.asarray(msg.pose, dtype=np.float64).copy()

    def on_status(self, msg: msgs.BehaviourStatus) -> None:
        if msg.behaviour == FOLLOWER_BEHAVIOUR and msg.goal_id == self.goal_id and msg.outcome:
            self._follower_outcome = msg.outcome

    def on_tick(self) -> None:
        if self.grid is None or self.pose is None or self.done:
            self._status(
                "waiting for map and pose" if not self.done else "no reachable frontier left"
            )
            return
        now = self.now()
        outcome, self._follower_outcome = self._follower_outcome, ""
        if self.current is not None and (
            outcome in ("no_path", "aborted") or now - self._goal_sent > self.goal_timeout
        ):
            self.explorer.mark_failed(self.current)  # could not get there
            self.current = None
        step = self.explorer.step(self.grid, self.pose[:2])
        marked = False
        if step.done:
            self.done = True
            self.current = None
            self.goal_pub.publish(msgs.Goal(command="stop", goal_id=self.goal_id))
            self.log.info(
                "exploration done", targets=self.targets, unreachable_frontiers=step.unreachable
            )
            self._status("no reachable frontier left", outcome="reached")
            return
        if self.current is not None and outcome == "reached":
            if self._still_open(self.current, step.frontiers):
                self.explorer.mark_failed(
                    self.current
                )  # reached, yet its frontier stays: unobservable
                marked = True
            self.current = None
        if self.current is not None and not self._still_open(self.current, step.frontiers):
            self.current = None  # mapped away while driving: pick the next one now
        if self.current is None:
            if marked:
                step = self.explorer.step(self.grid, self.pose[:2])
            if step.best is None:
                self._status("no reachable frontier left")
                return
            self.current = step.best
            self.goal_id += 1
            self.targets += 1
            self._goal_sent = now
            x, y = self.current.target
            self.goal_pub.publish(msgs.Goal(x=x, y=y, goal_id=self.goal_id))
        self._status(f"{len(step.frontiers)} reachable frontiers")

    @staticmethod
    def _still_open(target: Frontier, frontiers: list[Frontier], radius: float = 0.5) -> bool:
        """Whether a frontier near the target's still exists in the latest step."""
        tx, ty = target.target
        return any(math.hypot(f.target[0] - tx, f.target[1] - ty) <= radius for f in frontiers)

    def _status(self, message: str, outcome: str = "") -> None:
        goal = np.array(self.current.target) if self.current is not None else np.full(2, np.nan)
        dist = (
            float(np.hypot(*(goal - self.pose[:2])))
            if self.current is not None and self.pose is not None
            else math.nan
        )
        self.status_pub.publish(
            msgs.BehaviourStatus(
                behaviour=BEHAVIOUR,
                state="done"
                if self.done
                else ("exploring" if self.current is not None else "idle"),
                outcome=outcome,
                goal_id=self.goal_id,
                goal=goal,
                distance_to_goal=dist,
                message=message,
            )
        )
