"""Synthetic range data for the behaviour unit tests: no MuJoCo, no odometry error.

A world (the simulator's world description, rasterised) becomes a truth grid; the sonar and
IR rings are ray-marched through it with noise and dropouts (tests.stack.mcl_world); the
robot is an ideal holonomic body that moves exactly as the limited twist says.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from omnizen.sim.shapes import Box
from omnizen.sim.world import Cylinder, Wall, World
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.kinematics import integrate_twist
from omnizen.stack.core.robot import load_robot
from tests.stack.mcl_world import ring_reading

ROBOT = load_robot()
RES = 0.02


@dataclass
class Arena:
    """A truth grid and the distance from every cell to the nearest obstacle."""

    grid: GridMap
    distance: np.ndarray  # m, per cell

    @classmethod
    def of(cls, world: World) -> Arena:
        occ = world.occupancy(resolution=RES, pad=0.5)
        grid = GridMap.from_occupancy(occ.grid, occ.resolution, (occ.origin[0], occ.origin[1], 0.0))
        return cls(grid, distance_transform_edt(~occ.grid) * occ.resolution)

    def clearance(self, xy: np.ndarray) -> float:
        """Gap between the chassis at `xy` and the nearest obstacle (m, cell accuracy)."""
        row, col = self.grid.world_to_cell(xy[0], xy[1])
        return float(self.distance[int(row), int(col)]) - ROBOT.chassis_radius


def world(walls=(), boxes=(), cylinders=(), size=(8.0, 8.0), start=(1.0, 1.0, 0.0), outer=True) -> World:
    return World(
        name="synthetic",
        size=size,
        start=start,
        walls=tuple(Wall(*w) for w in walls),
        boxes=tuple(Box(*b) for b in boxes),
        cylinders=tuple(Cylinder(*c) for c in cylinders),
        outer_walls=outer,
    )


@dataclass
class Run:
    poses: np.ndarray  # (N, 3)
    commands: np.ndarray  # (N, 3)
    clearance: np.ndarray  # (N,)
    times: np.ndarray


def drive(
    behaviour,
    arena: Arena,
    pose,
    duration: float,
    dt: float = 0.05,
    seed: int = 0,
    dropout: float | None = None,
    until: Callable[[float, np.ndarray], bool] | None = None,
    before_step: Callable[[float, np.ndarray], None] | None = None,
) -> Run:
    """Close the loop for `duration` s: both rings read every step, then one control step.

    `dropout` overrides both rings' dropout probability (the robot description's otherwise).
    """
    from dataclasses import replace

    rng = np.random.default_rng(seed)
    rings = {"sonar": ROBOT.sonar, "ir": ROBOT.ir}
    if dropout is not None:
        rings = {k: replace(v, dropout_prob=dropout) for k, v in rings.items()}
    pose = np.asarray(pose, dtype=float)
    poses, cmds, clear, times = [], [], [], []
    t = 0.0
    while t < duration:
        for name, spec in rings.items():
            r, v = ring_reading(arena.grid, pose, spec, rng)
            behaviour.observe(name, r, v, pose, t)
        if before_step is not None:
            before_step(t, pose)
        cmd = behaviour.step(pose, t)
        poses.append(pose.copy())
        cmds.append(np.array(cmd))
        clear.append(arena.clearance(pose))
        times.append(t)
        if until is not None and until(t, pose):
            break
        pose = integrate_twist(pose, np.array(cmd), dt)
        t += dt
    return Run(np.array(poses), np.array(cmds), np.array(clear), np.array(times))
