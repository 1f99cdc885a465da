"""The navigate node: reach a goal on a known map without being told the start pose.

    goal (command "go")             held while the robot looks around (turn on the spot, then
                                    follow walls) until the localizer has converged (and
                                    stayed so over `settle_time` and `settle_distance`), then
                                    handed on `plan_goal_topic` (frame kept; none: `map`);
                                    taken back (a stop there) if the localizer loses the robot
                                    for `lost_time`, and released again once it is back
    goal (command "stop")           stop looking around, or pass the stop on to the planner
    status/<localizer>              the localizer's report: counters `converged`, `jumps`
                                    (to another hypothesis) and `ambiguous` (0 or 1; the map
                                    is symmetric, see `localization.rotational_symmetry`)
    behaviour/status (follow_path)  the path follower's outcome for the goal
    → cmd/twist (only while looking around), `plan_goal_topic`, behaviour/status (behaviour
      "navigate": state idle | spin | wander | navigating | done, the follower's distance
      to goal once navigating, outcome reached | no_path | not_localized | aborted)

The look-around drives on odometry (`pose_topic` odom/wheel or state/pose): the map pose
jumps while the filter searches. The planner and path follower run on `state/pose_map` and
listen to `plan_goal_topic` instead of `goal` (configs/navigate.toml). Inputs and outputs of
the look-around are `behaviour_node`'s; the logic: `omnizen.stack.behaviours.navigate`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnizen.stack.behaviours.behaviour_node import BehaviourNode
from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.behaviours.navigate import LOCALIZING, NAVIGATING, NavigateParams, Navigator
from omnizen.stack.behaviours.ranges import ObstacleMemory
from omnizen.stack.behaviours.wallfollow import WallFollower
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError

BEHAVIOUR = "navigate"
FOLLOWER_BEHAVIOUR = "follow_path"
CONVERGED, JUMPS, AMBIGUOUS = "converged", "jumps", "ambiguous"  # the localizer's status counters


class NavigateNode(BehaviourNode):
    """Look around until localized, then let the planner and follower drive; see the module."""

    def __init__(self, name: str = "navigate", **kw: Any) -> None:
        super().__init__(name, **kw)
        if self.pose_topic == "state/pose_map":
            raise ConfigError(f"node '{name}': pose_topic must be odometry (odom/wheel or state/pose): "
                              "the map pose jumps while the localizer searches")
        params = self.declare_params(NavigateParams)
        status_topic = self.declare_param("localizer_status", "status/localization",
                                          "the localizer's status topic (counter 'converged')")
        goal_topic = self.declare_param("plan_goal_topic", "plan/goal", "where the released goal goes")
        if goal_topic == "goal":
            raise ConfigError(f"node '{name}': plan_goal_topic must not be 'goal' (the goals it holds)")
        memory = ObstacleMemory(self.robot, self.memory_params)
        look = WallFollower(self.robot, self.follow_params, self.limits, memory,
                            OmniKinematics.from_robot(self.robot))
        self.nav = Navigator(params, look)
        self.held: msgs.Goal | None = None
        self._follow: msgs.BehaviourStatus | None = None  # the follower's last status for our goal
        self.plan_goal_pub = self.publisher(goal_topic, msgs.Goal, frame="map")
        self.subscribe(status_topic, self.on_localizer, msgs.Status)
        self.subscribe("behaviour/status", self.on_behaviour_status)

    # -- BehaviourNode ------------------------------------------------------------------------

    @property
    def core(self) -> WallFollower:
        return self.nav.look

    @property
    def active(self) -> bool:
        return self.nav.driving

    def start(self, goal: msgs.Goal) -> None:
        if goal.repeats(self.held) and self.nav.phase in (*LOCALIZING, NAVIGATING):
            return  # sent again until acknowledged: the status answers it
        if self.nav.phase == NAVIGATING:  # pre-empted: the planner gets the new goal later
            self.plan_goal_pub.publish(msgs.Goal(command="stop", goal_id=self.nav.goal_id))
        self.held, self._follow = goal, None
        t = self.poses.stamp if self.poses.alive(self.now()) else self.now()  # data time
        self.nav.start(goal.goal_id, t)

    def stop(self) -> None:
        if self.nav.phase == NAVIGATING:
            self.plan_goal_pub.publish(msgs.Goal(command="stop", goal_id=self.nav.goal_id))
        self.nav.stop()

    def control(self, pose: FloatArray, now: float) -> Twist:
        cmd = self.nav.step(pose, now)
        if self.nav.released() and self.held is not None:
            self.log.info("localized: goal released", after=round(now - self.nav.started, 2),
                          x=self.held.x, y=self.held.y, frame=self.held.header.frame or "map")
            self.plan_goal_pub.publish(self.held)
            self.publish_status(force=True)
        return cmd

    def status(self) -> msgs.BehaviourStatus:
        nav, follow = self.nav, self._follow
        goal = np.array([self.held.x, self.held.y]) if self.held is not None else np.full(2, np.nan)
        distance, message = math.nan, ""
        if nav.phase in LOCALIZING:
            message = (f"localizing: converged for {nav.converged_for(self.poses.stamp):.1f} s, "
                       f"{nav.travelled_converged():.2f} m")
        elif follow is not None:
            distance, message = follow.distance_to_goal, follow.message
        else:
            message = nav.reason
        if math.isfinite(nav.localized_at):
            message = "; ".join(m for m in (f"localized after {nav.localized_at - nav.started:.1f} s",
                                            message) if m)
        if nav.relocalizations:
            message += f" (looked around again {nav.relocalizations}x)"
        return msgs.BehaviourStatus(behaviour=BEHAVIOUR, state=nav.phase, outcome=nav.outcome,
                                    goal_id=nav.goal_id, goal=goal, distance_to_goal=distance,
                                    message=message)

    # -- inputs -------------------------------------------------------------------------------

    def on_localizer(self, msg: msgs.Status) -> None:
        was = self.nav.phase
        c = msg.counters
        self.nav.localized(c.get(CONVERGED, 0.0) > 0.5, msg.header.stamp, c.get(AMBIGUOUS, 0.0) > 0.5,
                           int(c.get(JUMPS, 0.0)))
        if self.nav.withdrawn():
            self.log.warning("the localizer lost the robot (or jumped): goal withdrawn, looking around "
                             "again", times=self.nav.relocalizations)
            self.plan_goal_pub.publish(msgs.Goal(command="stop", goal_id=self.nav.goal_id))
        elif self.nav.phase != was:
            self.log.warning("giving up", reason=self.nav.reason)
        if self.nav.phase != was:
            self.publish_status(force=True)

    def on_behaviour_status(self, msg: msgs.BehaviourStatus) -> None:
        if msg.behaviour != FOLLOWER_BEHAVIOUR or msg.goal_id != self.nav.goal_id:
            return
        if self.nav.phase != NAVIGATING:
            return
        self._follow = msg
        self.nav.follower(msg.outcome)
        self.publish_status(force=bool(msg.outcome))
