"""The wall-follow node: keep a wall on one side, e.g. to solve a maze by the hand rule.

    goal (command "go")   → start following (from `seek`); the goal, if reached within
                            `goal_tolerance`, ends the run as reached (a maze's exit)
    goal (command "stop") → stop now (outcome aborted)
    cmd/twist, behaviour/status (behaviour "wallfollow": state seek | follow | lost | blind,
    distance to goal, outcome reached | timed_out | aborted)

With `autostart` it starts at once without a goal; with `laps` = N the run ends (reached)
after N laps round the boundary it follows (Bug2's loop-closure test, `LapCounter`), e.g. one
lap of a room; losing the wall starts the lap again at the next wall. Inputs and outputs: `behaviour_node`; the maths: `omnizen.stack.behaviours.wallfollow`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnizen.stack.behaviours.behaviour_node import BehaviourNode
from omnizen.stack.behaviours.bug2 import ABORTED, REACHED, TIMED_OUT
from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.behaviours.loop_closure import LAP, WALL_LOST, LapCounter
from omnizen.stack.behaviours.ranges import ObstacleMemory
from omnizen.stack.behaviours.wallfollow import WallFollower
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError

BEHAVIOUR = "wallfollow"


class WallFollowNode(BehaviourNode):
    """Wall following; see the module docstring."""

    def __init__(self, name: str = "wallfollow", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.autostart = self.declare_param("autostart", False, "follow from the start, no goal needed")
        self.goal_tolerance = self.declare_param("goal_tolerance", 0.15, "m, reaching the goal ends the run")
        self.timeout = self.declare_param("timeout", 0.0, "s per run; 0: none")
        self.laps = self.declare_param("laps", 0, "laps round the followed boundary that end the run (reached); 0: no limit")
        if not (self.goal_tolerance > 0 and self.timeout >= 0 and self.laps >= 0):
            raise ConfigError(f"node '{name}': goal_tolerance must be > 0, timeout and laps >= 0")
        self.lap_counter = LapCounter()  # the same loop-closure test as Bug2's boundary walk
        memory = ObstacleMemory(self.robot, self.memory_params)
        self.follower = WallFollower(self.robot, self.follow_params, self.limits, memory,
                                     OmniKinematics.from_robot(self.robot))
        self.running = False
        self.outcome = ""
        self.goal: FloatArray | None = None
        self.goal_id = 0
        self.started_at = math.nan
        self.distance_to_goal = math.nan

    @property
    def core(self) -> WallFollower:
        return self.follower

    @property
    def active(self) -> bool:
        return self.running

    def on_start(self) -> None:
        if self.autostart:
            self._begin(None, 0)

    def _begin(self, goal: FloatArray | None, goal_id: int) -> None:
        self.follower.reset()
        self.running, self.outcome = True, ""
        self.lap_counter.reset()
        self.goal, self.goal_id = goal, goal_id
        self.started_at = self.poses.stamp if self.poses.alive(self.now()) else self.now()  # data time

    def start(self, goal: msgs.Goal) -> None:
        if self.running:
            self.outcome = ABORTED  # the old run, reported once below
            self.publish_status(force=True, message="pre-empted by a new goal")
        self._begin(np.array([goal.x, goal.y]), goal.goal_id)

    def stop(self) -> None:
        if self.running:
            self.running, self.outcome = False, ABORTED

    def control(self, pose: FloatArray, now: float) -> Twist:
        if self.goal is not None:
            self.distance_to_goal = float(np.hypot(*(self.goal - pose[:2])))
            if self.distance_to_goal <= self.goal_tolerance:
                self.running, self.outcome = False, REACHED
                return Twist()
        if self.timeout and now - self.started_at > self.timeout:
            self.running, self.outcome = False, TIMED_OUT
            return Twist()
        cmd = self.follower.step(pose, now)
        if self.laps and self._count_laps(pose):
            self.running, self.outcome = False, REACHED
            return Twist()
        return cmd

    def _count_laps(self, pose: FloatArray) -> bool:
        """Track laps round the boundary followed; True once `laps` are complete."""
        counter = self.lap_counter
        event = counter.update(pose[:2], self.follower.state, self.follower.travel)
        if event == LAP:
            self.log.info("lap completed", lap=counter.laps, of=self.laps, walked=round(counter.last_walk, 2))
        elif event == WALL_LOST:
            self.log.info("wall lost: the lap starts again at the next wall", walked=round(counter.last_walk, 2))
        return counter.laps >= self.laps

    def status(self) -> msgs.BehaviourStatus:
        wall = self.follower.wall
        state = self.follower.state if self.running else ("done" if self.outcome else "idle")
        return msgs.BehaviourStatus(
            behaviour=BEHAVIOUR,
            state=state,
            outcome=self.outcome,
            goal_id=self.goal_id,
            goal=self.goal if self.goal is not None else np.full(2, np.nan),
            distance_to_goal=self.distance_to_goal if self.goal is not None else math.nan,
            message=self._message(wall.mode),
        )

    def _message(self, wall_mode: str) -> str:
        laps = f"{self.lap_counter.laps} of {self.laps} laps" if self.laps else ""
        if not self.running:
            return f"completed {laps}" if self.laps and self.outcome == REACHED else ""
        following = f"following a {'straight wall' if wall_mode == 'line' else 'corner'}" if wall_mode != "none" else ""
        return "; ".join(m for m in (following, laps) if m)
