"""Range-sensor likelihoods on an occupancy grid: the likelihood-field model (pure core).

`LikelihoodField` precomputes, once per map, the distance from every cell to the nearest
obstacle (scipy's Euclidean distance transform). A beam that reports an echo at range z is
then scored by where its end point lands: p = z_hit · exp(-d² / 2σ²) + z_rand, with d the
field's distance at the end point (Thrun, Burgard & Fox, *Probabilistic Robotics*, §6.4).

Two extensions for the robot's sensors:
- A cone (sonar): the echo comes from the nearest obstacle anywhere in the cone, so the end
  point is tried on `cone_rays` rays across the cone and the best one counts.
- No echo (sonar/IR "valid = False", lidar +inf): the plain model ignores such beams, which
  throws away "nothing within max range here", very informative for a 0.8 m IR ranger. With
  `no_echo = "clear"` the beam is walked in `no_echo_step` steps up to max range; a pose that
  would have put an obstacle in the beam scores `p_no_echo_blocked` (a dropout is still
  possible), a clear one scores 1.

Everything is vectorised over particles × beams × cone rays (× steps), no Python loops.
Beams are not independent (the map is imperfect, neighbouring beams see the same wall), so
each beam's log-likelihood is scaled by `weight` < 1 where many beams are used (lidar).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from scipy.ndimage import distance_transform_edt

from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError

BoolArray = npt.NDArray[np.bool_]
NO_ECHO_MODES = ("clear", "ignore")


@dataclass(frozen=True)
class BeamModel:
    """Likelihood-field parameters of one kind of range sensor."""

    sigma: float = 0.05  # m, std of an end point's distance to the obstacle it hit
    sigma_rel: float = 0.0  # extra std per metre of range (sonar/IR noise grows with range)
    z_hit: float = 0.9
    z_rand: float = 0.1  # floor: a reading the map cannot explain (people, glare, map error)
    weight: float = 1.0  # exponent on each beam's likelihood
    cone_rays: int = 1  # rays tried across the cone; the best end point counts
    no_echo: str = "clear"  # "clear": no echo means the beam path is free; "ignore"
    no_echo_step: float = 0.1  # m, step of the free-path walk
    p_no_echo_blocked: float = 0.3  # likelihood of no echo although the map has an obstacle

    def __post_init__(self) -> None:
        if not (self.sigma > 0 and self.sigma_rel >= 0):
            raise ConfigError(f"beam model: sigma must be > 0 and sigma_rel >= 0, got {self}")
        if not (self.z_hit >= 0 and self.z_rand > 0 and self.weight > 0):
            raise ConfigError(f"beam model: need z_hit >= 0, z_rand > 0, weight > 0, got {self}")
        if self.cone_rays < 1:
            raise ConfigError(f"beam model: cone_rays must be >= 1, got {self.cone_rays}")
        if self.no_echo not in NO_ECHO_MODES:
            raise ConfigError(
                f"beam model: no_echo must be one of {NO_ECHO_MODES}, got {self.no_echo!r}"
            )
        if not (self.no_echo_step > 0 and 0 < self.p_no_echo_blocked <= 1):
            raise ConfigError("beam model: need no_echo_step > 0 and 0 < p_no_echo_blocked <= 1")


@dataclass(frozen=True)
class Beams:
    """One reading of a set of range beams, placed in base_link.

    `hit[i]`: beam i saw an echo at `ranges[i]`; `no_echo[i]`: it saw nothing up to
    `max_range`. A beam with neither flag (out-of-range junk) is not used.
    """

    origin: FloatArray  # (B, 2) beam start in base_link, m
    yaw: FloatArray  # (B,) boresight in base_link, rad
    ranges: FloatArray  # (B,) m
    hit: BoolArray  # (B,)
    no_echo: BoolArray  # (B,)
    max_range: float
    cone: float  # full cone angle, rad (0: a thin beam)
    model: BeamModel

    @property
    def used(self) -> int:
        """How many beams carry information under the model."""
        n = int(self.hit.sum())
        return n + int(self.no_echo.sum()) if self.model.no_echo == "clear" else n

    def moved(self, delta: npt.ArrayLike) -> Beams:
        """The same beams seen from a body frame `delta` (x, y, θ) away from the one they
        were taken in: a reading stamped a little before or after the update, re-placed by
        the odometry between the two instants."""
        d = np.asarray(delta, dtype=np.float64).reshape(3)
        c, s = math.cos(d[2]), math.sin(d[2])
        origin = self.origin @ np.array([[c, s], [-s, c]]) + d[:2]
        return replace(self, origin=origin, yaw=self.yaw + d[2])

    @classmethod
    def concat(cls, parts: list[Beams]) -> Beams:
        """One set of the beams of several readings of one sensor kind (same model, cone and
        max range), each already placed in the same body frame (`moved`)."""
        if not parts:
            raise ValueError("Beams.concat: nothing to join")
        first = parts[0]
        return cls(
            np.concatenate([b.origin for b in parts]),
            np.concatenate([b.yaw for b in parts]),
            np.concatenate([b.ranges for b in parts]),
            np.concatenate([b.hit for b in parts]),
            np.concatenate([b.no_echo for b in parts]),
            first.max_range,
            first.cone,
            first.model,
        )

    @classmethod
    def from_ring(
        cls,
        ranges: npt.ArrayLike,
        valid: npt.ArrayLike,
        yaw: npt.ArrayLike,
        mount_radius: float,
        min_range: float,
        max_range: float,
        cone: float,
        model: BeamModel,
    ) -> Beams:
        """A ring of sonar/IR sensors on the chassis edge (the `Ranges` message layout).

        A valid reading below min_range or at/above max_range carries no usable range and is
        dropped; an invalid one is "no echo".
        """
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        ok = np.asarray(valid, dtype=bool).reshape(-1)
        a = np.asarray(yaw, dtype=np.float64).reshape(-1)
        if not (len(r) == len(ok) == len(a)):
            raise ValueError("ranges, valid and yaw must have the same length")
        finite = np.isfinite(r)
        hit = ok & finite & (r >= min_range) & (r < max_range)
        origin = mount_radius * np.column_stack([np.cos(a), np.sin(a)])
        return cls(
            origin,
            a,
            np.where(finite, r, max_range),
            hit,
            ~ok,
            float(max_range),
            float(cone),
            model,
        )

    @classmethod
    def from_scan(
        cls,
        angle_min: float,
        angle_increment: float,
        ranges: npt.ArrayLike,
        range_min: float,
        range_max: float,
        model: BeamModel,
        max_beams: int | None = None,
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> Beams:
        """A planar laser scan (REP-117: +inf = no return), thinned to at most max_beams."""
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        idx = np.arange(len(r))
        if max_beams is not None and 0 < max_beams < len(r):
            idx = np.round(np.linspace(0, len(r), max_beams, endpoint=False)).astype(np.intp)
        r = r[idx]
        a = angle_min + angle_increment * idx
        finite = np.isfinite(r)
        hit = finite & (r >= range_min) & (r < range_max)
        no_echo = (r == np.inf) | (finite & (r >= range_max))
        o = np.broadcast_to(np.asarray(origin, dtype=np.float64), (len(r), 2)).copy()
        return cls(o, a, np.where(finite, r, range_max), hit, no_echo, float(range_max), 0.0, model)


def robot_beam_models(spec: RobotSpec) -> dict[str, BeamModel]:
    """Beam models for the robot's sensors: noise from the robot description plus ≈ 5 cm for
    the map's discretisation and the odometry between updates."""
    return {
        # weight 0.5: neighbouring readings of one wall are far from independent, and the
        # softer posterior keeps global localization from locking onto a look-alike place
        "sonar": BeamModel(sigma=0.05, sigma_rel=spec.sonar.noise_rel, cone_rays=3, weight=0.5),
        "ir": BeamModel(sigma=0.05, sigma_rel=spec.ir.noise_rel, weight=0.5),
        # 60 beams see the same walls: a low weight keeps the posterior from collapsing
        "scan": BeamModel(sigma=0.15, weight=0.3, no_echo="ignore"),
    }


