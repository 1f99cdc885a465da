"""A synthetic world for the MCL tests: a room with walls, a ray-cast range simulator and a
scripted holonomic drive with noisy odometry. Independent of the code under test: the ranges
come from marching rays through the boolean grid, not from the likelihood field."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnizen.stack.core.geometry import compose, relative, wrap_angle
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import RangeSensorSpec, load_robot

SPEC = load_robot()
RES = 0.05
SIZE = (8.0, 6.0)


def room() -> GridMap:
    """8 m × 6 m, walls 0.1 m thick, deliberately asymmetric inside."""
    rows, cols = int(SIZE[1] / RES), int(SIZE[0] / RES)
    y, x = (np.mgrid[0:rows, 0:cols] + 0.5) * RES
    occ = (x < 0.1) | (x > SIZE[0] - 0.1) | (y < 0.1) | (y > SIZE[1] - 0.1)
    occ |= (np.abs(x - 2.5) < 0.05) & (y < 3.5)
    occ |= (np.abs(x - 5.0) < 0.05) & (y > 2.5)
    occ |= (np.abs(x - 6.8) < 0.3) & (np.abs(y - 1.2) < 0.3)
    occ |= (np.abs(y - 4.5) < 0.05) & (x > 3.0) & (x < 4.0)
    return GridMap.from_occupancy(occ, RES)


WAYPOINTS = np.array(
    [
        [1.2, 1.0],
        [1.2, 5.0],
        [3.5, 5.3],
        [4.2, 3.5],
        [3.8, 1.2],
        [6.0, 0.6],
        [7.3, 2.4],
        [6.4, 5.2],
        [5.8, 3.2],
        [4.0, 1.5],
        [1.5, 4.0],
    ]
)


def cast(
    grid: GridMap, ox: np.ndarray, oy: np.ndarray, ang: np.ndarray, max_range: float
) -> np.ndarray:
    """Range to the first occupied cell along each ray (inf if none within max_range)."""
    step = grid.resolution / 5
    s = np.arange(0.0, max_range + step, step)
    px = ox[..., None] + s * np.cos(ang)[..., None]
    py = oy[..., None] + s * np.sin(ang)[..., None]
    occ = grid.value_at(px, py, outside=100) >= 65
    first = np.where(occ.any(axis=-1), occ.argmax(axis=-1), -1)
    return np.where(first >= 0, s[np.maximum(first, 0)], np.inf)


def ring_reading(
    grid: GridMap, pose: np.ndarray, sensor: RangeSensorSpec, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(ranges, valid) of a sonar/IR ring at `pose`: nearest hit over a fan across the cone,
    noise std + rel·range, dropouts."""
    yaw = np.asarray(sensor.yaw)
    ox = pose[0] + sensor.mount_radius * np.cos(pose[2] + yaw)
    oy = pose[1] + sensor.mount_radius * np.sin(pose[2] + yaw)
    fan = (
        np.linspace(-sensor.cone / 2, sensor.cone / 2, max(sensor.fan_rays, 1))
        if sensor.cone
        else np.zeros(1)
    )
    ang = pose[2] + yaw[:, None] + fan[None, :]
    r = cast(
        grid,
        np.repeat(ox[:, None], len(fan), 1),
        np.repeat(oy[:, None], len(fan), 1),
        ang,
        sensor.max_range,
    )
    r = r.min(axis=1)
    r = r + rng.normal(0, 1, len(r)) * (
        sensor.noise_std + sensor.noise_rel * np.where(np.isfinite(r), r, 0)
    )
    valid = np.isfinite(r) & (r < sensor.max_range) & (rng.random(len(r)) >= sensor.dropout_prob)
    valid &= r >= sensor.min_range
    return np.where(valid, r, sensor.max_range), valid


def lidar_reading(
    grid: GridMap, pose: np.ndarray, beams: int, rng: np.random.Generator
) -> np.ndarray:
    lid = SPEC.lidar
    ang = pose[2] + np.arange(beams) * (2 * math.pi / beams)
    r = cast(grid, np.full(beams, pose[0]), np.full(beams, pose[1]), ang, lid.max_range)
    r = r + rng.normal(0, lid.noise_std, beams)
    return np.where(r < lid.max_range, np.maximum(r, lid.min_range), np.inf)


@dataclass
class Drive:
    t: np.ndarray
    truth: np.ndarray  # (T, 3) map poses
    odom: np.ndarray  # (T, 3) odometry poses (odom frame, starts at the origin)


def drive(
    duration: float,
    dt: float = 0.05,
    speed: float = 0.3,
    spin: float = 0.3,
    seed: int = 0,
    start_leg: int = 0,
    kidnap: tuple[float, np.ndarray] | None = None,
    odom_scale: tuple[float, float, float] = (1.015, 1.015, 0.99),
    odom_noise: float = 0.002,
) -> Drive:
    """Go around WAYPOINTS at `speed` while spinning at `spin` rad/s (holonomic). Odometry
    integrates the true body increments with a 1.5 % scale error and white noise. With
    `kidnap` = (time, pose), the robot is carried to `pose` at that time; odometry keeps on
    as if nothing happened. `odom_scale` and `odom_noise` (per step, m and rad) set the
    odometry's error."""
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt))
    truth = np.zeros((n + 1, 3))
    odom = np.zeros((n + 1, 3))
    wp = np.roll(WAYPOINTS, -start_leg, axis=0)
    truth[0] = (*wp[0], 0.3)
    target = 1
    for k in range(1, n + 1):
        p = truth[k - 1]
        to = wp[target % len(wp)] - p[:2]
        if np.linalg.norm(to) < speed * dt:
            target += 1
            to = wp[target % len(wp)] - p[:2]
        v = speed * to / np.linalg.norm(to)
        new = np.array([p[0] + v[0] * dt, p[1] + v[1] * dt, wrap_angle(p[2] + spin * dt)])
        if kidnap is not None and abs(k * dt - kidnap[0]) < dt / 2:
            new = np.asarray(kidnap[1], dtype=float)
            target = int(np.argmin(np.linalg.norm(wp - new[:2], axis=1))) + 1
            inc = np.zeros(3)  # odometry sees no motion
        else:
            inc = relative(p, new)
        truth[k] = new
        noisy = inc * np.array(odom_scale) + rng.normal(0, odom_noise, 3)
        odom[k] = compose(odom[k - 1], noisy)
    return Drive(np.arange(n + 1) * dt, truth, odom)
