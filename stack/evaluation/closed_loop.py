"""Run a behaviour core against an in-process simulator, faster than real time.

The loop is what the node graph does, without processes: the simulator's encoders and
compass feed a `PoseEKF` (wheel odometry + compass, no GPS: the estimate drifts like the
real one would), range readings go to the behaviour with that estimate, and the behaviour's
twist goes through the inverse kinematics to the wheels. Ground truth is only recorded, for
evaluation. Used by the behaviour tests and benchmarks.

`sim` is anything with the `omnizen.sim.Simulator` interface (set_wheel_speeds, step,
truth, contacts, robot, world); this module does not import the simulator.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.estimation.fusion import PoseEKF


class Behaviour(Protocol):
    def observe(
        self,
        ring: str,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        pose: npt.ArrayLike,
        t: float,
        fresh: npt.ArrayLike | None = None,
    ) -> None: ...

    def step(self, pose: npt.ArrayLike, t: float) -> Twist: ...


@dataclass
class LoopResult:
    """What happened in one run. Arrays hold one row per control step."""

    sim_time: float
    wall_time: float
    truth: FloatArray  # (N, 3) ground-truth poses (world)
    estimate: FloatArray  # (N, 3) the stack's pose estimate (odom = world at t = 0)
    commands: FloatArray  # (N, 3) limited body twists sent
    collisions: int  # contact episodes with the world
    min_clearance: float  # m, chassis edge to the nearest obstacle over the run
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def path_length(self) -> float:
        """Length of the true trajectory (m)."""
        return float(np.sum(np.hypot(*np.diff(self.truth[:, :2], axis=0).T))) if len(self.truth) > 1 else 0.0

    @property
    def pose_rmse(self) -> float:
        """RMS position error of the estimate against truth (m)."""
        err = self.estimate[:, :2] - self.truth[:, :2]
        return float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) if len(err) else 0.0


def run_closed_loop(
    sim: Any,
    behaviour: Behaviour,
    *,
    max_time: float,
    control_period: float = 0.05,
    stop_when: Callable[[float, FloatArray], bool] | None = None,
) -> LoopResult:
    """Run until `stop_when(sim_time, truth_pose)` is true or `max_time` (sim s) has passed."""
    robot = sim.robot
    kin = OmniKinematics.from_robot(robot)
    ekf = PoseEKF.from_robot(robot)
    ekf.reset(sim.truth())  # odom starts on the world's start pose
    base: tuple[FloatArray, float] | None = None  # encoder reading the EKF has reached
    pending: tuple[FloatArray, float] | None = None  # newest encoder reading not yet fused

    def flush() -> None:
        # Encoder angles are cumulative, so several readings fuse as one increment: the EKF
        # only needs to be current when a measurement or the controller uses the pose.
        nonlocal base, pending
        if pending is None:
            return
        if base is not None:
            ekf.predict_wheels(pending[0] - base[0], pending[1] - base[1])
        base, pending = pending, None

    truth, est, cmds = [], [], []
    min_clear = np.inf
    t0 = time.perf_counter()
    sim.set_wheel_speeds(np.zeros(3))
    while sim.time < max_time:
        for name, r in sim.step(control_period):
            if name == "encoders":
                pending = (r.angles.copy(), r.stamp)
            elif name == "compass":
                flush()
                ekf.update_compass(r.yaw, r.variance)
            elif name in ("sonar", "ir"):
                flush()
                fresh = r.beam_stamps >= r.stamp - 1e-9
                behaviour.observe(name, r.ranges, r.valid, ekf.pose, r.stamp, fresh)
        flush()
        pose = ekf.pose
        cmd = behaviour.step(pose, sim.time)
        sim.set_wheel_speeds(kin.inverse_body(np.array(cmd)))
        true_pose = np.asarray(sim.truth())
        truth.append(true_pose)
        est.append(pose)
        cmds.append(np.array(cmd))
        min_clear = min(min_clear, sim.contacts().clearance)
        if stop_when is not None and stop_when(sim.time, true_pose):
            break
    contacts = sim.contacts()
    return LoopResult(
        sim_time=sim.time,
        wall_time=time.perf_counter() - t0,
        truth=np.array(truth).reshape(-1, 3),
        estimate=np.array(est).reshape(-1, 3),
        commands=np.array(cmds).reshape(-1, 3),
        collisions=int(contacts.events),
        min_clearance=float(min_clear),
    )
