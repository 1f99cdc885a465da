"""Simulated sensors: each samples the MuJoCo state on its own schedule and adds seeded noise.

Every sensor has a period and a phase in whole physics steps; `SensorSuite` tells the
simulator when the next one is due and samples those that are. Readings are small frozen
dataclasses of plain floats and numpy arrays shaped like the `omnizen.stack.runtime.msgs` types
(without depending on them). Each sensor draws from its own numpy Generator seeded from
(seed, sensor name), so enabling the lidar does not change the other sensors' noise.

Ranges are cast with MuJoCo rays against geom group 0 only (obstacles and movers), so the
floor and the robot's own geoms are never seen. MuJoCo also gives each hit's surface normal,
from which the sonars' incidence rule (omnizen.stack.core.sonar) drops oblique echoes.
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
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.robot import LidarSpec, RangeSensorSpec, RobotSpec
from omnizen.stack.core.sonar import SonarTiming, fan_offsets, incidence, nearest_echo, sonar_timing
from omnizen.stack.runtime.errors import ConfigError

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
    beam_stamps: FloatArray  # when each beam was measured (sonars: its ping, one slot apart)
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


class State:
    """Cached views into one MjData for the robot's base and wheels.

    MjData arrays are views of MuJoCo's own memory, so slicing them once here and reading
    them at every sample avoids rebuilding them (the Python layer is most of a sample's cost).
    The robot is treated as planar for sensing: it stays flat on the floor.
    """

    def __init__(self, index: ModelIndex, d: mujoco.MjData) -> None:
        self.d = d
        self.qpos = d.qpos[index.base_qpos : index.base_qpos + 7]
        self.qvel = d.qvel[index.base_qvel : index.base_qvel + 6]
        w = index.wheel_qpos
        contiguous = bool(np.all(np.diff(w) == 1))
        self._wheels = d.qpos[w[0] : w[-1] + 1] if contiguous else None  # a view when possible
        self._wheel_idx = w

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of base_link in the world."""
        q = self.qpos
        w, x, y, z = q[3], q[4], q[5], q[6]
        return float(q[0]), float(q[1]), math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def twist(self) -> FloatArray:
        """(vx, vy, wz) in the body frame (a free joint's linear velocity is in the world frame)."""
        yaw = self.pose()[2]
        c, s = math.cos(yaw), math.sin(yaw)
        v = self.qvel
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[5]])

    def wheel_angles(self) -> FloatArray:
        """True wheel angles (rad), a fresh copy."""
        return self._wheels.copy() if self._wheels is not None else self.d.qpos[self._wheel_idx]


