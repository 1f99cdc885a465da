"""The in-process simulator: a MuJoCo model of the robot in a world, with its sensors.

    sim = Simulator(world="maze", seed=0)
    sim.set_wheel_speeds(phi_dot)      # rad/s, reference-model sign convention
    readings = sim.step(0.01)          # [(sensor name, reading), ...] produced meanwhile
    sim.truth(), sim.sensors()["sonar"]

Time advances in whole physics steps (0.002 s); a step(dt) that is not a multiple carries
the remainder to the next call. Sensors sample on their own schedules in sim time, so the
same seed and the same command sequence give the same readings, bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from omnizen.sim.model import build_model
from omnizen.sim.sensors import ContactReading, Reading, SensorSuite
from omnizen.sim.world import World, load_world
from omnizen.stack.core.robot import RobotSpec, load_robot
from omnizen.stack.runtime.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


class Simulator:
    """One robot in one world. Not thread-safe; one instance per process is typical."""

    def __init__(
        self,
        world: str | Path | World = "maze",
        robot: str | Path | RobotSpec | None = None,
        seed: int = 0,
        lidar: bool = False,
        wheel_model: str = "capsule",
        truth_period: float = 0.02,
        contacts_period: float = 0.02,
    ) -> None:
        """`world`: shipped name, file path or World; `robot`: None (shipped), path or spec;
        `lidar`: also cast the optional lidar's scan (the costly sensor; the others always run,
        and the simulator node publishes those of the run's sensor set)."""
        self.robot = robot if isinstance(robot, RobotSpec) else load_robot(robot)
        self.world = world if isinstance(world, World) else load_world(world)
        self.index = build_model(self.robot, self.world, wheel_model)
        self.model = self.index.model
        self.data = mujoco.MjData(self.model)
        self.timestep = float(self.model.opt.timestep)
        self.lidar = lidar
        self.suite = SensorSuite(self.robot, self.world, self.index, self.lidar, truth_period, contacts_period)
        self.seed = seed
        self.reset()

    # ------------------------------------------------------------------ control

    def reset(self, seed: int | None = None) -> None:
        """Back to the world's start pose at t = 0, wheels stopped, noise streams reseeded."""
        if seed is not None:
            self.seed = seed
        mujoco.mj_resetData(self.model, self.data)
        self.steps = 0
        self._carry = 0.0
        self._place_movers(0.0)
        mujoco.mj_forward(self.model, self.data)
        self.suite.reset(self.data, self.seed)

    def set_wheel_speeds(self, phi_dot: npt.ArrayLike) -> None:
        """Wheel speed setpoints (rad/s), clipped to ±max_wheel_speed; held until changed."""
        phi = np.asarray(phi_dot, dtype=np.float64).reshape(-1)
        if phi.shape != (3,) or not np.all(np.isfinite(phi)):
            raise ValueError(f"expected 3 finite wheel speeds, got {phi_dot!r}")
        lim = self.robot.max_wheel_speed
        self.data.ctrl[self.index.wheel_actuators] = np.clip(phi, -lim, lim)

    def wheel_setpoints(self) -> FloatArray:
        return self.data.ctrl[self.index.wheel_actuators].copy()

    def step(self, dt: float) -> list[tuple[str, Reading]]:
        """Advance by dt (s) of sim time; returns the readings produced, in time order."""
        if not dt >= 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite number >= 0, got {dt}")
        total = dt / self.timestep + self._carry
        n = math.floor(total + 1e-9)
        self._carry = max(total - n, 0.0)
        out: list[tuple[str, Reading]] = []
        while n > 0:
            k = min(n, self.suite.steps_to_next(self.steps))
            self._place_movers((self.steps + k) * self.timestep)
            mujoco.mj_step(self.model, self.data, nstep=k)
            self.steps += k
            n -= k
            out += self.suite.sample(self.data, self.time, self.steps)
        return out

    def _place_movers(self, t: float) -> None:
        if not self.world.movers:
            return
        for mover, mocap in zip(self.world.movers, self.index.mover_mocap, strict=True):
            x, y = mover.position(t)
            self.data.mocap_pos[mocap, :2] = (x, y)

    # ------------------------------------------------------------------ state

    @property
    def time(self) -> float:
        """Sim time (s): whole physics steps since reset."""
        return self.steps * self.timestep

    def truth(self) -> tuple[float, float, float]:
        """Ground-truth (x, y, yaw) of base_link in the world."""
        return self.suite.state.pose()

    def truth_twist(self) -> tuple[float, float, float]:
        """Ground-truth body twist (vx, vy, wz)."""
        vx, vy, wz = self.suite.state.twist()
        return (float(vx), float(vy), float(wz))

    def wheel_angles(self) -> FloatArray:
        """True (unquantised) wheel angles, rad."""
        return self.data.qpos[self.index.wheel_qpos].copy()

    def wheel_speeds(self) -> FloatArray:
        """True wheel speeds, rad/s."""
        return self.data.qvel[self.index.wheel_qvel].copy()

    def sensors(self) -> dict[str, Reading]:
        """The latest reading of every sensor (each carries its own stamp)."""
        return dict(self.suite.latest)

    def contacts(self) -> ContactReading:
        """Robot-world contacts right now (not the last scheduled reading)."""
        st = self.suite.state
        return self.suite.contacts.snapshot(st, st.pose(), self.time)

    def sensor_period(self, name: str) -> float:
        """Sampling period (s) of a sensor (the sonars': one ping slot, 26 ms; they report once
        per cycle of `count` slots)."""
        try:
            return self.suite.by_name[name].period * self.timestep
        except KeyError:
            raise ConfigError(f"no sensor named {name!r}; have {', '.join(self.suite.by_name)}") from None
