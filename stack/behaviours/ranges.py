"""Range readings → a short-term memory of obstacle points around the robot.

Nine rays (3 sonars, 6 IR) see very little at once, so the behaviours keep what they saw:
every valid echo becomes a point in `odom`, placed with the pose estimate at the time of
the reading. That memory is what "hold last" means here: a corner that has left every ray
while the robot goes round it is still known. Points are forgotten when they are older than
`max_age`, farther than `max_radius` from the robot, or contradicted by a later ray that
passed through them (a valid echo farther away along the same ray: the thing moved, or the
point was noise), or by "no echo" from an IR ray (nothing within its 0.8 m, 1% dropouts).
A sonar's "no echo" clears nothing: HC-SR04s miss smooth walls at grazing incidence, and
their 2% dropouts would open holes in walls up to 4 m long. For the same reason a sonar
echo clears only sonar points: a wall met more than 22.5° off its normal inside the cone
sends nothing back, so an echo from farther away does not show the cone free of the walls
the IR rangers saw.

Each point remembers its ring. IR points are precise (one narrow beam); sonar points are not
(see below), so the behaviours fit walls to IR points only and use sonar points to slow
down early.

Ranges are measured from the sensor's mount point on the chassis edge, along its boresight.
A sonar reports the nearest echo anywhere in its cone; its point is put on the boresight.
Against an oblique wall the nearest echo comes from the cone's edge, so that point lands in
free space, short of the wall (by ≈ 13 cm at 1 m for the 15° cone): fine for a speed limit,
wrong for a wall estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.robot import RangeSensorSpec, RobotSpec
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param

BoolArray = npt.NDArray[np.bool_]

RINGS = ("sonar", "ir")


@dataclass(frozen=True)
class RangeRing:
    """The geometry of one ring of range sensors, in base_link, from its RangeSensorSpec."""

    name: str
    mount: FloatArray  # (n, 2) mount points
    direction: FloatArray  # (n, 2) unit boresights
    half_cone: float  # rad
    min_range: float
    max_range: float
    mount_radius: float  # m, of the mount points from the centre

    @classmethod
    def from_spec(cls, name: str, spec: RangeSensorSpec) -> RangeRing:
        yaw = np.asarray(spec.yaw, dtype=np.float64)
        direction = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        return cls(
            name=name,
            mount=spec.mount_radius * direction,
            direction=direction,
            half_cone=0.5 * spec.cone,
            min_range=spec.min_range,
            max_range=spec.max_range,
            mount_radius=abs(float(spec.mount_radius)),
        )

    @property
    def count(self) -> int:
        return int(self.mount.shape[0])

    def usable(self, ranges: npt.ArrayLike, valid: npt.ArrayLike) -> BoolArray:
        """Readings that are echoes inside the sensor's working range."""
        r = np.asarray(ranges, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(r)
        return ok & (r >= self.min_range) & (r < self.max_range)

    def endpoints(self, ranges: npt.ArrayLike) -> FloatArray:
        """Echo points in base_link for every sensor, shape (n, 2)."""
        r = np.asarray(ranges, dtype=np.float64)
        return self.mount + r[:, None] * self.direction


def to_body(points: FloatArray, pose: npt.ArrayLike) -> FloatArray:
    """Points (N, 2) in odom → base_link of the robot at `pose` (x, y, yaw)."""
    x, y, yaw = np.asarray(pose, dtype=np.float64)[:3].tolist()
    c, s = math.cos(yaw), math.sin(yaw)
    d = points - np.array([x, y])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)


def to_odom(points: FloatArray, pose: npt.ArrayLike) -> FloatArray:
    """Points (N, 2) in base_link of the robot at `pose` → odom."""
    x, y, yaw = np.asarray(pose, dtype=np.float64)[:3].tolist()
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack(
        [x + c * points[:, 0] - s * points[:, 1], y + s * points[:, 0] + c * points[:, 1]], axis=-1
    )


