"""Log-odds occupancy-grid mapping from sonar, IR and lidar on a given (fused) pose.

Each cell holds L = log(p / (1 - p)), starting at 0 (p = 0.5, unknown) and clamped to
[l_min, l_max] so the map can still change its mind. Inverse sensor models:

- Sonar (a cone, `RangeSensorSpec.cone` > 0): the cells of the cone nearer than the measured
  range are free, the arc at the range (a band `hit_thickness` deep) is occupied. Evidence is
  weighted by a Gaussian in the angle off the boresight (σ = cone/4): the echo most likely came
  from near the axis, and the cone's edges are where HC-SR04s are least reliable.
- IR and lidar (rays): cells along the ray before the hit are free, the hit cell is occupied.

A reading without an echo (valid False, or range ≥ max_range) is, per sensor model, evidence
of free space up to max_range - no_echo_margin (`no_echo="free"`: IR, lidar) or ignored
(`"ignore"`: the sonar default, since HC-SR04s drop echoes on grazing or soft surfaces and a
dropout would otherwise clear a 3.5 m cone straight through a wall). Every update is vectorised over the cells it touches: a window
around the cone, or the samples along all rays, each cell updated at most once per reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.gridmap import UNKNOWN, GridMap
from omnizen.stack.core.robot import RangeSensorSpec
from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

NO_ECHO_POLICIES = ("free", "ignore")


@dataclass(frozen=True)
class SensorModel:
    """Inverse sensor model weights for one kind of sensor."""

    l_occ: float = 1.0  # log-odds added to a hit cell (p = 0.73 after one hit)
    l_free: float = -1.2  # log-odds added to a traversed cell (p = 0.23 after one pass)
    hit_thickness: float = 0.0  # m, depth of the occupied band; 0: one cell
    no_echo: str = "free"  # what a reading without an echo means: "free" or "ignore"

    def __post_init__(self) -> None:
        if self.no_echo not in NO_ECHO_POLICIES:
            raise ValueError(f"no_echo {self.no_echo!r}: expected one of {NO_ECHO_POLICIES}")


@dataclass(frozen=True)
class MapperConfig:
    width: float = param(20.0, "m, map extent along x")
    height: float = param(20.0, "m, map extent along y")
    resolution: float = param(0.05, "m per cell")
    origin: tuple[float, float, float] = (-10.0, -10.0, 0.0)  # lower-left corner (x, y, yaw)
    l_min: float = -2.0
    l_max: float = 3.5
    # One lidar/IR reading is decisive (free ≤ 25, occupied ≥ 65 in the exported map); a sonar
    # cone needs two or three agreeing readings, its echo could come from anywhere on the arc.
    sonar: SensorModel = field(default_factory=lambda: SensorModel(0.8, -0.7, 0.10, "ignore"))
    ir: SensorModel = field(default_factory=SensorModel)
    lidar: SensorModel = field(default_factory=SensorModel)
    no_echo_margin: float = param(0.5, "m below max range that a no-echo reading still clears")
    footprint_l_free: float = -2.0  # log-odds per footprint clearing (the robot is standing there)

    def __post_init__(self) -> None:
        if not (self.resolution > 0 and self.width > 0 and self.height > 0):
            raise ValueError("mapper width, height and resolution must be positive")
        if not self.l_min < 0 < self.l_max:
            raise ValueError("need l_min < 0 < l_max")


class OccupancyMapper:
    """A log-odds occupancy grid updated from range readings on known poses."""

    def __init__(self, config: MapperConfig | None = None) -> None:
        self.config = config or MapperConfig()
        cfg = self.config
        self._geometry = GridMap.filled(
            cfg.width, cfg.height, cfg.resolution, cfg.origin, value=UNKNOWN
        )
        self.logodds: FloatArray = np.zeros(self._geometry.data.shape)
        self.seen = np.zeros(self._geometry.data.shape, dtype=bool)
        self.updates = 0

    # --- geometry helpers ------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self._geometry.rows, self._geometry.cols

    def _flat(self, x: FloatArray, y: FloatArray) -> IntArray:
        """Flat indices of the in-bounds points (out-of-bounds points are dropped)."""
        r, c = self._geometry.world_to_cell(x, y)
        inside = self._geometry.in_bounds(r, c)
        return r[inside] * self._geometry.cols + c[inside]

    def _apply(
        self,
        free: IntArray,
        occupied: IntArray,
        free_w: FloatArray | float,
        occ_w: FloatArray | float,
    ) -> None:
        """Add evidence to flat cell indices (each index at most once per call), then clamp."""
        flat = self.logodds.reshape(-1)
        seen = self.seen.reshape(-1)
        if free.size:
            flat[free] += free_w
            seen[free] = True
        if occupied.size:
            flat[occupied] += occ_w
            seen[occupied] = True
        touched = np.concatenate([free, occupied])
        if touched.size:
            flat[touched] = np.clip(flat[touched], self.config.l_min, self.config.l_max)
        self.updates += 1

    @staticmethod
    def _sensor_origins(
        pose: npt.ArrayLike, spec: RangeSensorSpec
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """World x, y and boresight heading of each sensor of a ring at `pose`."""
        x, y, th = (float(v) for v in np.asarray(pose, dtype=np.float64)[:3])
        yaw = np.asarray(spec.yaw, dtype=np.float64)
        mx = spec.mount_radius * np.cos(yaw)
        my = spec.mount_radius * np.sin(yaw)
        c, s = math.cos(th), math.sin(th)
        return x + c * mx - s * my, y + s * mx + c * my, th + yaw

    def _no_echo_range(self, max_range: float, model: SensorModel) -> float | None:
        if model.no_echo == "ignore":
            return None
        reach = max_range - self.config.no_echo_margin
        return reach if reach > 0 else None

    # --- updates -----------------------------------------------------------------------------
    def update_ranges(
        self,
        pose: npt.ArrayLike,
        spec: RangeSensorSpec,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        model: SensorModel | None = None,
        use: npt.ArrayLike | None = None,
    ) -> None:
        """One reading of a sonar or IR ring (ranges from each sensor's mount, in spec order).

        The sensor geometry (yaw, mount radius, cone) comes from the robot description;
        cone > 0 uses the cone model, cone = 0 the ray model. `use` (bool per sensor) limits
        the update to some beams (default: all).
        """
        r = np.asarray(ranges, dtype=np.float64)
        ok = (
            np.asarray(valid, dtype=bool)
            & np.isfinite(r)
            & (r < spec.max_range)
            & (r >= spec.min_range)
        )
        selected = np.ones(spec.count, dtype=bool) if use is None else np.asarray(use, dtype=bool)
        ox, oy, heading = self._sensor_origins(pose, spec)
        if spec.cone > 0:
            mdl = model or self.config.sonar
            for i in np.flatnonzero(selected):  # a handful of sensors; the cells are vectorised
                if ok[i]:
                    self._cone(ox[i], oy[i], heading[i], spec.cone, float(r[i]), True, mdl)
                else:
                    reach = self._no_echo_range(spec.max_range, mdl)
                    if reach is not None:
                        self._cone(ox[i], oy[i], heading[i], spec.cone, reach, False, mdl)
        else:
            mdl = model or self.config.ir
            reach = self._no_echo_range(spec.max_range, mdl)
            rays = selected & (ok | (reach is not None))
            dist = np.where(ok, r, reach if reach is not None else 0.0)
            self._rays(ox[rays], oy[rays], heading[rays], dist[rays], ok[rays], mdl)

    def update_ray_readings(
        self,
        poses: npt.ArrayLike,
        spec: RangeSensorSpec,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        use: npt.ArrayLike,
        model: SensorModel | None = None,
    ) -> None:
        """Many readings of a ray ring (IR: cone 0) at once: poses (N, 3), ranges, valid and use
        (N, count). Each cell is updated at most once for the lot (one multiscan, one piece
        of evidence), where `update_ranges` would count it once per reading."""
        if spec.cone > 0:
            raise ValueError("update_ray_readings is for ray sensors (cone 0)")
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(ranges, dtype=np.float64).reshape(len(p), spec.count)
        ok = (np.asarray(valid, dtype=bool).reshape(r.shape) & np.isfinite(r)
              & (r < spec.max_range) & (r >= spec.min_range))
        mdl = model or self.config.ir
        reach = self._no_echo_range(spec.max_range, mdl)
        rays = np.asarray(use, dtype=bool).reshape(r.shape) & (ok | (reach is not None))
        yaw = np.asarray(spec.yaw, dtype=np.float64)[None, :]
        c, s = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
        mx, my = spec.mount_radius * np.cos(yaw), spec.mount_radius * np.sin(yaw)
        ox = p[:, 0:1] + c * mx - s * my
        oy = p[:, 1:2] + s * mx + c * my
        heading = np.broadcast_to(p[:, 2:3] + yaw, r.shape)
        dist = np.where(ok, r, reach if reach is not None else 0.0)
        self._rays(ox[rays], oy[rays], heading[rays], dist[rays], ok[rays], mdl)

    def update_scan(
        self,
        pose: npt.ArrayLike,
        angles: npt.ArrayLike,
        ranges: npt.ArrayLike,
        range_min: float,
        range_max: float,
        model: SensorModel | None = None,
    ) -> None:
        """A planar laser scan from the robot centre; angles in base_link.

        REP-117: +inf (or ≥ range_max) is no return, -inf (or < range_min) too close to tell:
        ignored, like NaN.
        """
        p = np.asarray(pose, dtype=np.float64)
        a = np.asarray(angles, dtype=np.float64)
        r = np.asarray(ranges, dtype=np.float64)
        mdl = model or self.config.lidar
        hit = np.isfinite(r) & (r >= range_min) & (r < range_max)
        reach = self._no_echo_range(range_max, mdl)
        no_return = (r == np.inf) | (np.isfinite(r) & (r >= range_max))
        use = hit | (no_return & (reach is not None))
        dist = np.where(hit, r, reach if reach is not None else 0.0)
        n = int(use.sum())
        self._rays(
            np.full(n, p[0]),
            np.full(n, p[1]),
            p[2] + a[use],
            dist[use],
            hit[use],
            mdl,
        )

    def clear_footprint(self, pose: npt.ArrayLike, radius: float) -> None:
        """The robot stands here: the cells under its footprint are free."""
        p = np.asarray(pose, dtype=np.float64)
        idx = self._disc(float(p[0]), float(p[1]), radius)
        self._apply(idx, np.zeros(0, dtype=np.intp), self.config.footprint_l_free, 0.0)

    def _window(
        self, x0: float, y0: float, x1: float, y1: float
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """World centres and flat indices of the cells whose centres lie in a world box."""
        g = self._geometry
        xs = np.array([x0, x1, x0, x1])
        ys = np.array([y0, y0, y1, y1])
        r, c = g.world_to_cell(xs, ys)
        r_lo, r_hi = max(int(r.min()), 0), min(int(r.max()) + 1, g.rows)
        c_lo, c_hi = max(int(c.min()), 0), min(int(c.max()) + 1, g.cols)
        if r_lo >= r_hi or c_lo >= c_hi:
            empty = np.zeros(0)
            return empty, empty, np.zeros(0, dtype=np.intp)
        rr, cc = np.mgrid[r_lo:r_hi, c_lo:c_hi]
        cx, cy = g.cell_to_world(rr, cc)
        return cx.ravel(), cy.ravel(), (rr * g.cols + cc).ravel()

    def _disc(self, x: float, y: float, radius: float) -> IntArray:
        cx, cy, idx = self._window(x - radius, y - radius, x + radius, y + radius)
        return idx[np.hypot(cx - x, cy - y) <= radius]

    def _cone(
        self,
        x: float,
        y: float,
        heading: float,
        cone: float,
        rng: float,
        echo: bool,
        model: SensorModel,
    ) -> None:
        """Cone model: free before the range, occupied arc at it (only with an echo)."""
        half_band = 0.5 * max(model.hit_thickness, self.config.resolution)
        reach = rng + (half_band if echo else 0.0)
        # Window: the bounding box of the sector (apex + sampled arc), one cell of slack.
        arc = heading + np.linspace(-0.5 * cone, 0.5 * cone, 9 if cone < 0.5 * math.pi else 33)
        bx = np.concatenate(([x], x + reach * np.cos(arc)))
        by = np.concatenate(([y], y + reach * np.sin(arc)))
        pad = self.config.resolution
        cx, cy, idx = self._window(bx.min() - pad, by.min() - pad, bx.max() + pad, by.max() + pad)
        d = np.hypot(cx - x, cy - y)
        off = np.abs(wrap_angle(np.arctan2(cy - y, cx - x) - heading))
        # The cells a cone of a few degrees actually covers near its apex are narrower than a
        # cell: widen the angular test by half a cell so the apex region is not skipped.
        in_cone = off <= 0.5 * cone + np.arctan2(0.5 * self.config.resolution, np.maximum(d, 1e-9))
        weight = np.exp(-0.5 * (off / (0.25 * cone)) ** 2)
        free = in_cone & (d < (rng - half_band if echo else rng)) & ~self._shadowed(idx, cx, cy, x, y, heading, cone, d)
        occ = in_cone & (np.abs(d - rng) <= half_band) if echo else np.zeros_like(free)
        self._apply(idx[free], idx[occ], model.l_free * weight[free], model.l_occ * weight[occ])

    SHADOW_BINS = 15  # angular bins across a cone for the occlusion test
    SHADOW_LOGODDS = 1.5  # a cell this sure to be occupied (p ≈ 0.8: an IR hit, or sonar echoes that agree) hides what lies behind it

    def _shadowed(self, idx: IntArray, cx: FloatArray, cy: FloatArray, x: float, y: float, heading: float,
                  cone: float, d: FloatArray) -> npt.NDArray[np.bool_]:
        """Cells of a cone at or behind a cell already believed occupied, seen from the apex.

        An HC-SR04 hears nothing from a surface met at a steep angle, so its echo can come from
        past a nearer wall: the cone's free space must not run through (and erase) an obstacle
        the map already holds, from IR, lidar or earlier echoes met square on.
        """
        occupied = self.logodds.reshape(-1)[idx] > self.SHADOW_LOGODDS
        if not occupied.any():
            return np.zeros(d.shape, dtype=bool)
        signed = wrap_angle(np.arctan2(cy - y, cx - x) - heading)
        bins = np.clip(((signed / cone + 0.5) * self.SHADOW_BINS).astype(np.intp), 0, self.SHADOW_BINS - 1)
        nearest = np.full(self.SHADOW_BINS, np.inf)
        np.minimum.at(nearest, bins[occupied], d[occupied])
        return d >= nearest[bins] - 0.5 * self.config.resolution

    def _rays(
        self,
        x: FloatArray,
        y: FloatArray,
        heading: FloatArray,
        dist: FloatArray,
        hit: npt.NDArray[np.bool_],
        model: SensorModel,
    ) -> None:
        """Ray model for many rays at once: samples ≤ half a cell apart up to each range."""
        if x.size == 0:
            return
        step = 0.5 * self.config.resolution
        n = np.maximum(np.ceil(dist / step).astype(np.intp), 1)
        owner = np.repeat(np.arange(x.size), n)
        starts = np.concatenate(([0], np.cumsum(n)[:-1]))
        s = (np.arange(int(n.sum())) - starts[owner]) * step
        cos_h, sin_h = np.cos(heading), np.sin(heading)
        px = x[owner] + s * cos_h[owner]
        py = y[owner] + s * sin_h[owner]
        ex = x[hit] + dist[hit] * cos_h[hit]
        ey = y[hit] + dist[hit] * sin_h[hit]
        occ_idx = self._flat(ex, ey)
        if model.hit_thickness > 0:  # thicker hits: a second sample half a band deeper
            deeper = dist[hit] + 0.5 * model.hit_thickness
            extra = self._flat(x[hit] + deeper * cos_h[hit], y[hit] + deeper * sin_h[hit])
            occ_idx = np.concatenate([occ_idx, extra])
        # Deduplicate through a cell mask (cheaper than sorting ~10^5 samples); hits win over free.
        mark = np.zeros(self.logodds.size, dtype=np.int8)
        mark[self._flat(px, py)] = 1
        mark[occ_idx] = 2
        self._apply(np.flatnonzero(mark == 1), np.flatnonzero(mark == 2), model.l_free, model.l_occ)

    # --- output --------------------------------------------------------------------------------
    def probability(self) -> FloatArray:
        return 1.0 / (1.0 + np.exp(-self.logodds))

    def to_gridmap(self) -> GridMap:
        """The map as ROS occupancy: -1 where never observed, else round(100 · p)."""
        data = np.where(self.seen, np.rint(100.0 * self.probability()), UNKNOWN).astype(np.int8)
        g = self._geometry
        return GridMap(data, g.resolution, g.origin)

    def reset(self) -> None:
        self.logodds[...] = 0.0
        self.seen[...] = False
        self.updates = 0
