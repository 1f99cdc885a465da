"""The explore behaviour node: drive to frontiers until no reachable frontier remains.

    map, state/pose (or state/pose_map), behaviour/status (the follower's) → goal,
    behaviour/status (behaviour "explore")

    (and cmd/twist while it turns on the spot to look around)

It first turns once on the spot (three 15° sonars and six short IRs see little at once).
Every `period` it looks at the latest map (FrontierExplorer): with no current target, or when
the follower reports the target reached or unreachable (no_path), or when the target's
frontier has been mapped away, it sends the best frontier's target as a new `goal` (the
planner and follower do the driving). On arrival it looks around again; a frontier still
open after that is given up within `arrival_blacklist` of the target; a target that could
not be reached, or was pursued longer than `goal_timeout`, is given up whole. With frontiers
left but none reachable it looks around (up to `max_look_arounds` times in a row).
When no reachable frontier is left it sends a stop goal and reports state "done", outcome
"reached" (or "unreachable" if it gave up boxed in). It keeps looking at the map: when a
reachable frontier appears again (a door opened, the robot was moved, the map was reset), it
explores again, unless `resume` is false. Frontiers it gave up stay given up. The maths is `omnizen.stack.behaviours.frontier`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from omnizen.planners.clearance import NODE_PREFERRED_MARGIN, InflationConfig
from omnizen.stack.behaviours.frontier import Frontier, FrontierConfig, FrontierExplorer
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import declare_robot
from omnizen.stack.estimation.pose_source import declare_pose_topic, subscribe_pose
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node

BEHAVIOUR = "explore"
FOLLOWER_BEHAVIOUR = "follow_path"


class ExploreNode(Node):
    """Frontier exploration: picks goals for the planner until the map is complete."""

    def __init__(self, name: str = "explore", **kw: Any) -> None:
        super().__init__(name, **kw)
        robot = declare_robot(self)
        self.period = self.declare_param("period", 1.0, "s between frontier updates")
        self.goal_timeout = self.declare_param(
            "goal_timeout", 60.0, "s before a target is given up"
        )
        # the clearance targets keep is the planner's (set both alike)
        inflation = self.declare_params(InflationConfig, base=InflationConfig(
            robot_radius=robot.chassis_radius, preferred_margin=NODE_PREFERRED_MARGIN, unknown_is_free=True,
        ))
        frontier = self.declare_params(FrontierConfig, rename={"min_cluster_size": "min_frontier_size"})
        self.pose_topic = declare_pose_topic(self)
        self.goal_id_base = self.declare_param("goal_id_base", 1000, "first goal_id this node uses")
        self.look_rate = self.declare_param("look_rate", 0.8, "rad/s of the look-around turns")
        self.max_look_arounds = self.declare_param(
            "max_look_arounds",
            3,
            "look-arounds in a row with no reachable frontier before giving up",
        )
        self.arrival_blacklist = self.declare_param(
            "arrival_blacklist", 1.0, "m of a frontier given up when reaching it did not clear it"
        )
        self.resume = self.declare_param(
            "resume", True, "explore again when a reachable frontier appears after it was done"
        )
        if not self.period > 0 or not self.goal_timeout > 0:
            raise ConfigError(f"node '{name}': period and goal_timeout must be > 0")
        self.explorer = FrontierExplorer(replace(frontier, inflation=inflation))
        self.grid: GridMap | None = None
        self.pose: np.ndarray | None = None
        self.current: Frontier | None = None
        self.goal_id = self.goal_id_base
        self._goal_sent = -math.inf
        self._follower_outcome = ""
        self.done = False
        self.targets = 0
        self.looks = 0  # look-arounds so far
        self.looks_in_a_row = 0  # ... while no frontier was reachable
        self._look_until = -math.inf
        self._turning = False
        self._arrival_looked = False

        self.goal_pub = self.publisher("goal", frame="map")
        self.twist_pub = self.publisher("cmd/twist", frame="base_link")
        self.status_pub = self.publisher("behaviour/status")
        self.subscribe("map", self.on_map)
        subscribe_pose(self, self.pose_topic, self.on_pose)
        self.subscribe("behaviour/status", self.on_status)
        self.timer(self.period, self.on_tick)
        self.timer(0.1, self.on_look)

    def on_map(self, msg: msgs.OccupancyGrid) -> None:
        self.grid = GridMap.from_msg(msg)

    def on_pose(self, msg: msgs.Odometry | msgs.PoseEstimate) -> None:
        self.pose = np.asarray(msg.pose, dtype=np.float64).copy()

    def on_status(self, msg: msgs.BehaviourStatus) -> None:
        if msg.behaviour == FOLLOWER_BEHAVIOUR and msg.goal_id == self.goal_id and msg.outcome:
            self._follower_outcome = msg.outcome

    # -- looking around: a slow turn on the spot -------------------------------------------
    def start_look_around(self) -> None:
        """Turn once on the spot (the narrow sonars and short IRs see little at once)."""
        self._look_until = self.now() + 2.0 * math.pi / self.look_rate
        self.looks += 1

    @property
    def looking(self) -> bool:
        return self.now() < self._look_until

    def on_look(self) -> None:
        if self.looking:
            self.twist_pub.publish(msgs.Twist(wz=self.look_rate))
            self._turning = True
        elif self._turning:
            self.twist_pub.publish(msgs.Twist())
            self._turning = False

    # -- decisions ---------------------------------------------------------------------------
    def on_tick(self) -> None:
        if self.grid is None or self.pose is None:
            self._status("waiting for map and pose")
            return
        if self.done:
            if not (self.resume and self.explorer.step(self.grid, self.pose[:2]).best is not None):
                self._status("no reachable frontier left")
                return
            self.done = False
            self.looks_in_a_row = 0
            self.log.info("a reachable frontier appeared: exploring again")
        if self.looks == 0:
            self.start_look_around()  # first look, before any decision
        if self.looking:
            self._status("looking around")
            return
        now = self.now()
        outcome, self._follower_outcome = self._follower_outcome, ""
        if self.current is not None and (
            outcome in ("no_path", "aborted") or now - self._goal_sent > self.goal_timeout
        ):
            self.explorer.mark_failed(self.current)  # could not get there
            self.current = None
        step = self.explorer.step(self.grid, self.pose[:2])
        if step.done:
            # Frontiers left but none reachable may be the robot boxed in by uncertain cells
            # around it: look around (firming up the map nearby) before concluding.
            if step.unreachable and self.looks_in_a_row < self.max_look_arounds:
                self.looks_in_a_row += 1
                self.start_look_around()
                self._status("no frontier reachable: looking around")
            else:
                self._finish(step.unreachable)
            return
        if self.current is not None and outcome == "reached":
            if not self._arrival_looked:
                self._arrival_looked = True
                self._follower_outcome = "reached"  # decide after the look
                self.start_look_around()
                self._status("looking around at the target")
                return
            if self._still_open(self.current, step.frontiers):
                # reached and looked, yet its frontier stays: that part is not visible from here
                self.explorer.mark_failed(self.current, near=self.arrival_blacklist)
                step = self.explorer.step(self.grid, self.pose[:2])
                if step.done:
                    self._finish(step.unreachable)
                    return
            self.current = None
        if self.current is not None and not self._still_open(self.current, step.frontiers):
            self.current = None  # mapped away while driving: pick the next one now
        if self.current is None:
            if step.best is None:  # frontiers, none reachable from here: look, then give up
                if self.looks_in_a_row >= self.max_look_arounds:
                    self._finish(step.unreachable, outcome="unreachable")
                else:
                    self.looks_in_a_row += 1
                    self.start_look_around()
                    self._status("no frontier reachable yet: looking around")
                return
            self.looks_in_a_row = 0
            self._arrival_looked = False
            self.current = step.best
            self.goal_id += 1
            self.targets += 1
            self._goal_sent = now
            x, y = self.current.target
            self.goal_pub.publish(msgs.Goal(x=x, y=y, goal_id=self.goal_id))
        self._status(f"{len(step.frontiers)} reachable frontiers")

    def _finish(self, unreachable: int, outcome: str = "reached") -> None:
        self.done = True
        self.current = None
        self.goal_pub.publish(msgs.Goal(command="stop", goal_id=self.goal_id))
        self.log.info("exploration done", targets=self.targets, unreachable_frontiers=unreachable)
        self._status("no reachable frontier left", outcome=outcome)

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
