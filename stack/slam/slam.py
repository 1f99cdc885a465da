"""Pose-graph SLAM over keyframes (pure core: no Zenoh, no node runtime).

    odometry ──► keyframe every `keyframe_distance` m / `keyframe_angle` rad
    readings ──► the keyframe's beams and patch (see `keyframes`)
    new keyframe k:
      1. odometry factor k-1 → k (noise grows with the motion);
      2. scan-to-map match of k's beams (`match_sensors`) round the odometry guess: a
         factor from the nearest older keyframe, when the match fits (front end);
      3. every `loop_every` keyframes, a loop-closure search: the beams of the last
         `loop_scan_travel` m matched on the map of an older visit near the estimate, in a
         wide window; accepted only if it fits, is unambiguous (small covariance), not on
         the window's edge, and agrees with the graph (Mahalanobis gate); then a robust
         (Cauchy) factor;
      4. iSAM2 update; the map is re-summed from the patches after a loop closure.

The sparse sensors (three sonars, six 0.8 m IR rangers) give a handful of echoes per
keyframe, so a "scan" is a multiscan (Beevers and Huang, 2006): the readings of a stretch of
odometry, placed by it. Frames: `u` is the internal odometry, kept continuous across resets
of the odometry source (a restarted or re-initialised EKF jumps); map_to_odom is published
for the source's own odom frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, compose, inverse_pose, relative, wrap_angle
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import RangeSensorSpec, RobotSpec
from omnizen.stack.estimation.likelihood import BeamModel, Beams, LikelihoodField, robot_beam_models
from omnizen.stack.estimation.pose_history import PoseHistory
from omnizen.stack.mapping.mapping import MapperConfig
from omnizen.stack.runtime.params import param
from omnizen.stack.slam.graph import PoseGraph
from omnizen.stack.slam.keyframes import (
    Keyframe,
    KeyframeMap,
    Reading,
    RingReading,
    ScanReading,
    build_patch,
)
from omnizen.stack.slam.matcher import Match, SearchWindow, match

CHI2_3DOF_999 = 16.27  # 99.9 % quantile of χ²(3): the loop-closure consistency gate


def matching_models(spec: RobotSpec) -> dict[str, BeamModel]:
    """Beam models for scan matching: the localizer's, with two changes.

    - A sonar that hears nothing is ignored: it says little (a wall met obliquely gives no
      echo), and walking its 4 m cone would be the dearest part of a match.
    - The lidar is as sharp as the map (σ 5 cm, not the localizer's 15 cm, which keeps a
      global search from locking on too early): a match's covariance must say how well the
      scan pins the pose, or the graph trusts the odometry instead.
    """
    models = robot_beam_models(spec)
    return {**models, "sonar": replace(models["sonar"], no_echo="ignore"),
            "scan": replace(models["scan"], sigma=0.05, weight=0.5)}


@dataclass(frozen=True)
class SlamConfig:
    """Parameters of the SLAM core (the node exposes them)."""

    keyframe_distance: float = param(0.3, "m of odometry between keyframes")
    keyframe_angle: float = param(math.radians(30.0), "rad of turning between keyframes")
    # Odometry noise per keyframe step: σ = floor + rate · |motion|. Generous enough for a
    # wheel radius a few per cent off (a +1.5 % wheel turns 1.5 % too far).
    odom_sigma_xy: float = 0.005  # m
    odom_sigma_xy_per_m: float = 0.04
    odom_sigma_yaw: float = math.radians(0.3)  # rad
    odom_sigma_yaw_per_rad: float = 0.025
    odom_sigma_yaw_per_m: float = math.radians(1.0)  # rad per m driven
    start_sigma: tuple[float, float, float] = (0.02, 0.02, 0.02)  # m, m, rad: the start pose
    # Front end: each keyframe matched on the map so far.
    scan_match: bool = param(True, "match each keyframe on the map (the node's default: only with a lidar)")
    match_sensors: str = param("ir,scan", "sensor kinds (sonar, ir, scan) whose beams the scan-to-map match uses")
    match_window: SearchWindow = field(default_factory=lambda: SearchWindow(
        xy=0.1, yaw=math.radians(4.0), xy_step=0.05, yaw_step=math.radians(1.0)))
    match_min_hits: int = 10
    match_min_fit: float = 0.6
    match_cov_scale: float = 4.0  # the beams are not independent: widen the match's covariance
    # Loop closures.
    loop_every: int = param(3, "keyframes between loop-closure searches")
    loop_min_travel: float = param(5.0, "m of travel since an older visit before it may close a loop")
    loop_radius: float = 1.0  # m (plus 3 σ of the current estimate) round the estimate
    loop_scan_travel: float = 2.0  # m of the newest keyframes that make the query
    loop_reference_travel: float = 3.0  # m of an older visit either side of its keyframe
    loop_window: SearchWindow = field(default_factory=lambda: SearchWindow(
        xy=0.375, yaw=math.radians(10.0), xy_step=0.075, yaw_step=math.radians(2.0)))
    loop_max_window: float = 1.0  # m: the widest loop search, however unsure the estimate
    loop_min_hits: int = 25
    loop_min_fit: float = param(0.8, "share of echoes that must fit the older map to close a loop")
    # A closure is no surer than this, whatever its score grid says: the two maps it
    # compares carry their own chains' errors (measured: 5-20 cm with sonar + IR).
    loop_min_sigma_xy: float = 0.05  # m
    loop_min_sigma_yaw: float = math.radians(2.0)  # rad
    loop_max_std_xy: float = param(0.06, "m, largest position σ of a loop-closure match")
    loop_max_std_yaw: float = math.radians(2.0)  # rad
    loop_gate: float = CHI2_3DOF_999
    loop_agree_xy: float = 0.10  # m: two closures agree when their corrections differ less...
    loop_agree_yaw: float = math.radians(4.0)  # rad: ...than this
    loop_iterations: int = 3  # iSAM2 updates after a closure
    max_beams: int = param(80, "beams per sensor kind and keyframe used in matching")
    fit_distance: float = 0.1  # m: an echo this close to a mapped obstacle fits
    reset_jump: float = 0.1  # m (or the same in rad) in one odometry step: the source was reset
    rebuild_every: int = 25  # keyframes between full re-sums of the map (poses drift slightly)
    footprint_radius: float = 0.25  # m, cleared under the robot
    grid: MapperConfig = field(default_factory=MapperConfig)

    def __post_init__(self) -> None:
        if not (self.keyframe_distance > 0 and self.keyframe_angle > 0):
            raise ValueError("keyframe_distance and keyframe_angle must be > 0")
        if self.loop_every < 1 or self.rebuild_every < 1:
            raise ValueError("loop_every and rebuild_every must be ≥ 1")


@dataclass(frozen=True)
class LoopAttempt:
    """A loop closure tried: keyframe `current` against keyframe `match`."""

    current: int
    match: int
    current_stamp: float
    match_stamp: float
    relative: FloatArray
    covariance: FloatArray
    fit: float
    accepted: bool
    reason: str


def _rotate_cov(cov: FloatArray, yaw: float) -> FloatArray:
    """A world-frame (x, y, yaw) covariance in a body frame rotated by `yaw` (and back with -yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return r @ cov @ r.T


class PoseGraphSlam:
    """See the module docstring. Feed `add_odometry` and `add_ring`/`add_scan`; read `pose`,
    `map_to_odom`, `grid` and `loops`."""

    def __init__(self, config: SlamConfig | None = None) -> None:
        self.config = config or SlamConfig()
        self.history = PoseHistory(horizon=3.0, max_extrapolation=0.25)
        self.map = KeyframeMap(self.config.grid)
        self.loops: list[LoopAttempt] = []
        self.map_version = 0  # bumped whenever the map changes
        self.skipped = 0  # readings without odometry at their stamp
        self.odom_resets = 0
        self.matches = 0  # front-end matches used
        self.match_misses: dict[str, int] = {}  # front-end matches not used, by reason
        self.reset(np.zeros(3))

    # ----------------------------------------------------------------- state
    def reset(self, start: npt.ArrayLike, covariance: npt.ArrayLike | None = None) -> None:
        """Start a new graph: the next odometry sample is the first keyframe, at `start` (map)."""
        self.start = np.asarray(start, dtype=np.float64).reshape(3).copy()
        self.start_cov = (np.diag(np.square(self.config.start_sigma)) if covariance is None
                          else np.asarray(covariance, dtype=np.float64).reshape(3, 3))
        self.graph = PoseGraph()
        self.keyframes: list[Keyframe] = []
        self.poses = np.zeros((0, 3))  # optimised keyframe poses (map)
        self.pending: list[tuple[float, Reading]] = []  # readings with their time, awaiting a keyframe
        self._pending_beams: list[tuple[str, FloatArray, Beams]] = []  # their beams, by kind
        self.map.clear()
        self.map_version += 1
        self.accepted = self.rejected = 0
        self._source_to_u = np.zeros(3)  # T_u_source: continuous odometry from the source's
        self._last_source: FloatArray | None = None
        self._u: FloatArray | None = None  # latest continuous odometry pose
        self._map_to_u = np.zeros(3)
        self._newest_cov = np.diag(np.square(self.config.start_sigma))
        self._u_stamp = -math.inf
        self._travel = 0.0
        self._since_loop_search = 0
        self._since_rebuild = 0
        # A closure that passed every test waits for the next one to agree (two independent
        # matches asking for the same correction) before either goes in the graph.
        self._pending_loop: tuple[LoopAttempt, FloatArray] | None = None
        self.history.clear()

    @property
    def started(self) -> bool:
        return bool(self.keyframes)

    def map_to_u(self) -> FloatArray:
        """T_map_u from the newest keyframe (identity before the first)."""
        return self._map_to_u

    def _graph_changed(self) -> None:
        """The optimised poses moved: refresh what the outputs are made of."""
        self.poses = self.graph.poses()
        kf = self.keyframes[-1]
        base = self.poses[kf.key]
        self._map_to_u = compose(base, inverse_pose(kf.odom))
        self._newest_cov = _rotate_cov(self.graph.covariance(kf.key), -base[2])

    def map_to_odom(self) -> FloatArray:
        """T_map_odom for the odometry source's own frame."""
        return compose(self.map_to_u(), self._source_to_u)

    def pose(self) -> tuple[float, FloatArray, FloatArray] | None:
        """(stamp, pose in map, covariance) now, or None before the first keyframe."""
        if not self.keyframes or self._u is None:
            return None
        kf = self.keyframes[-1]
        pose = compose(self._map_to_u, self._u)
        return self._u_stamp, pose, self._newest_cov + self._odom_cov(relative(kf.odom, self._u))

    def grid(self) -> GridMap:
        return self.map.to_gridmap()

    # ----------------------------------------------------------------- inputs
    def add_odometry(self, stamp: float, source_pose: npt.ArrayLike) -> bool:
        """An odometry pose (the source's frame). True when it made a new keyframe."""
        src = np.asarray(source_pose, dtype=np.float64).reshape(3)
        last = self._last_source
        if last is not None and (math.hypot(src[0] - last[0], src[1] - last[1]) > self.config.reset_jump
                                 or abs(wrap_angle(src[2] - last[2])) > self.config.reset_jump):
            # The source restarted or was re-initialised: keep u continuous through it.
            self._source_to_u = compose(compose(self._source_to_u, last), inverse_pose(src))
            self.odom_resets += 1
        self._last_source = src
        u = compose(self._source_to_u, src)
        if self._u is not None:
            self._travel += math.hypot(*(u[:2] - self._u[:2]))
        self._u, self._u_stamp = u, float(stamp)
        self.history.add(stamp, u)
        if not self.keyframes:
            self._first_keyframe(stamp, u)
            return True
        ref = self.keyframes[-1].odom
        if (math.hypot(u[0] - ref[0], u[1] - ref[1]) >= self.config.keyframe_distance
                or abs(wrap_angle(u[2] - ref[2])) >= self.config.keyframe_angle):
            self._new_keyframe(stamp, u)
            return True
        return False

    def _offset(self, stamp: float) -> FloatArray | None:
        """Continuous odometry pose at `stamp`, or None (counted) if odometry does not cover it."""
        if stamp - self.history.latest_stamp > self.history.max_extrapolation:
            self.skipped += 1
            return None
        pose = self.history.at(stamp)
        if pose is None:
            self.skipped += 1
        return pose

    def add_ring(self, kind: str, stamp: float, spec: RangeSensorSpec, ranges: npt.ArrayLike, valid: npt.ArrayLike,
                 use: npt.ArrayLike, beams: Beams) -> None:
        """Some beams of a sonar/IR ring (`kind`: "sonar" or "ir") measured at `stamp`
        (`beams`: the same, for matching)."""
        u = self._offset(stamp)
        if u is None:
            return
        reading = RingReading(spec, u, np.asarray(ranges, dtype=np.float64),
                              np.asarray(valid, dtype=bool), np.asarray(use, dtype=bool))
        self.pending.append((stamp, reading))
        self._pending_beams.append((kind, u, beams))

    def add_scan(self, stamp: float, angles: npt.ArrayLike, ranges: npt.ArrayLike, range_min: float,
                 range_max: float, beams: Beams) -> None:
        """A lidar scan measured at `stamp` (`beams`: the thinned scan, for matching)."""
        u = self._offset(stamp)
        if u is None:
            return
        self.pending.append((stamp, ScanReading(u, np.asarray(angles, dtype=np.float64),
                                                np.asarray(ranges, dtype=np.float64),
                                                float(range_min), float(range_max))))
        self._pending_beams.append(("scan", u, beams))

    # ----------------------------------------------------------------- keyframes
    def _first_keyframe(self, stamp: float, u: FloatArray) -> None:
        self._pending_beams = []
        self.pending = []
        kf = Keyframe(0, float(stamp), u.copy(), self._travel)
        self.graph.add_first(self.start, self.start_cov)
        self.graph.optimise()
        self.keyframes.append(kf)
        self._graph_changed()

    def _take_readings(self, kf: Keyframe) -> list[Reading]:
        """The pending readings become the keyframe's, placed relative to it."""
        readings: list[Reading] = []
        if self.pending:
            offsets = relative(kf.odom, np.array([rd.offset for _, rd in self.pending]))
            for (_, rd), off in zip(self.pending, offsets, strict=True):
                if isinstance(rd, RingReading):
                    readings.append(RingReading(rd.spec, off, rd.ranges, rd.valid, rd.use))
                else:
                    readings.append(ScanReading(off, rd.angles, rd.ranges, rd.range_min, rd.range_max))
        by_kind: dict[str, list[Beams]] = {}
        if self._pending_beams:
            offsets = relative(kf.odom, np.array([u for _, u, _ in self._pending_beams]))
            for (kind, _, beams), off in zip(self._pending_beams, offsets, strict=True):
                by_kind.setdefault(kind, []).append(beams.moved(off))
        if "scan" in by_kind:  # a lidar scan alone has beams enough: the newest
            by_kind["scan"] = by_kind["scan"][-1:]
        kf.beams = {kind: _thin(Beams.concat(parts), self.config.max_beams) for kind, parts in by_kind.items()}
        self.pending, self._pending_beams = [], []
        return readings

    def _new_keyframe(self, stamp: float, u: FloatArray) -> None:
        cfg = self.config
        prev = self.keyframes[-1]
        step = relative(prev.odom, u)
        guess = compose(self.poses[prev.key], step)
        key = self.graph.add_next(guess)
        kf = Keyframe(key, float(stamp), u.copy(), self._travel)
        readings = self._take_readings(kf)
        self.graph.add_between(prev.key, key, step, self._odom_cov(step))
        if cfg.scan_match:
            m = self._match_map(kf, guess)
            if m is not None:
                # The match places kf on the map, which the older keyframes made: tie it to
                # the nearest of them (Karto's "closest scan"), so the map's anchoring is kept
                # rather than only the step from the previous keyframe.
                near = self.poses[:, :2] - m.pose[:2]
                anchor = int(np.argmin(np.einsum("ij,ij->i", near, near)))
                measured = relative(self.poses[anchor], m.pose)
                self.graph.add_between(anchor, key, measured,
                                       cfg.match_cov_scale * _rotate_cov(m.covariance, m.pose[2]))
                self.matches += 1
        self.graph.optimise()
        self.keyframes.append(kf)
        self._graph_changed()
        kf.patch = build_patch(readings, cfg.grid, cfg.footprint_radius, self.map, self.poses[key])
        self._since_loop_search += 1
        closed = False
        if self._since_loop_search >= cfg.loop_every:
            self._since_loop_search = 0
            closed = self._search_loop(kf)
        self._since_rebuild += 1
        if closed or self._since_rebuild >= cfg.rebuild_every:
            self._since_rebuild = 0
            self.map.rebuild([k.patch for k in self.keyframes], self.poses)
        else:
            self.map.add(kf.patch, self.poses[key])
        self.map_version += 1

    def _odom_cov(self, step: FloatArray) -> FloatArray:
        cfg = self.config
        dist = math.hypot(step[0], step[1])
        sxy = cfg.odom_sigma_xy + cfg.odom_sigma_xy_per_m * dist
        syaw = cfg.odom_sigma_yaw + cfg.odom_sigma_yaw_per_rad * abs(step[2]) + cfg.odom_sigma_yaw_per_m * dist
        return np.diag([sxy**2, sxy**2, syaw**2])

    # ----------------------------------------------------------------- matching
    def _reference(self, keys: list[int], centre: FloatArray, radius: float) -> LikelihoodField | None:
        """The likelihood field of the map made of some keyframes' patches, round `centre`."""
        if not keys:
            return None
        local = KeyframeMap(self.config.grid, (centre[0] - radius, centre[1] - radius), (2 * radius, 2 * radius))
        for k in keys:
            patch = self.keyframes[k].patch
            if patch is not None:
                local.add(patch, self.poses[k])
        return _field(local.to_gridmap())

    def _match_map(self, kf: Keyframe, guess: FloatArray) -> Match | None:
        cfg = self.config
        kinds = self.config.match_sensors.split(",")
        beams = [b for kind, b in kf.beams.items() if kind in kinds]
        if not beams:
            return None
        field_ = _field(self.map.crop(guess, self._radius(beams)))
        reason = ""
        m = None
        if sum(int(b.hit.sum()) for b in beams) < cfg.match_min_hits or field_ is None:
            reason = "too few echoes or no map yet"
        else:
            m = match(field_, beams, guess, cfg.match_window, cfg.fit_distance)
            reason = "on the window's edge" if m.at_edge else ("poor fit" if m.fit < cfg.match_min_fit else "")
        if reason:
            self.match_misses[reason] = self.match_misses.get(reason, 0) + 1
            return None
        return m

    @staticmethod
    def _radius(beams: list[Beams]) -> float:
        return max((b.max_range for b in beams), default=1.0) + 1.0

    def _search_loop(self, kf: Keyframe) -> bool:
        """Try to close a loop from keyframe `kf`; True if one was accepted."""
        cfg = self.config
        pose = self.poses[kf.key]
        cov_k = self._newest_cov
        radius = cfg.loop_radius + 3.0 * math.sqrt(max(np.linalg.eigvalsh(cov_k[:2, :2])[-1], 0.0))
        old = [k for k in self.keyframes if kf.travel - k.travel >= cfg.loop_min_travel]
        if not old:
            return False
        dist = np.array([math.hypot(*(self.poses[k.key][:2] - pose[:2])) for k in old])
        if dist.min() > radius:
            return False
        candidate = old[int(np.argmin(dist))]
        # The query: the newest keyframes' beams, in kf's frame.
        recent = [k for k in self.keyframes if kf.travel - k.travel <= cfg.loop_scan_travel]
        by_kind: dict[str, list[Beams]] = {}
        for k in recent:
            delta = relative(pose, self.poses[k.key])
            for kind, b in k.beams.items():
                by_kind.setdefault(kind, []).append(b if k is kf else b.moved(delta))
        beams = [_thin(Beams.concat(parts), 3 * cfg.max_beams) for parts in by_kind.values()]
        hits = sum(int(b.hit.sum()) for b in beams)
        if hits < cfg.loop_min_hits:
            return False
        keys = [k.key for k in old if abs(k.travel - candidate.travel) <= cfg.loop_reference_travel]
        field_ = self._reference(keys, pose, self._radius(beams) + cfg.loop_max_window)
        if field_ is None:
            return False
        m = match(field_, beams, pose, self._loop_window(cov_k, candidate.key), cfg.fit_distance)
        reason = self._loop_verdict(m, pose, cov_k, candidate.key)
        rel = relative(self.poses[candidate.key], m.pose)
        floor = np.diag([cfg.loop_min_sigma_xy**2] * 2 + [cfg.loop_min_sigma_yaw**2])
        rel_cov = _rotate_cov(m.covariance, m.pose[2]) + floor
        attempt = LoopAttempt(kf.key, candidate.key, kf.stamp, candidate.stamp, rel, rel_cov, m.fit,
                              False, reason)
        # The correction the closure asks for, in the map frame: it must agree with another.
        correction = compose(m.pose, inverse_pose(pose))
        pending = self._pending_loop
        if reason:
            if pending is not None and kf.key - pending[0].current > 2 * cfg.loop_every:
                self._settle(pending[0], "not confirmed by a second closure")
                self._pending_loop = None
            self._settle(attempt, reason)
            return False
        if pending is None or kf.key - pending[0].current > 2 * cfg.loop_every:
            if pending is not None:
                self._settle(pending[0], "not confirmed by a second closure")
            self._pending_loop = (attempt, correction)
            return False
        d = relative(pending[1], correction)
        if math.hypot(d[0], d[1]) > cfg.loop_agree_xy or abs(d[2]) > cfg.loop_agree_yaw:
            self._settle(pending[0], "a second closure disagrees")
            self._pending_loop = (attempt, correction)
            return False
        self._pending_loop = None
        for a in (pending[0], attempt):
            self._settle(a, "")
            scale = self.graph.whitened_residual(a.match, a.current, a.relative, a.covariance)
            self.graph.add_between(a.match, a.current, a.relative, a.covariance, robust_scale=scale)
        self.graph.optimise(cfg.loop_iterations)
        self._graph_changed()
        return True

    def _settle(self, attempt: LoopAttempt, reason: str) -> None:
        """Record a closure's verdict: accepted ("") or rejected for `reason`."""
        self.loops.append(replace(attempt, accepted=not reason, reason=reason or "accepted"))
        if reason:
            self.rejected += 1
        else:
            self.accepted += 1

    def _loop_window(self, cov_k: FloatArray, other: int) -> SearchWindow:
        """The loop search window: the configured one, widened to 3 σ of how far the two
        keyframes may be off each other (up to `loop_max_window`), its grid kept as coarse
        as the configured one's step count."""
        base = self.config.loop_window
        cov = cov_k + _rotate_cov(self.graph.covariance(other), -self.poses[other][2])
        sxy = 3.0 * math.sqrt(max(np.linalg.eigvalsh(cov[:2, :2])[-1], 0.0))
        syaw = 3.0 * math.sqrt(max(cov[2, 2], 0.0))
        xy = min(max(base.xy, sxy), self.config.loop_max_window)
        yaw = min(max(base.yaw, syaw), math.radians(30.0))
        steps_xy, steps_yaw = base.xy / base.xy_step, base.yaw / base.yaw_step
        return replace(base, xy=xy, yaw=yaw, xy_step=xy / steps_xy, yaw_step=yaw / steps_yaw)

    def _loop_verdict(self, m: Match, pose: FloatArray, cov_k: FloatArray, other: int) -> str:
        """Why a loop-closure match is not trusted ("" if it is)."""
        cfg = self.config
        if m.hits < cfg.loop_min_hits:
            return "too few echoes"
        if m.fit < cfg.loop_min_fit:
            return f"poor fit {m.fit:.2f}"
        if m.at_edge:
            return "best pose on the search window's edge"
        std_xy = math.sqrt(max(np.linalg.eigvalsh(m.covariance[:2, :2])[-1], 0.0))
        std_yaw = math.sqrt(max(m.covariance[2, 2], 0.0))
        if std_xy > cfg.loop_max_std_xy or std_yaw > cfg.loop_max_std_yaw:
            return f"ambiguous (σ {std_xy:.3f} m, {math.degrees(std_yaw):.1f}°)"
        cov_j = _rotate_cov(self.graph.covariance(other), -self.poses[other][2])
        innovation = m.pose - pose
        innovation[2] = wrap_angle(innovation[2])
        s = cov_k + cov_j + m.covariance
        d2 = float(innovation @ np.linalg.solve(s, innovation))
        if d2 > cfg.loop_gate:
            return f"inconsistent with the graph (d² {d2:.1f})"
        return ""


def _field(grid: GridMap) -> LikelihoodField | None:
    """The likelihood field of a map to match on (None if it holds no obstacle yet)."""
    return LikelihoodField(grid, max_distance=0.5, interpolate=True) if grid.occupied_mask().any() else None


def _evenly(idx: npt.NDArray[np.intp], limit: int) -> npt.NDArray[np.intp]:
    if len(idx) <= limit:
        return idx
    return idx[np.round(np.linspace(0, len(idx) - 1, limit)).astype(np.intp)]


def _thin(beams: Beams, limit: int) -> Beams:
    """At most `limit` echoes and a quarter as many no-echo beams, evenly spaced (a no-echo
    beam costs a walk along it, and says less)."""
    hits = _evenly(np.flatnonzero(beams.hit), limit)
    quiet = _evenly(np.flatnonzero(~beams.hit), max(1, limit // 4))
    if len(hits) + len(quiet) == len(beams.ranges):
        return beams
    keep = np.sort(np.concatenate([hits, quiet]))
    return Beams(beams.origin[keep], beams.yaw[keep], beams.ranges[keep], beams.hit[keep],
                 beams.no_echo[keep], beams.max_range, beams.cone, beams.model)
