"""The Bug2 node: navigate to each goal through unknown obstacles with sonar and IR only.

    goal (command "go")   → Bug2 from the current pose; a running goal ends as aborted
    goal (command "stop") → stop now (outcome aborted)
    cmd/twist, behaviour/status (behaviour "bug2": state, hit and leave points, distance to
    goal, outcome reached | unreachable | timed_out | aborted)

The goal is taken in the frame of the pose topic (`odom` for state/pose). A goal that arrives
before the first pose waits for it. Inputs and outputs: `behaviour_node`; the maths:
`omnizen.stack.behaviours.bug2`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from omnizen.stack.behaviours.behaviour_node import BehaviourNode
from omnizen.stack.behaviours.bug2 import Bug2, Bug2Params
from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.behaviours.ranges import ObstacleMemory
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.runtime import msgs

BEHAVIOUR = "bug2"


class Bug2Node(BehaviourNode):
    """Bug2 navigation; see the module docstring."""

    def __init__(self, name: str = "bug2", **kw: Any) -> None:
        super().__init__(name, **kw)
        params = self.declare_params(Bug2Params, rename={"speed": "mline_speed"})
        memory = ObstacleMemory(self.robot, self.memory_params)
        self.bug = Bug2(self.robot, params, self.follow_params, self.limits, memory,
                        OmniKinematics.from_robot(self.robot))
        self._pending: msgs.Goal | None = None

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
        self.bug.set_goal((goal.x, goal.y), pose, t, goal.goal_id)

    def stop(self) -> None:
        self._pending = None
        self.bug.stop(self.now())

    def control(self, pose: FloatArray, now: float) -> Twist:
        self._start_pending(pose, now)
        return self.bug.step(pose, now)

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