def _planar_dirs(angles: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """Unit ray directions (n, 3) in the horizontal plane for world angles (n,), flattened."""
    buf = np.zeros((len(angles), 3)) if out is None else out[: len(angles)]
    buf[:, 0] = np.cos(angles)
    buf[:, 1] = np.sin(angles)
    return buf.reshape(-1)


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
        self.noise = NoiseBuffer(self.rng)

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> Reading | None:  # pragma: no cover
        """The reading taken at this step, or None if this step's work publishes nothing."""
        raise NotImplementedError


def _steps(period: float, timestep: float) -> int:
    return max(1, round(period / timestep))


class NoiseBuffer:
    """Pre-drawn standard normals and uniforms from one Generator, handed out one at a time.

    Drawing a few numbers per sample from numpy costs more than the sample itself; blocks
    of draws keep the same seeded, reproducible stream at a fraction of the cost.
    """

    def __init__(self, rng: np.random.Generator, block: int = 2048) -> None:
        self.rng, self.block = rng, block
        self._normal: list[float] = []
        self._uniform: list[float] = []

    def normal(self) -> float:
        if not self._normal:
            self._normal = self.rng.standard_normal(self.block).tolist()
        return self._normal.pop()

    def uniform(self) -> float:
        if not self._uniform:
            self._uniform = self.rng.random(self.block).tolist()
        return self._uniform.pop()


class RangeRing(Sensor):
    """Sonar or IR ring. With `sequenced` (the sonars), the firmware's schedule.

    Each sensor casts its fan of rays (`fan_rays` over `cone`) from its mount; the reading is
    the nearest ray that echoes (`omnizen.stack.core.sonar.nearest_echo`): with the spec's
    `max_incidence` (the sonars) a ray that meets a surface more obliquely than that, from
    the surface normal MuJoCo reports for the hit, is reflected away and hears nothing.

    Noise model per ping: true range + N(0, noise_std + noise_rel·range), quantised to
    `resolution`, clipped to [min_range, max_range]. No echo (valid False, reads max_range)
    when no ray echoes within max_range or with probability dropout_prob.

    Schedule: an IR ring reads every sensor at once, every `period`. A sequenced ring pings
    one sensor per slot of `sonar_timing` (the firmware's OMZ_SONAR_SLOT_MS) in index order,
    and, like the firmware, gives one reading per full cycle: at the slot boundary where
    the last sensor's slot ends, before the first pings again, with each beam's ping time
    in `beam_stamps` (T - (count - i)·slot, `SonarTiming.beam_stamps`). The samples in
    between return None. A ping is measured at its own instant (sound takes ≤ 12 ms to
    reach 4 m; the robot moves < 5 mm meanwhile).
    """

    def __init__(self, name: str, spec: RangeSensorSpec, index: ModelIndex, sequenced: bool) -> None:
        n = spec.count
        dt = index.model.opt.timestep
        if sequenced:
            self.timing: SonarTiming | None = sonar_timing(spec)
            steps = self.timing.slot / dt
            if abs(steps - round(steps)) > 1e-6:
                raise ConfigError(f"{name}: the firmware's {self.timing.slot_ms} ms sonar slot is not a whole "
                                  f"number of {dt} s physics steps")
            super().__init__(name, round(steps))
        else:
            self.timing = None
            super().__init__(name, _steps(spec.period, dt))
        self.spec, self.index, self.sequenced = spec, index, sequenced
        self.yaw = np.asarray(spec.yaw)
        self.fan = fan_offsets(spec)
        rays = max(len(self.fan), n)
        self._geomid = np.zeros(rays, dtype=np.int32)
        self._dist = np.zeros(rays)
        self._vec = np.zeros((rays, 3))
        self._normal = np.zeros((rays, 3))
        self._origin = np.array([0.0, 0.0, spec.height])
        self.reset(0)

    def reset(self, seed: int) -> None:
        super().reset(seed)
        n = self.spec.count
        self.ranges, self.valid, self.stamps = [self.spec.max_range] * n, [False] * n, [0.0] * n
        self.slot = 0
        self.pings = 0

    def true_ranges(self, st: State, pose: tuple[float, float, float], beams: list[int]) -> list[float]:
        """Noise-free readings of some beams: the nearest echo over each fan, inf when none."""
        m, ix, spec = self.index.model, self.index, self.spec
        x, y, yaw = pose
        n, nray = len(beams), len(self.fan)
        origin = self._origin
        if nray == 1 and spec.max_incidence is None:
            # Mounts are radial (mount = radius · boresight), so a ray from the ring's centre
            # along the boresight, minus the mount radius, is the beam: one call for all.
            origin[0], origin[1] = x, y
            vec = _planar_dirs(yaw + self.yaw[beams], self._vec)
            mujoco.mj_multiRay(m, st.d, origin, vec, _OBSTACLES_ONLY, 1, ix.base_body,
                               self._geomid[:n], self._dist[:n], None, n, spec.max_range + spec.mount_radius + 1.0)
            return [d - spec.mount_radius if d >= 0 else math.inf for d in self._dist[:n].tolist()]
        normal = self._normal[:nray].reshape(-1) if spec.max_incidence is not None else None
        out = []
        for i in beams:
            a = yaw + spec.yaw[i]
            origin[0], origin[1] = x + spec.mount_radius * math.cos(a), y + spec.mount_radius * math.sin(a)
            vec = _planar_dirs(a + self.fan, self._vec)
            mujoco.mj_multiRay(m, st.d, origin, vec, _OBSTACLES_ONLY, 1, ix.base_body,
                               self._geomid[:nray], self._dist[:nray], normal, nray, spec.max_range + 1.0)
            angles = None if normal is None else incidence(self._vec[:nray], self._normal[:nray])
            out.append(nearest_echo(self._dist[:nray], angles, spec.max_incidence))
        return out

    def measure(self, true: float) -> tuple[float, bool]:
        """A noisy range and its valid flag from a true range."""
        s = self.spec
        if not true <= s.max_range or self.noise.uniform() < s.dropout_prob:
            return s.max_range, False
        noisy = true + self.noise.normal() * (s.noise_std + s.noise_rel * true)
        if s.resolution > 0:
            noisy = round(noisy / s.resolution) * s.resolution
        return min(max(noisy, s.min_range), s.max_range), True

    def _reading(self, t: float) -> RangeReading:
        s = self.spec
        return RangeReading(t, np.array(self.ranges), np.array(self.valid), self.yaw, np.array(self.stamps),
                            s.min_range, s.max_range, s.cone)

    def _ping(self, st: State, pose: tuple[float, float, float], t: float, beams: list[int]) -> None:
        for i, true in zip(beams, self.true_ranges(st, pose, beams), strict=True):
            self.ranges[i], self.valid[i] = self.measure(true)
            self.stamps[i] = t

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> RangeReading | None:
        if not self.sequenced:
            self._ping(st, pose, t, list(range(self.spec.count)))
            return self._reading(t)
        # The firmware's sonar_slot: the last sensor's slot is over, so send the cycle, then ping.
        reading = self._reading(t) if self.slot == 0 and self.pings >= self.spec.count else None
        self._ping(st, pose, t, [self.slot])
        self.pings += 1
        self.slot = (self.slot + 1) % self.spec.count
        return reading


class Encoders(Sensor):
    def __init__(self, robot: RobotSpec, index: ModelIndex) -> None:
        super().__init__("encoders", _steps(robot.encoder_period, index.model.opt.timestep))
        self.tick = 2.0 * math.pi / robot.counts_per_wheel_rev  # rad per count
        self.dt = self.period * index.model.opt.timestep
        self.counts = np.zeros(3, dtype=np.int64)

    def read_counts(self, st: State) -> npt.NDArray[np.int64]:
        return np.floor(st.wheel_angles() / self.tick).astype(np.int64)

    def prime(self, st: State) -> None:
        self.counts = self.read_counts(st)

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> EncoderReading:
        counts = self.read_counts(st)
        speeds = (counts - self.counts) * (self.tick / self.dt)
        self.counts = counts
        return EncoderReading(t, counts * self.tick, speeds, counts)


class Compass(Sensor):
    def __init__(self, robot: RobotSpec, index: ModelIndex) -> None:
        super().__init__("compass", _steps(robot.compass_period, index.model.opt.timestep))
        self.std, self.bias = robot.compass_noise_std, robot.compass_bias

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> CompassReading:
        yaw = pose[2] + self.bias + self.std * self.noise.normal()
        return CompassReading(t, wrap_angle(yaw), self.std**2)


class Gps(Sensor):
    def __init__(self, robot: RobotSpec, index: ModelIndex) -> None:
        super().__init__("gps", _steps(robot.gps_period, index.model.opt.timestep))
        self.std = robot.gps_noise_std

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> GpsReading:
        dx, dy = self.std * self.noise.normal(), self.std * self.noise.normal()
        return GpsReading(t, pose[0] + dx, pose[1] + dy, np.eye(2) * self.std**2)


class Lidar(Sensor):
    """360° planar scan from the robot centre at the lidar height (one mj_multiRay call)."""

    def __init__(self, spec: LidarSpec, index: ModelIndex) -> None:
        super().__init__("scan", _steps(spec.period, index.model.opt.timestep))
        self.spec, self.index = spec, index
        self.angle_min = -math.pi
        self.increment = 2.0 * math.pi / spec.beams
        self.angles = self.angle_min + self.increment * np.arange(spec.beams)
        self._geomid = np.zeros(spec.beams, dtype=np.int32)
        self._dist = np.zeros(spec.beams)
        self._vec = np.zeros((spec.beams, 3))

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> ScanReading:
        ix, s = self.index, self.spec
        x, y, yaw = pose
        mujoco.mj_multiRay(ix.model, st.d, np.array([x, y, s.height]), _planar_dirs(yaw + self.angles, self._vec),
                           _OBSTACLES_ONLY, 1, ix.base_body, self._geomid, self._dist, None, s.beams, s.max_range)
        true = self._dist
        # mj_multiRay's cutoff only prunes far geoms: hits can still lie beyond it.
        hit = (true >= 0) & (true <= s.max_range)
        noisy = true + self.rng.normal(0.0, s.noise_std, s.beams)
        ranges = np.where(hit, np.minimum(noisy, s.max_range), np.inf)
        ranges[hit & (noisy < s.min_range)] = -np.inf
        return ScanReading(t, self.angle_min, self.increment, s.min_range, s.max_range, ranges)


class Truth(Sensor):
    def __init__(self, period: float, index: ModelIndex) -> None:
        super().__init__("truth", _steps(period, index.model.opt.timestep))

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> TruthReading:
        return TruthReading(t, np.array(pose), st.twist())


class Contacts(Sensor):
    """Robot-world contacts, checked every `period` (a bump shorter than that can be missed).

    An event (episode) begins at the first contact and ends only once the robot is RELEASE
    away from everything, so pressing against a wall (contacts flickering) counts once.
    """

    RELEASE = 0.01  # m
    NEAR = 0.02  # m: below this clearance MuJoCo's contact list is read

    def __init__(self, period: float, index: ModelIndex, world: World, chassis_radius: float) -> None:
        super().__init__("contacts", _steps(period, index.model.opt.timestep))
        self.index, self.world, self.chassis_radius = index, world, chassis_radius
        boxes = world.static_boxes()
        self.box_c = np.array([b.center for b in boxes]).reshape(-1, 2)
        self.box_h = 0.5 * np.array([b.size for b in boxes]).reshape(-1, 2)
        yaw = np.array([b.yaw for b in boxes])
        self.box_cos, self.box_sin = np.cos(yaw), np.sin(yaw)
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

    def clearance(self, pose: tuple[float, float, float], t: float) -> float:
        """Distance from the chassis circle to the nearest static shape or mover (2D)."""
        px, py = pose[0], pose[1]
        best = math.inf
        if len(self.box_c):
            dx, dy = px - self.box_c[:, 0], py - self.box_c[:, 1]
            u = np.maximum(np.abs(self.box_cos * dx + self.box_sin * dy) - self.box_h[:, 0], 0.0)
            v = np.maximum(np.abs(self.box_cos * dy - self.box_sin * dx) - self.box_h[:, 1], 0.0)
            best = math.sqrt(float(np.min(u * u + v * v)))
        if len(self.cyl_c):
            best = min(best, float(np.min(np.hypot(px - self.cyl_c[:, 0], py - self.cyl_c[:, 1]) - self.cyl_r)))
        for m in self.world.movers:
            mx, my = m.position(t)
            if m.shape == "cylinder":
                best = min(best, math.hypot(px - mx, py - my) - m.radius)
            else:  # movers do not rotate
                best = min(best, math.hypot(max(abs(px - mx) - 0.5 * m.size[0], 0.0),
                                            max(abs(py - my) - 0.5 * m.size[1], 0.0)))
        return max(best - self.chassis_radius, 0.0)

    def snapshot(self, st: State, pose: tuple[float, float, float], t: float) -> ContactReading:
        """The contacts now, without counting events (safe to call at any time)."""
        clearance = self.clearance(pose, t)
        # Reading MuJoCo's contact list is the slow part: only when something is near.
        idx = self._robot_world(st.d) if clearance < self.NEAR else np.zeros(0, dtype=np.intp)
        points = st.d.contact.pos[idx, :2].copy() if idx.size else np.zeros((0, 2))
        return ContactReading(t, int(idx.size), self.events, points, clearance)

    def sample(self, st: State, pose: tuple[float, float, float], t: float) -> ContactReading:
        reading = self.snapshot(st, pose, t)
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
            Gps(robot, index),
        ]
        if lidar:
            sensors.append(Lidar(robot.lidar, index))
        self.sensors = sensors
        self.index = index
        self.by_name = {s.name: s for s in sensors}
        self.latest: dict[str, Reading] = {}

        # The schedule repeats every lcm(periods) steps: tabulate who is due at each residue
        # (periods are whole steps; odd ones could make the table long, hence the cap).
        self.hyper = math.lcm(*(x.period for x in sensors))
        if self.hyper > 100_000:
            raise ConfigError(f"{robot.source}: sensor periods {[x.period for x in sensors]} (steps) repeat only every "
                             f"{self.hyper} steps: use periods with a small common multiple")
        self.due_at = [[x for x in sensors if x.due(r)] for r in range(self.hyper)]
        self.gap = [min(x.next_due(r) for x in sensors) - r for r in range(self.hyper)]

    def reset(self, d: mujoco.MjData, seed: int) -> list[tuple[str, Reading]]:
        """Reset noise streams and state; every sensor samples at t = 0 (the sonars' first
        ping: their first reading comes one cycle later)."""
        self.state = State(self.index, d)
        for s in self.sensors:
            s.reset(seed)
        self.encoders.prime(self.state)
        self.latest = {}
        return self.sample(d, 0.0, 0, force=True)

    def steps_to_next(self, step: int) -> int:
        """Physics steps from `step` to the next step at which some sensor samples."""
        return self.gap[step % self.hyper]

    def sample(self, d: mujoco.MjData, t: float, step: int, force: bool = False) -> list[tuple[str, Reading]]:
        """Take the readings due at `step` (all with force); returns them in sensor order."""
        out: list[tuple[str, Reading]] = []
        due = self.sensors if force else self.due_at[step % self.hyper]
        if not due:
            return out
        if self.state.d is not d:
            self.state = State(self.index, d)
        pose = self.state.pose()
        for s in due:
            reading = s.sample(self.state, pose, t)
            if reading is not None:
                self.latest[s.name] = reading
                out.append((s.name, reading))
        return out