@dataclass(frozen=True)
class MemoryParams:
    """How long and how far obstacle points are kept, and how rays clear them."""

    max_age: float = param(10.0, "s an echo is remembered")
    max_radius: float = 2.0  # m from the robot (IR points)
    sonar_radius: float = 4.5  # m from the robot (sonar points: the seek looks this far)
    capacity: int = 4000  # points; the oldest go first
    cell: float = 0.02  # m: of several points in one such square only the newest is kept
    carve_margin: float = 0.06  # m: a point this much short of a later echo is cleared
    carve_rel: float = 0.05  # plus this fraction of the range (sensor noise grows with range)
    carve_width: float = 0.03  # m: half-width of an IR ray's cleared strip
    no_echo_clears: tuple[str, ...] = ("ir",)  # rings whose "no echo" means free to max_range
    sonar_echo_clears: tuple[str, ...] = ("sonar",)  # rings whose points a sonar echo may clear
    no_echo_age: float = 0.5  # s: "no echo" clears only points older than this
    sensor_timeout: float = param(0.5, "s without a reading before a ring counts as stale (no IR: stop)")

    def __post_init__(self) -> None:
        for name in ("max_age", "max_radius", "sonar_radius", "sensor_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"memory: {name} = {value!r}: expected a positive number")
        if self.capacity < 1:
            raise ConfigError(f"memory: capacity = {self.capacity!r}: expected >= 1")


class ObstacleMemory:
    """Obstacle points in `odom` from the robot's sonar and IR rings."""

    def __init__(self, robot: RobotSpec, params: MemoryParams | None = None) -> None:
        self.params = params or MemoryParams()
        self.rings = {name: RangeRing.from_spec(name, getattr(robot, name)) for name in RINGS}
        self.chassis_radius = robot.chassis_radius
        self.last_seen: dict[str, float] = {}
        self.clear()

    def clear(self) -> None:
        """Forget every point (the sensor freshness stamps are kept)."""
        self.points: FloatArray = np.zeros((0, 2))
        self.stamps: FloatArray = np.zeros(0)
        self.source: npt.NDArray[np.int8] = np.zeros(0, dtype=np.int8)  # index into RINGS

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def observe(
        self,
        ring: str,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        pose: npt.ArrayLike,
        t: float,
        fresh: npt.ArrayLike | None = None,
    ) -> int:
        """Add one reading of ring `ring` ('sonar' or 'ir') taken at `pose` (odom) and time t.

        `fresh` marks the beams measured for this reading (sonars ping one at a time and
        repeat the others' last values); None means all. Returns the number of points added.
        Rays with a valid echo first clear older points lying well short of their echo.
        """
        rg = self.rings[ring]
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        v = np.asarray(valid, dtype=bool).reshape(-1)
        if r.shape[0] != rg.count or v.shape[0] != rg.count:
            raise ValueError(f"{ring}: expected {rg.count} readings, got {r.shape[0]}")
        self.last_seen[ring] = t
        ok = rg.usable(r, v)
        rays = ok.copy()
        if ring in self.params.no_echo_clears:
            # No echo: free out to max_range, but only of points older than no_echo_age, so
            # that a dropout cannot erase the wall a beam is looking at right now.
            rays |= ~v
            r = np.where(v, r, rg.max_range)
        if fresh is not None:
            new_beams = np.asarray(fresh, dtype=bool).reshape(-1)
            ok &= new_beams
            rays &= new_beams
        if rays.any():
            self._carve(rg, r, rays, ok, pose, t)
        if not ok.any():
            return 0
        new = to_odom(rg.endpoints(r)[ok], pose)
        self.points = np.concatenate([self.points, new])
        self.stamps = np.concatenate([self.stamps, np.full(new.shape[0], float(t))])
        self.source = np.concatenate([self.source, np.full(new.shape[0], RINGS.index(ring), np.int8)])
        extra = len(self) - self.params.capacity
        if extra > 0:
            self._keep(np.arange(len(self)) >= extra)
        return int(new.shape[0])

    def _keep(self, mask: BoolArray) -> None:
        self.points, self.stamps, self.source = self.points[mask], self.stamps[mask], self.source[mask]

    def _carve(
        self, rg: RangeRing, r: FloatArray, rays: BoolArray, echo: BoolArray, pose: npt.ArrayLike, t: float
    ) -> None:
        """Clear points that the rays `rays` (echo: with an echo at r, else none) passed through."""
        if not len(self):
            return
        p = self.params
        short = r[rays] * (1.0 - p.carve_rel) - p.carve_margin  # how far each ray clears
        reach_along = float(short.max())
        if reach_along <= 0.0:
            return
        # A cleared point lies within `short` along a ray and `width` across it, so within
        # this distance of the robot's centre; the rest are skipped before the (N, k) work.
        tan_half = math.tan(rg.half_cone)
        across_max = max(p.carve_width, reach_along * tan_half)
        reach = rg.mount_radius + math.hypot(reach_along, across_max)
        x, y, yaw = np.asarray(pose, dtype=np.float64)[:3].tolist()
        offset = self.points - (x, y)
        near = np.einsum("ij,ij->i", offset, offset) < reach * reach
        if rg.name == "sonar":
            near &= np.isin(self.source, [RINGS.index(n) for n in p.sonar_echo_clears])
        idx = np.flatnonzero(near)
        if not idx.size:
            return
        # The k rays are carried into odom rather than the points into base_link.
        mount = to_odom(rg.mount[rays], (x, y, yaw))  # (k, 2)
        d = to_odom(rg.direction[rays], (0.0, 0.0, yaw))
        pts = self.points[idx]
        rel_x = pts[:, 0:1] - mount[:, 0]  # (N, k)
        rel_y = pts[:, 1:2] - mount[:, 1]
        along = rel_x * d[:, 0] + rel_y * d[:, 1]
        across = np.abs(rel_x * d[:, 1] - rel_y * d[:, 0])
        width = np.maximum(p.carve_width, along * tan_half)
        old = self.stamps[idx] < t - p.no_echo_age
        eligible = echo[rays] | old[:, None]
        cleared = (eligible & (along > 0) & (along < short) & (across < width)).any(axis=1)
        if cleared.any():
            keep = np.ones(len(self), dtype=bool)
            keep[idx[cleared]] = False
            self._keep(keep)

    def forget(self, pose: npt.ArrayLike, t: float) -> None:
        """Drop points that are too old or too far from the robot at `pose`, and thin the
        rest to the newest point per `cell` square and ring."""
        if not len(self):
            return
        p = self.params
        xy = np.asarray(pose, dtype=np.float64)[:2]
        radius = np.where(self.source == RINGS.index("sonar"), p.sonar_radius, p.max_radius)
        near = np.sum((self.points - xy) ** 2, axis=1) <= radius**2
        keep = near & (self.stamps >= t - p.max_age)
        cells = np.floor(self.points / p.cell).astype(np.int64)
        key = (cells[:, 0] * 1_000_003 + cells[:, 1]) * len(RINGS) + self.source
        # np.unique keeps the first occurrence: search the reversed arrays for the newest.
        _, first = np.unique(key[::-1], return_index=True)
        newest = np.zeros(len(self), dtype=bool)
        newest[len(self) - 1 - first] = True
        keep &= newest
        if not keep.all():
            self._keep(keep)

    def body_points(self, pose: npt.ArrayLike, ring: str | None = None) -> FloatArray:
        """Remembered points (all, or those of one ring) in base_link of the robot at `pose`."""
        pts = self.points if ring is None else self.points[self.source == RINGS.index(ring)]
        return to_body(pts, pose)

    def stale(self, t: float) -> list[str]:
        """Rings with no reading for longer than sensor_timeout (never seen counts as stale)."""
        limit = self.params.sensor_timeout
        return [n for n in self.rings if t - self.last_seen.get(n, -math.inf) > limit]


def first_contact(points: FloatArray, heading: float, half_width: float) -> tuple[float, int]:
    """How far a disc of radius `half_width` at the origin can move along `heading` (rad)
    before it touches one of `points` (N, 2), all in the same frame, and which point that is.

    (inf, -1) if nothing is in the way; distance 0 when a point is already inside the disc
    in front of its centre (points behind the centre move away and never block).
    """
    if points.shape[0] == 0:
        return math.inf, -1
    c, s = math.cos(heading), math.sin(heading)
    along = points[:, 0] * c + points[:, 1] * s
    across = -points[:, 0] * s + points[:, 1] * c
    hit = np.flatnonzero((np.abs(across) < half_width) & (along > 0.0))
    if not hit.size:
        return math.inf, -1
    gap = along[hit] - np.sqrt(half_width**2 - across[hit] ** 2)
    k = int(np.argmin(gap))
    return float(max(gap[k], 0.0)), int(hit[k])


def free_distance(points: FloatArray, heading: float, half_width: float) -> float:
    """The distance part of `first_contact`."""
    return first_contact(points, heading, half_width)[0]


def segments(points: FloatArray, link: float) -> npt.NDArray[np.intp]:
    """Label the points (N, 2) by obstacle: two points at most `link` (m) apart are on the same
    one, and so is every chain of such points (single linkage). Labels are 0..k-1.

    With `link` the width of the narrowest passage a robot fits through, two points with
    different labels have a passage at least that wide between them (along the chains the
    memory holds), and a gap between points with one label is too narrow to pass.
    """
    n = int(points.shape[0])
    if n == 0:
        return np.zeros(0, dtype=np.intp)
    if not (math.isfinite(link) and link > 0):
        raise ValueError(f"segments: link = {link!r}: expected a positive distance")
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    # Each point takes the smallest label among its neighbours', then the label's own label
    # (pointer jumping); stable once both ends of every pair agree. (scipy's
    # connected_components costs 5x this here: it symmetrises the graph first.)
    labels = np.arange(n)
    while True:
        low = np.minimum(labels[i], labels[j])
        new = labels.copy()
        np.minimum.at(new, i, low)
        np.minimum.at(new, j, low)
        new = new[new]
        if np.array_equal(new, labels):
            break
        labels = new
    return np.unique(labels, return_inverse=True)[1].astype(np.intp)
