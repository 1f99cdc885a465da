"""The Bug2 node: navigate to each goal through unknown obstacles with sonar and IR only.

    goal (command "go")   → Bug2 from the current pose; a running goal ends as aborted
    goal (command "stop") → stop now (outcome aborted)
    cmd/twist, behaviour/status (behaviour "bug2": state, hit and leave points, distance to
    goal, outcome reached | unreachable | timed_out | aborted)

The goal is taken in the frame of the pose topic (`odom` for state/pose). A goal that arrives
before the first pose waits for it. Inputs and outputs: `behaviour_node`; the maths:
`omnizen.stack.behaviours.bug2`.

Restart: with `state_file` set, the node keeps the running goal's M-line, state, hit point and
wall side there (`Bug2.snapshot`, written when they change). Restarted by the supervisor and
given the same goal again (same id and place: the scenario runner re-sends it), it carries on
with that run (`Bug2.resume`) instead of starting a new one from wherever the robot stands,
which on a long maze run under repeated restarts never got anywhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from omnizen.stack.behaviours.behaviour_node import BehaviourNode
from omnizen.stack.behaviours.bug2 import BOUNDARY_FOLLOWING, Bug2, Bug2Params
from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.behaviours.ranges import ObstacleMemory
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.state_file import read_state, write_state

BEHAVIOUR = "bug2"
STATE_PERIOD_S = 0.5  # s between state-file writes during a boundary walk


class Bug2Node(BehaviourNode):
    """Bug2 navigation; see the module docstring."""

    def __init__(self, name: str = "bug2", **kw: Any) -> None:
        super().__init__(name, **kw)
        params = self.declare_params(Bug2Params, rename={"speed": "mline_speed"})
        memory = ObstacleMemory(self.robot, self.memory_params)
        self.bug = Bug2(self.robot, params, self.follow_params, self.limits, memory,
                        OmniKinematics.from_robot(self.robot))
        self._pending: msgs.Goal | None = None
        self.state_file = str(self.declare_param(
            "state_file", "", "file the node keeps its running goal in, to resume after a restart ('': none)"))
        self._resume = read_state(self.state_file) if self.state_file else None
        self._saved_key: tuple[Any, ...] | None = None

    @property
    def core(self) -> Bug2:
        return self.bug

    @property
    def active(self) -> bool:
        return self.bug.active or self._pending is not None

    def start(self, goal: msgs.Goal) -> None:
        if self.bug.active:
            self.bug.stop(self.now())
            self.publish_status(force=True, message="pre-empted by a new goal")
        self._pending = goal
        if self.poses.alive(self.now()):
            self._start_pending(self.poses.latest(), self.poses.stamp)

    def _start_pending(self, pose: FloatArray | None, t: float) -> None:
        """Start the waiting goal from `pose` at data time `t` (the core runs on data time)."""
        goal = self._pending
        if goal is None or pose is None:
            return
        self._pending = None
        snap, self._resume = self._resume, None
        if snap is not None and self._same_goal(snap, goal):
            try:
                self.bug.resume(snap, pose, t)
                self.log.info("resumed the goal's run", goal_id=goal.goal_id, state=self.bug.status.state)
                return
            except ValueError as exc:
                self.log.warning("ignored the state file", file=self.state_file, error=str(exc))
        self.bug.set_goal((goal.x, goal.y), pose, t, goal.goal_id)

    @staticmethod
    def _same_goal(snap: dict[str, Any], goal: msgs.Goal) -> bool:
        """Whether a snapshot is of this goal (its id and place): another goal starts afresh."""
        try:
            gx, gy = (float(v) for v in snap["goal"])
            return int(snap["goal_id"]) == goal.goal_id and abs(gx - goal.x) < 1e-6 and abs(gy - goal.y) < 1e-6
        except (KeyError, TypeError, ValueError):
            return False

    def _save_state(self) -> None:
        """Write the running goal's snapshot when what it holds has changed (a goal, hit or
        leave), and every STATE_PERIOD_S of a boundary walk (the obstacle followed moves on)."""
        st = self.bug.status
        walk = int(self.now() / STATE_PERIOD_S) if st.state == BOUNDARY_FOLLOWING else -1
        key = (st.state, st.goal_id, len(st.hit_points), len(st.leave_points), walk)
        if key == self._saved_key:
            return
        self._saved_key = key
        write_state(self.state_file, self.bug.snapshot() or {})

    def stop(self) -> None:
        self._pending = None
        self.bug.stop(self.now())
        if self.state_file:
            self._save_state()

    def control(self, pose: FloatArray, now: float) -> Twist:
        self._start_pending(pose, now)
        cmd = self.bug.step(pose, now)
        if self.state_file:
            self._save_state()
        return cmd

    def status(self) -> msgs.BehaviourStatus:
        st = self.bug.status
        goal = np.asarray(st.goal if st.goal is not None else (np.nan, np.nan), dtype=np.float64)
        return msgs.BehaviourStatus(
            behaviour=BEHAVIOUR,
            state=st.state,
            outcome=st.outcome,
            goal_id=st.goal_id,
            goal=goal,
            distance_to_goal=st.distance_to_goal,
            hit_points=np.asarray(st.hit_points, dtype=np.float64).reshape(-1, 2),
            leave_points=np.asarray(st.leave_points, dtype=np.float64).reshape(-1, 2),
            message=st.message,
        )
