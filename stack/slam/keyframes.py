"""Keyframes and the occupancy grid rebuilt from them.

A keyframe is a robot pose the pose graph optimises. It owns the range readings taken on
the way to it (each placed by odometry relative to the keyframe), and from them:
- the beams a scan match uses (`Beams`, in the keyframe's body frame), and
- a patch: the log-odds evidence those readings add to an occupancy grid, in the keyframe's
  frame, made by the same inverse sensor models as the mapper (`OccupancyMapper`).

The map is the sum of the patches, each placed at its keyframe's optimised pose. When a
loop closure moves the keyframes, the map is summed again: walls seen before and after the
loop come together instead of doubling. Each patch cell is splatted as 2 × 2 sub-points of a
quarter weight, so a patch rotated onto the map grid leaves no holes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.gridmap import UNKNOWN, GridMap
from omnizen.stack.core.robot import RangeSensorSpec
from omnizen.stack.estimation.likelihood import Beams
from omnizen.stack.mapping.mapping import MapperConfig, OccupancyMapper

_SUB = np.array([[-0.25, -0.25], [-0.25, 0.25], [0.25, -0.25], [0.25, 0.25]])


@dataclass(frozen=True)
class RingReading:
    """Some beams of a sonar or IR ring at one instant, the robot at `offset` (keyframe frame)."""

    spec: RangeSensorSpec
    offset: FloatArray
    ranges: FloatArray
    valid: npt.NDArray[np.bool_]
    use: npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ScanReading:
    """A lidar scan, the robot at `offset` (keyframe frame)."""

    offset: FloatArray
    angles: FloatArray
    ranges: FloatArray
    range_min: float
    range_max: float


Reading = RingReading | ScanReading


@dataclass(frozen=True)
class Patch:
    """Log-odds evidence of one keyframe: cell centres (keyframe frame) and their values."""

    x: FloatArray
    y: FloatArray
    evidence: FloatArray


@dataclass
class Keyframe:
    """One node of the pose graph."""

    key: int
    stamp: float
    odom: FloatArray  # the (continuous) odometry pose at `stamp`
    travel: float  # m of odometry path from the start to here
    beams: dict[str, Beams] = field(default_factory=dict)  # by sensor kind, in this frame
    patch: Patch | None = None


def reach(readings: list[Reading]) -> float:
    """Radius (m) round the keyframe that its readings can touch."""
    r = 0.5
    for rd in readings:
        far = rd.spec.max_range + rd.spec.mount_radius if isinstance(rd, RingReading) else rd.range_max
        r = max(r, float(np.hypot(*rd.offset[:2])) + far + 0.1)
    return r


def build_patch(readings: list[Reading], config: MapperConfig, footprint: float,
                prior: KeyframeMap | None = None, pose: npt.ArrayLike | None = None) -> Patch:
    """The evidence `readings` add, in the keyframe frame.

    With a `prior` map and the keyframe's `pose` on it, the patch starts from what the map
    already believes there, so the mapper's occlusion rule (a sonar cone does not clear the
    far side of a known wall) sees the walls other keyframes found; the patch keeps only
    the change its own readings made.
    """
    r = math.ceil(reach(readings) / config.resolution) * config.resolution
    local = OccupancyMapper(replace(config, width=2 * r, height=2 * r, origin=(-r, -r, 0.0)))
    geometry = local.to_gridmap()
    cx, cy = geometry.cell_centres()
    start = np.zeros(local.logodds.shape)
    if prior is not None and pose is not None:
        wx, wy = _transform(np.asarray(pose, dtype=np.float64), cx, cy)
        start = prior.logodds_at(wx, wy).reshape(start.shape)
        local.logodds[...] = start
    last_clear: FloatArray | None = None
    rays: dict[int, list[RingReading]] = {}  # ray rings (IR) go in at once, per ring
    for rd in readings:
        if last_clear is None or np.hypot(*(rd.offset[:2] - last_clear[:2])) > 0.05:
            local.clear_footprint(rd.offset, footprint)
            last_clear = rd.offset
        if isinstance(rd, ScanReading):
            local.update_scan(rd.offset, rd.angles, rd.ranges, rd.range_min, rd.range_max)
        elif rd.spec.cone > 0:
            local.update_ranges(rd.offset, rd.spec, rd.ranges, rd.valid, use=rd.use)
        else:
            rays.setdefault(id(rd.spec), []).append(rd)
    for ring in rays.values():
        local.update_ray_readings(np.array([rd.offset for rd in ring]), ring[0].spec,
                                  np.array([rd.ranges for rd in ring]), np.array([rd.valid for rd in ring]),
                                  np.array([rd.use for rd in ring]))
    change = local.logodds - start
    keep = local.seen & (change != 0.0)
    return Patch(cx[keep], cy[keep], change[keep])


def _transform(pose: FloatArray, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return pose[0] + c * x - s * y, pose[1] + s * x + c * y


class KeyframeMap:
    """A log-odds grid made of keyframe patches placed at their poses."""

    def __init__(self, config: MapperConfig, origin: tuple[float, float] | None = None,
                 size: tuple[float, float] | None = None) -> None:
        """The grid of `config` (or a window of it: lower-left `origin`, `size` w × h)."""
        self.config = config
        ox, oy = origin if origin is not None else config.origin[:2]
        w, h = size if size is not None else (config.width, config.height)
        self.geometry = GridMap.filled(w, h, config.resolution, (ox, oy, 0.0), value=UNKNOWN)
        self.logodds: FloatArray = np.zeros(self.geometry.data.shape)
        self.seen = np.zeros(self.geometry.data.shape, dtype=bool)

    def clear(self) -> None:
        self.logodds[...] = 0.0
        self.seen[...] = False

    def add(self, patch: Patch, pose: npt.ArrayLike, sign: float = 1.0) -> None:
        """Place one patch at its keyframe pose (map frame); `sign` -1 takes it out again
        (given the pose it was put in with)."""
        if patch.x.size == 0:
            return
        p = np.asarray(pose, dtype=np.float64)
        res = self.config.resolution
        sx = (patch.x[:, None] + res * _SUB[None, :, 0]).ravel()
        sy = (patch.y[:, None] + res * _SUB[None, :, 1]).ravel()
        wx, wy = _transform(p, sx, sy)
        g = self.geometry
        r, c = g.world_to_cell(wx, wy)
        inside = g.in_bounds(r, c)
        flat = (r * g.cols + c)[inside]
        values = np.repeat(0.25 * sign * patch.evidence, 4)[inside]
        self.logodds.reshape(-1)[...] += np.bincount(flat, weights=values, minlength=self.logodds.size)
        self.seen.reshape(-1)[np.unique(flat)] = True

    def rebuild(self, patches: list[Patch | None], poses: FloatArray) -> None:
        """Sum every patch again at its (new) pose."""
        self.clear()
        for patch, pose in zip(patches, poses, strict=True):
            if patch is not None:
                self.add(patch, pose)

    def logodds_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """Clamped log-odds at world points (0, unknown, off the grid)."""
        g = self.geometry
        r, c = g.world_to_cell(x, y)
        inside = g.in_bounds(r, c)
        out = np.zeros(np.shape(r))
        out[inside] = np.clip(self.logodds[r[inside], c[inside]], self.config.l_min, self.config.l_max)
        return out

    def to_gridmap(self) -> GridMap:
        """ROS occupancy: -1 where never observed, else round(100 · p)."""
        return self._occupancy(slice(None), slice(None), self.geometry.origin)

    def crop(self, centre: npt.ArrayLike, radius: float) -> GridMap:
        """The square of the map within `radius` of `centre` (clipped to the grid)."""
        g = self.geometry
        x, y = float(np.asarray(centre)[0]), float(np.asarray(centre)[1])
        r, c = g.world_to_cell(np.array([x - radius, x + radius]), np.array([y - radius, y + radius]))
        r0, r1 = int(np.clip(r[0], 0, g.rows - 1)), int(np.clip(r[1], 0, g.rows - 1)) + 1
        c0, c1 = int(np.clip(c[0], 0, g.cols - 1)), int(np.clip(c[1], 0, g.cols - 1)) + 1
        ox, oy = g.cell_to_world(r0, c0)
        res = g.resolution
        return self._occupancy(slice(r0, r1), slice(c0, c1), (float(ox) - 0.5 * res, float(oy) - 0.5 * res, 0.0))

    def _occupancy(self, rows: slice, cols: slice, origin: tuple[float, float, float]) -> GridMap:
        lo = np.clip(self.logodds[rows, cols], self.config.l_min, self.config.l_max)
        data = np.where(self.seen[rows, cols], np.rint(100.0 / (1.0 + np.exp(-lo))), UNKNOWN).astype(np.int8)
        return GridMap(data, self.geometry.resolution, origin)