class LikelihoodField:
    """Distance-to-nearest-obstacle lookup on a grid, and beam scoring against it."""

    def __init__(self, grid: GridMap, max_distance: float = 1.0, interpolate: bool = False) -> None:
        """`max_distance` (m) caps the field; points off the map read it too. `interpolate`:
        read the field bilinearly between cell centres instead of per cell (smooth in the
        pose, for a scan matcher that must place a scan to better than a cell)."""
        if not max_distance > 0:
            raise ConfigError(f"likelihood field: max_distance must be > 0, got {max_distance}")
        self.grid = grid
        self.max_distance = float(max_distance)
        occupied = grid.occupied_mask()
        res = grid.resolution
        if occupied.any():
            # Centre-to-centre distance, minus half a cell: the distance to the obstacle
            # cell's face rather than to its centre.
            d = distance_transform_edt(~occupied) * res - 0.5 * res
            d = np.clip(d, 0.0, max_distance)
        else:
            d = np.full(grid.data.shape, max_distance)
        self.distance: npt.NDArray[np.float32] = d.astype(np.float32)
        self.interpolate = interpolate
        self._free = grid.free_mask()

    def distance_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """Field value at world points (nearest cell, or bilinear); max_distance off the map."""
        if self.interpolate:
            return self._bilinear(x, y)
        r, c = self.grid.world_to_cell(x, y)
        inside = self.grid.in_bounds(r, c)
        rows, cols = self.distance.shape
        d = self.distance[np.clip(r, 0, rows - 1), np.clip(c, 0, cols - 1)]
        return np.where(inside, d, self.max_distance)

    def _bilinear(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        gc, gr = self.grid.world_to_grid(x, y)
        gc, gr = gc - 0.5, gr - 0.5  # cell centres at integer coordinates
        c0, r0 = np.floor(gc).astype(np.intp), np.floor(gr).astype(np.intp)
        fc, fr = gc - c0, gr - r0
        rows, cols = self.distance.shape
        inside = (r0 >= 0) & (r0 < rows - 1) & (c0 >= 0) & (c0 < cols - 1)
        r0, c0 = np.clip(r0, 0, rows - 2), np.clip(c0, 0, cols - 2)
        d = self.distance
        top = d[r0, c0] * (1 - fc) + d[r0, c0 + 1] * fc
        bottom = d[r0 + 1, c0] * (1 - fc) + d[r0 + 1, c0 + 1] * fc
        return np.where(inside, top * (1 - fr) + bottom * fr, self.max_distance)

    def free_cells(self, clearance: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """World (x, y) centres of known-free cells at least `clearance` from any obstacle."""
        mask = self._free & (self.distance >= min(clearance, self.max_distance))
        rows, cols = np.nonzero(mask)
        return self.grid.cell_to_world(rows, cols)

    def log_likelihood(
        self, poses: npt.ArrayLike, beams: Beams, sigma_scale: float = 1.0
    ) -> FloatArray:
        """Σ over beams of weight · log p(beam | pose), for poses (N, 3) in the map frame.

        `sigma_scale` widens every beam's σ (a flatter likelihood, for a filter still
        searching for the robot)."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(p))
        m = beams.model
        if m.cone_rays > 1 and beams.cone > 0:
            fan = np.linspace(-0.5 * beams.cone, 0.5 * beams.cone, m.cone_rays)
        else:
            fan = np.zeros(1)
        if beams.hit.any():
            ox, oy, ang = _beam_rays(p, beams.origin[beams.hit], beams.yaw[beams.hit], fan)
            r = beams.ranges[beams.hit]
            out += m.weight * self._score_hits(ox, oy, ang, r, beams, sigma_scale)
        if m.no_echo == "clear" and beams.no_echo.any():
            sel = beams.no_echo
            ox, oy, ang = _beam_rays(p, beams.origin[sel], beams.yaw[sel], fan)
            out += m.weight * self._score_no_echo(ox, oy, ang, beams)
        return out

    def _score_hits(
        self,
        ox: FloatArray,
        oy: FloatArray,
        ang: FloatArray,
        ranges: FloatArray,
        beams: Beams,
        sigma_scale: float,
    ) -> FloatArray:
        m = beams.model
        r = ranges[None, :, None]
        d = self.distance_at(ox + r * np.cos(ang), oy + r * np.sin(ang)).min(axis=2)  # (N, B)
        sigma = sigma_scale * np.hypot(m.sigma, m.sigma_rel * ranges)[None, :]
        like = m.z_hit * np.exp(-0.5 * np.square(d / sigma)) + m.z_rand
        return np.log(like).sum(axis=1)

    def _score_no_echo(
        self, ox: FloatArray, oy: FloatArray, ang: FloatArray, beams: Beams
    ) -> FloatArray:
        m = beams.model
        # Sample k covers [k, k+1)·step along the ray, so together they cover [0, max_range].
        n = max(1, math.ceil(beams.max_range / m.no_echo_step - 1e-9))
        s = np.minimum((np.arange(n) + 0.5) * m.no_echo_step, beams.max_range)[None, None, None, :]
        cx, sy = np.cos(ang)[..., None], np.sin(ang)[..., None]
        d = self.distance_at(ox[..., None] + s * cx, oy[..., None] + s * sy)  # (N, B, K, S)
        blocked = d.min(axis=(2, 3)) <= 0.5 * m.no_echo_step  # (N, B)
        return np.where(blocked, math.log(m.p_no_echo_blocked), 0.0).sum(axis=1)


def _beam_rays(
    poses: FloatArray, origin: FloatArray, yaw: FloatArray, fan: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """World ray starts (N, B, 1) and directions (N, B, K) of beams × fan offsets per pose."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    ox = poses[:, 0:1] + c * origin[None, :, 0] - s * origin[None, :, 1]
    oy = poses[:, 1:2] + s * origin[None, :, 0] + c * origin[None, :, 1]
    ang = poses[:, 2, None, None] + yaw[None, :, None] + fan[None, None, :]
    return ox[..., None], oy[..., None], ang
