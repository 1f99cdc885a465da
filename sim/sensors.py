"""Simulated sensors: each samples the MuJoCo state on its own schedule and adds seeded noise.

Every sensor has a period and a phase in whole physics steps; `SensorSuite` tells the
simulator when the next one is due and samples those that are. Readings are small frozen
dataclasses of plain floats and numpy arrays shaped like the `omnizen.stack.msgs` types
(without depending on them). Each sensor draws from its own numpy Generator seeded from
(seed, sensor name), so enabling the lidar does not change the other sensors' noise.

Ranges are cast with MuJoCo rays against geom group 0 only (obstacles and movers), so the
floor and the robot's own geoms are never seen.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from omnizen.sim.model import GROUP_OBSTACLE, ModelIndex
from omnizen.sim.world import World
from omnizen.stack.geometry import wrap_angle
from omnizen.stack.robot import LidarSpec, RangeSensorSpec, RobotSpec

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_OBSTACLES_ONLY = np.zeros(6, dtype=np.uint8)
_OBSTACLES_ONLY[GROUP_OBSTACLE] = 1


# --------------------------------------------------------------------------- readings


@dataclass(frozen=True)
class RangeReading:
    """A ring of range sensors. Invalid ("no echo") beams read max_range with valid False."""

    stamp: float
    ranges: FloatArray
    valid: BoolArray
    yaw: FloatArray  # boresight per beam in base_link, rad
    beam_stamps: FloatArray  # when each beam last pinged (sonars ping one at a time)
    min_range: float
    max_range: float
    cone: float


@dataclass(frozen=True)
class EncoderReading:
    """Wheel angles quantised to encoder counts, and speeds from count differences."""

    stamp: float
    angles: FloatArray
    speeds: FloatArray
    counts: npt.NDArray[np.int64]


@dataclass(frozen=True)
class CompassReading:
    stamp: float
    yaw: float
    variance: float


@dataclass(frozen=True)
class GpsReading:
    stamp: float
    x: float
    y: float
    covariance: FloatArray


@dataclass(frozen=True)
class ScanReading:
    """A 2D scan, REP-117: +inf no return within range_max, -inf closer than range_min."""

    stamp: float
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: FloatArray


@dataclass(frozen=True)
class TruthReading:
    """Ground truth: pose (x, y, yaw) in the world, twist (vx, vy, wz) in the body frame."""

    stamp: float
    pose: FloatArray
    twist: FloatArray


@dataclass(frozen=True)
class ContactReading:
    """Robot-world collisions (wheel-floor excluded).

    `active` contacts now, `events` = contact episodes begun since reset, `points` (k, 2)
    in the world, `clearance` = distance from the chassis edge to the nearest obstacle.
    """

    stamp: float
    active: int
    events: int
    points: FloatArray
    clearance: float


Reading = RangeReading | EncoderReading | CompassReading | GpsReading | ScanReading | TruthReading | ContactReading


# --------------------------------------------------------------------------- state access


def base_pose(index: ModelIndex, d: mujoco.MjData) -> FloatArray:
    """(x, y, yaw) of base_link in the world."""
    q = d.qpos[index.base_qpos : index.base_qpos + 7]
    w, x, y, z = q[3], q[4], q[5], q[6]
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([q[0], q[1], yaw])


def base_twist(index: ModelIndex, d: mujoco.MjData) -> FloatArray:
    """(vx, vy, wz) in the body frame (free joint: linear velocity is in the world frame)."""
    v = d.qvel[index.base_qvel : index.base_qvel + 6]
    rot = d.xmat[index.base_body].reshape(3, 3)
    lin = rot.T @ v[:3]
    return np.array([lin[0], lin[1], v[5]])


# --------------------------------------------------------------------------- sensors


@dataclass
class Sensor:
    """Base: a named periodic sampler. `period` and `phase` are in physics steps."""

    name: str
    period: int
    phase: int = 0
    rng: np.random.Generator = field(default_factory=np.random.default_rng)

    def due(self, step: int) -> bool:
        return step % self.period == self.phase

    def next_due(self, step: int) -> int:
        """First step > `step` at which this sensor samples."""
        k = (step - self.phase) // self.period + 1
        return k * self.period + self.phase

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([seed, zlib.crc32(self.name.encode())])

    def sample(self, d: mujoco.MjData, t: float, step: int) -> Reading:  # pragma: no cover
        raise NotImplementedError


def _steps(period: float, timestep: float) -> int:
    return max(1, round(period / timestep))


class RangeRing(Sensor):
    """Sonar or IR ring. With `sequenced`, one beam pings per period/count slot (sonars)."""

    def __init__(self, name: str, spec: RangeSensorSpec, index: ModelIndex, sequenced: bool) -> None:
        n = spec.count
        super().__init__(name, _steps(spec.period / n if sequenced else spec.period, index.model.opt.timestep))
        self.spec, self.index, self.sequenced = spec, index, sequenced
        yaw = np.asarray(spec.yaw)
        self.origins = np.stack(
            [spec.mount_radius * np.cos(yaw), spec.mount_radius * np.sin(yaw), np.full(n, spec.height)], axis=-1
        )
        fan = np.linspace(-0.5 * spec.cone, 0.5 * spec.cone, spec.fan_rays) if spec.fan_rays > 1 else np.zeros(1)
        ang = yaw[:, None] + fan[None, :]  # (n, rays)
        self.dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1)  # (n, rays, 3)
        self._geomid = np.zeros(max(len(fan), n), dtype=np.int32)
        self._dist = np.zeros(max(len(fan), n))
        self.reset(0)

    def reset(self, seed: int) -> None:
        super().reset(seed)
        self.ranges = np.full(self.spec.count, self.spec.max_range)
        self.valid = np.zeros(self.spec.count, dtype=bool)
        self.stamps = np.zeros(self.spec.count)
        self.slot = 0

    def true_ranges(self, d: mujoco.MjData, beams: list[int]) -> FloatArray:
        """Noise-free readings of some beams: nearest hit over each fan, inf when none."""
        m, ix, spec = self.index.model, self.index, self.spec
        rot = d.xmat[ix.base_body].reshape(3, 3)
        n, nray = len(beams), self.dirs.shape[1]
        if nray == 1:
            # Mounts are radial (mount = radius · boresight), so a ray from the ring's centre
            # along the boresight, minus the mount radius, is the beam: one call for all.
            origin = d.xpos[ix.base_body] + rot[:, 2] * spec.height
            vec = (self.dirs[beams, 0] @ rot.T).ravel()
            mujoco.mj_multiRay(m, d, origin, vec, _OBSTACLES_ONLY, 1, ix.base_body, self._geomid[:n],
                               self._dist[:n], None, n, spec.max_range + spec.mount_radius + 1.0)
            dist = self._dist[:n]
            return np.where(dist >= 0, dist - spec.mount_radius, math.inf)
        out = np.full(n, math.inf)
        for j, i in enumerate(beams):
            origin = d.xpos[ix.base_body] + rot @ self.origins[i]
            mujoco.mj_multiRay(m, d, origin, (self.dirs[i] @ rot.T).ravel(), _OBSTACLES_ONLY, 1, ix.base_body,
                               self._geomid, self._dist, None, nray, spec.max_range + 1.0)
            hits = self._dist[self._dist >= 0]
            if hits.size:
                out[j] = hits.min()
        return out

    def _measure(self, true: float) -> tuple[float, bool]:
        s = self.spec
        if not true <= s.max_range or self.rng.random() < s.dropout_prob:
            return s.max_range, False
        noisy = true + self.rng.normal(0.0, s.noise_std + s.noise_rel * true)
        if s.resolution > 0:
            noisy = round(noisy / s.resolution) * s.resolution
        return min(max(noisy, s.min_range), s.max_range), True

    def sample(self, d: mujoco.MjData, t: float, step: int) -> RangeReading:
        beams = [self.slot] if self.sequenced else list(range(self.spec.count))
        for i, true in zip(beams, self.true_ranges(d, beams), strict=True):
            self.ranges[i], self.valid[i] = self._measure(float(true))
            self.stamps[i] = t
        self.slot = (self.slot + 1) % self.spec.count
        s = self.spec
        return RangeReading(t, self.ranges.copy(), self.valid.copy(), np.asarray(s.yaw), self.stamps.copy(),
                            s.min_range, s.max_range, s.cone)


class Encoders(Sensor):
    def __init__(self, robot: RobotSpec, index: ModelIndex) -> None:
        super().__init__("encoders", _steps(robot.encoder_period, index.model.opt.timestep))
        self.index = index
        self.tick = 2.0 * math.pi / robot.counts_per_wheel_rev  # rad per count
        self.dt = self.period * index.model.opt.timestep
        self.counts = np.zeros(3, dtype=np.int64)

    def read_counts(self, d: mujoco.MjData) -> npt.NDArray[np.int64]:
        return np.floor(d.qpos[self.index.wheel_qpos] / self.tick).astype(np.int64)

    def prime(self, d: mujoco.MjData) -> None:
        self.counts = self.read_counts(d)

    def sample(self, d: mujoco.MjData, t: float, step: int) -> EncoderReading:
        counts = self.read_counts(d)
        speeds = (counts - self.counts) * self.tick / self.dt
        self.counts = counts
        return EncoderReading(t, counts * self.tick, speeds, counts)


class Compass(Sensor):
    def __init__(self, robot: RobotSpec, index: ModelIndex) -> None:
        super().__init__("compass", _steps(robot.compass_period, index.model.opt.timestep))
        self.index, self.std, self.bias = index, robot.compass_noise_std, robot.compass_bias

    def sample(self, d: mujoco.MjData, t: float, step: int) -> CompassReading:
        yaw = base_pose(self.index, d)[2] + self.bias + self.rng.normal(0.0, self.std)
        return CompassReading(t, wrap_angle(float(yaw)), self.std**2)


class Gps(Sensor):
    def __init__(self, robot: RobotSpec, index: ModelIndex) -> None:
        super().__init__("gps", _steps(robot.gps_period, index.model.opt.timestep))
        self.index, self.std = index, robot.gps_noise_std

    def sample(self, d: mujoco.MjData, t: float, step: int) -> GpsReading:
        x, y = base_pose(self.index, d)[:2] + self.rng.normal(0.0, self.std, 2)
        return GpsReading(t, float(x), float(y), np.eye(2) * self.std**2)


class Lidar(Sensor):
    """360° planar scan from the robot centre at the lidar height (one mj_multiRay call)."""

    def __init__(self, spec: LidarSpec, index: ModelIndex) -> None:
        super().__init__("scan", _steps(spec.period, index.model.opt.timestep))
        self.spec, self.index = spec, index
        self.angle_min = -math.pi
        self.increment = 2.0 * math.pi / spec.beams
        ang = self.angle_min + self.increment * np.arange(spec.beams)
        self.dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1)
        self._geomid = np.zeros(spec.beams, dtype=np.int32)
        self._dist = np.zeros(spec.beams)

    def sample(self, d: mujoco.MjData, t: float, step: int) -> ScanReading:
        ix, s = self.index, self.spec
        rot = d.xmat[ix.base_body].reshape(3, 3)
        origin = d.xpos[ix.base_body] + rot @ np.array([0.0, 0.0, s.height])
        vec = (self.dirs @ rot.T).ravel()
        mujoco.mj_multiRay(ix.model, d, origin, vec, _OBSTACLES_ONLY, 1, ix.base_body, self._geomid, self._dist,
                           None, s.beams, s.max_range)
        true = self._dist
        # mj_multiRay's cutoff only prunes far geoms: hits can still lie beyond it.
        hit = (true >= 0) & (true <= s.max_range)
        noisy = true + self.rng.normal(0.0, s.noise_std, s.beams)
        ranges = np.where(hit, noisy, np.inf)
        ranges = np.where(hit & (noisy < s.min_range), -np.inf, ranges)
        ranges = np.where(hit & (noisy > s.max_range), s.max_range, ranges)
        return ScanReading(t, self.angle_min, self.increment, s.min_range, s.max_range, ranges)


class Truth(Sensor):
    def __init__(self, period: float, index: ModelIndex) -> None:
        super().__init__("truth", _steps(period, index.model.opt.timestep))
        self.index = index

    def sample(self, d: mujoco.MjData, t: float, step: int) -> TruthReading:
        return TruthReading(t, base_pose(self.index, d), base_twist(self.index, d))


class Contacts(Sensor):
    """Robot-world contacts, checked every `period` (a bump shorter than that can be missed).

    An event (episode) begins at the first contact and ends only once the robot is RELEASE
    away from everything, so pressing against a wall (contacts flickering) counts once.
    """

    RELEASE = 0.01  # m
    def __init__(self, period: float, index: ModelIndex, world: World, chassis_radius: float) -> None:
        super().__init__("contacts", _steps(period, index.model.opt.timestep))
        self.index, self.world, self.chassis_radius = index, world, chassis_radius
        boxes = world.static_boxes()
        self.box_c = np.array([b.center for b in boxes]).reshape(-1, 2)
        self.box_h = 0.5 * np.array([b.size for b in boxes]).reshape(-1, 2)
        yaw = np.array([b.yaw for b in boxes])
        # rows map world offsets to box-local (u, v): local = rel @ box_rot[i]
        self.box_rot = np.stack([np.stack([np.cos(yaw), -np.sin(yaw)], -1), np.stack([np.sin(yaw), np.cos(yaw)], -1)], 1)
        self.cyl_c = np.array([c.center for c in world.cylinders]).reshape(-1, 2)
        self.cyl_r = np.array([c.radius for c in world.cylinders])
        self.reset(0)

    def reset(self, seed: int) -> None:
        super().reset(seed)
        self.events = 0
        self.touching = False

    def _robot_world(self, d: mujoco.MjData) -> npt.NDArray[np.intp]:
        if d.ncon == 0:
            return np.zeros(0, dtype=np.intp)
        geoms = d.contact.geom[: d.ncon]
        floor = self.index.floor_geom
        return np.flatnonzero((geoms[:, 0] != floor) & (geoms[:, 1] != floor))

    def clearance(self, d: mujoco.MjData, t: float) -> float:
        """Distance from the chassis circle to the nearest static shape or mover (2D)."""
        p = base_pose(self.index, d)[:2]
        dist = [math.inf]
        if len(self.box_c):
            local = np.einsum("ni,nij->nj", p - self.box_c, self.box_rot)
            outside = np.maximum(np.abs(local) - self.box_h, 0.0)
            dist.append(math.sqrt(float(np.min(np.einsum("ni,ni->n", outside, outside)))))
        if len(self.cyl_c):
            dist.append(float((np.hypot(*(p - self.cyl_c).T) - self.cyl_r).min()))
        for m in self.world.movers:
            mx, my = m.position(t)
            if m.shape == "cylinder":
                dist.append(math.hypot(p[0] - mx, p[1] - my) - m.radius)
            else:  # movers do not rotate
                q = np.maximum(np.abs(p - (mx, my)) - 0.5 * np.asarray(m.size), 0.0)
                dist.append(float(np.hypot(*q)))
        return max(min(dist) - self.chassis_radius, 0.0)

    def snapshot(self, d: mujoco.MjData, t: float) -> ContactReading:
        """The contacts now, without counting events (safe to call at any time)."""
        idx = self._robot_world(d)
        points = d.contact.pos[idx, :2].copy() if idx.size else np.zeros((0, 2))
        return ContactReading(t, int(idx.size), self.events, points, self.clearance(d, t))

    def sample(self, d: mujoco.MjData, t: float, step: int) -> ContactReading:
        reading = self.snapshot(d, t)
        if reading.active and not self.touching:
            self.events += 1
            self.touching = True
            reading = ContactReading(t, reading.active, self.events, reading.points, reading.clearance)
        elif not reading.active and reading.clearance > self.RELEASE:
            self.touching = False
        return reading


# --------------------------------------------------------------------------- the suite


class SensorSuite:
    """All sensors of one simulated robot and their schedule."""

    def __init__(self, robot: RobotSpec, world: World, index: ModelIndex, lidar: bool,
                 truth_period: float = 0.02, contacts_period: float = 0.02) -> None:
        self.encoders = Encoders(robot, index)
        self.contacts = Contacts(contacts_period, index, world, robot.chassis_radius)
        sensors: list[Sensor] = [
            RangeRing("sonar", robot.sonar, index, sequenced=True),
            RangeRing("ir", robot.ir, index, sequenced=False),
            self.encoders,
            Compass(robot, index),
            Truth(truth_period, index),
            self.contacts,
        ]
        if robot.gps_enabled:
            sensors.append(Gps(robot, index))
        if lidar:
            sensors.append(Lidar(robot.lidar, index))
        self.sensors = sensors
        self.by_name = {s.name: s for s in sensors}
        self.latest: dict[str, Reading] = {}

        # The schedule repeats every lcm(periods) steps: tabulate who is due at each residue.
        self.hyper = math.lcm(*(x.period for x in sensors))
        self.due_at = [[x for x in sensors if x.due(r)] for r in range(self.hyper)]
        self.gap = [min(x.next_due(r) for x in sensors) - r for r in range(self.hyper)]

    def reset(self, d: mujoco.MjData, seed: int) -> list[tuple[str, Reading]]:
        """Reset noise streams and state; every sensor takes a first reading at t = 0."""
        for s in self.sensors:
            s.reset(seed)
        self.encoders.prime(d)
        self.latest = {}
        return self.sample(d, 0.0, 0, force=True)

    def steps_to_next(self, step: int) -> int:
        """Physics steps from `step` to the next step at which some sensor samples."""
        return self.gap[step % self.hyper]

    def sample(self, d: mujoco.MjData, t: float, step: int, force: bool = False) -> list[tuple[str, Reading]]:
        """Take the readings due at `step` (all with force); returns them in sensor order."""
        out = []
        for s in self.sensors if force else self.due_at[step % self.hyper]:
            reading = s.sample(d, t, step)
            self.latest[s.name] = reading
            out.append((s.name, reading))
        return out
