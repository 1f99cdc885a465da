"""What the wall-follow and Bug2 nodes share: inputs, outputs, parameters, the control tick.

    state/pose (or state/pose_map, odom/wheel), sensors/sonar, sensors/ir, goal (in its own
    frame, map or odom: put into the pose's frame by GoalFrames), state/pose_map (the map → odom
    correction, when a localizer runs)
        → cmd/twist (base_link, at `rate` while the behaviour is active, one zero twist when
          it ends or loses its pose), behaviour/status (on every change of state, outcome or
          message, else at `status_rate`)

Control runs on the pose stream (`PoseDrivenNode`), and range readings are placed on the
pose interpolated at their stamps: each beam at its own (`Ranges.measured_since`: a sonar
message carries a cycle of pings a slot apart), and only beams measured since the last one.

A subclass builds its core from `robot`, `limits`, `follow_params` and `memory_params`, and
implements `start(goal)`, `stop()`, `active`, `control(pose, now)` and `status()`.
"""

from __future__ import annotations

import math
from typing import Any

from omnizen.stack.behaviours.limits import Twist, TwistLimits
from omnizen.stack.behaviours.ranges import MemoryParams
from omnizen.stack.behaviours.wallfollow import WallFollowParams
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.estimation.pose_driven_node import PoseDrivenNode
from omnizen.stack.estimation.pose_source import GoalFrames
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError


class BehaviourNode(PoseDrivenNode):
    """Base of the behaviour nodes; see the module docstring."""

    def __init__(self, name: str, **kw: Any) -> None:
        super().__init__(name, **kw)
        self.status_rate = self.declare_param("status_rate", 2.0, "Hz, behaviour/status heartbeat")
        self.limits = self.declare_params(TwistLimits)
        self.follow_params = self.declare_params(WallFollowParams)
        self.memory_params = self.declare_params(MemoryParams, rename={"max_age": "memory_age"})
        if not self.status_rate > 0:
            raise ConfigError(f"node '{name}': status_rate must be > 0")

        self._beam_times: dict[str, FloatArray] = {}  # per ring, its last message's beam times
        self._driving = False  # cmd/twist is ours: a zero twist is owed when we stop
        self._last_status: tuple[str, str, str] = ("", "", "")
        self._last_status_time = -math.inf
        self._goal: msgs.Goal | None = None  # the last goal started (as sent, in its frame)
        self.goal_frames = GoalFrames(self, self.pose_topic)

        self.subscribe("sensors/sonar", self.on_sonar)
        self.subscribe("sensors/ir", self.on_ir)
        self.subscribe("goal", self.on_goal)

    # -- the subclass's part ---------------------------------------------------------------

    @property
    def core(self) -> Any:
        """The behaviour core: has observe(ring, ranges, valid, pose, t, fresh) and a limiter."""
        raise NotImplementedError

    @property
    def active(self) -> bool:
        raise NotImplementedError

    def start(self, goal: msgs.Goal) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def control(self, pose: FloatArray, now: float) -> Twist:
        raise NotImplementedError

    def status(self) -> msgs.BehaviourStatus:
        raise NotImplementedError

    # -- inputs ----------------------------------------------------------------------------

    def on_sonar(self, msg: msgs.Ranges) -> None:
        self._observe("sonar", msg)

    def on_ir(self, msg: msgs.Ranges) -> None:
        self._observe("ir", msg)

    def _observe(self, ring: str, msg: msgs.Ranges) -> None:
        # Each beam on the pose at its own measurement time: the newest pose may be from
        # before or after it, and a spinning robot turns noticeably in between.
        groups = msg.measured_since(self._beam_times.get(ring))
        self._beam_times[ring] = msg.beam_times()
        for stamp, fresh in groups:
            pose = self.poses.at(stamp)
            if pose is None:
                continue
            try:
                self.core.observe(ring, msg.ranges, msg.valid, pose, stamp, fresh)
            except ValueError as exc:  # a ring of another size than robot.toml says
                self.log.warning("ignored range reading", ring=ring, error=str(exc))
                return

    def on_goal(self, msg: msgs.Goal) -> None:
        if msg.command == "stop":
            self.log.info("stop command")
            self.stop()
            self._goal = None
        elif self.active and msg.repeats(self._goal):
            pass  # sent again before the sender saw our status: the status below answers it
        else:
            try:
                local = self.goal_frames.to_pose_frame(msg)
            except ValueError as exc:
                self.log.warning("goal rejected", error=str(exc), goal_id=msg.goal_id)
                return
            self.log.info("new goal", x=local.x, y=local.y, frame=self.goal_frames.frame, goal_id=msg.goal_id,
                          sent_in=msg.header.frame or "map")
            self.start(local)
            self._goal = msg
        self.publish_status(force=True)

    # -- control ---------------------------------------------------------------------------

    def control_step(self, pose: FloatArray, stamp: float) -> None:
        """One control cycle on the pose at `stamp` (data time); the command carries that stamp."""
        if not self.active:
            self._halt()
            self.publish_status()
            return
        cmd = self.control(pose, stamp)
        if self.active:
            self.twist_pub.publish(msgs.Twist(vx=cmd.vx, vy=cmd.vy, wz=cmd.wz), stamp=stamp)
            self._driving = True
        else:
            self._halt()
        self.publish_status()

    def on_watchdog(self) -> None:
        if not self.poses.alive(self.now()):
            self._halt()
            self.core.limiter.reset()  # the robot is stopped: ramp up again from zero
            self.publish_status(message="waiting for a pose")
        elif not self.active:
            self._halt()
            self.publish_status()

    def _halt(self) -> None:
        """One zero twist when this behaviour stops driving; then leave cmd/twist to others."""
        if self._driving:
            self.twist_pub.publish(msgs.Twist())
            self._driving = False

    def on_shutdown(self) -> None:
        self._halt()

    def publish_status(self, force: bool = False, message: str | None = None) -> None:
        msg = self.status()
        if message is not None:
            msg.message = message
        key = (msg.state, msg.outcome, msg.message)
        now = self.now()
        if not force and key == self._last_status and now - self._last_status_time < 1.0 / self.status_rate:
            return
        if key[:2] != self._last_status[:2]:
            pose = self.poses.latest()
            where = {} if pose is None else {"x": round(float(pose[0]), 3), "y": round(float(pose[1]), 3)}
            self.log.info("state", state=msg.state, outcome=msg.outcome, message=msg.message, **where)
        self._last_status, self._last_status_time = key, now
        self.status_pub.publish(msg)
