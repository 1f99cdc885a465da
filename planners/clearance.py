"""The inflated map as a clearance (distance) field: the one collision model every planner uses.

A Euclidean distance transform of the obstacle cells gives, at each cell centre, the distance D to
the nearest obstacle cell centre. Between centres D is interpolated bilinearly. Cells are squares,
so the distance from a point to the nearest obstacle *square* is at least D - res/√2; that is
the clearance C(p) used here: conservative by up to res/√2 (0.2·res beside a straight wall),
and optimistic only by the bilinear interpolation error (≈ 1 mm at 0.2 m from an obstacle at
res = 5 cm; the safety margin covers it).
A point is valid when C(p) ≥ robot_radius + safety_margin (the inflation radius); a motion is
valid when C holds at samples spaced ≤ half a cell along it (vectorised over many segments).

Grid planners (A*) use `traversable`: cells whose centre is valid. Since C is bilinear, every
point of a cell square whose four corner centres are valid is valid too, so an 8-connected
path that never cuts a corner (both orthogonal neighbours of a diagonal step traversable) passes
the continuous motion check exactly.

The map border counts as an obstacle. Unknown cells are obstacles unless `unknown_is_free`
(exploration plans through unknown space; navigation on a finished map does not).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.ndimage import distance_transform_edt

from omnizen.stack.core.gridmap import FREE_THRESHOLD, OCCUPIED_THRESHOLD, GridMap
from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


# m: the preferred margin the planner and explore nodes use (off in InflationConfig itself)
NODE_PREFERRED_MARGIN = 0.15


@dataclass(frozen=True)
class InflationConfig:
    """How the map is turned into free space for the robot's centre."""

    robot_radius: float = 0.25
    safety_margin: float = param(0.05, "m of clearance beyond the robot radius that every path keeps")
    preferred_margin: float = param(
        0.0,
        "m of clearance beyond the robot radius kept where the map leaves room (Planner);"
        " <= safety_margin: off, paths hug the safety margin (the shortest ones)",
    )
    unknown_is_free: bool = param(False, "plan (and reach frontiers) through unknown cells")
    occupied_threshold: int = OCCUPIED_THRESHOLD
    free_threshold: int = FREE_THRESHOLD

    @property
    def inflation_radius(self) -> float:
        return self.robot_radius + self.safety_margin

    @property
    def preferred_radius(self) -> float | None:
        """Inflation radius of the preferred clearance, None when it is off."""
        if self.preferred_margin <= self.safety_margin:
            return None
        return self.robot_radius + self.preferred_margin


class ClearanceMap:
    """Distance-field view of a GridMap: clearance queries and point/motion validity."""

    def __init__(self, grid: GridMap, config: InflationConfig | None = None) -> None:
        self.grid = grid
        self.config = config or InflationConfig()
        self.resolution = grid.resolution
        self.inflation = self.config.inflation_radius
        obstacle = grid.occupied_mask(self.config.occupied_threshold)
        if not self.config.unknown_is_free:
            obstacle |= grid.unknown_mask(
                self.config.occupied_threshold, self.config.free_threshold
            )
        self.obstacle: BoolArray = obstacle
        # One ring of obstacle cells around the map: leaving the map is a collision.
        free_padded = np.pad(~obstacle, 1, constant_values=False)
        dist = distance_transform_edt(free_padded)
        self._dist_padded: FloatArray = np.asarray(dist, dtype=np.float64) * self.resolution
        self._shrink = self.resolution / math.sqrt(2.0)
        self.cell_clearance: FloatArray = self._dist_padded[1:-1, 1:-1] - self._shrink
        self.traversable: BoolArray = self.cell_clearance >= self.inflation

    def with_inflation(self, radius: float) -> ClearanceMap:
        """The same distance field with another inflation radius (m): no transform again."""
        other = copy.copy(self)
        other.inflation = radius
        other.traversable = self.cell_clearance >= radius
        return other

    # --- point queries -------------------------------------------------------------------
    def clearance(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """Conservative distance (m) from points to the nearest obstacle; ≤ 0 off the map."""
        gc, gr = self.grid.world_to_grid(x, y)
        # Padded cell (i, j) has its centre at grid coordinates (j - 0.5, i - 0.5).
        u = np.asarray(gc, dtype=np.float64) + 0.5
        v = np.asarray(gr, dtype=np.float64) + 0.5
        hi_r, hi_c = self._dist_padded.shape[0] - 1, self._dist_padded.shape[1] - 1
        inside = (u >= 0.5) & (u <= hi_c - 0.5) & (v >= 0.5) & (v <= hi_r - 0.5)
        u = np.clip(u, 0.0, hi_c - 1e-9)
        v = np.clip(v, 0.0, hi_r - 1e-9)
        j0 = np.floor(u).astype(np.intp)
        i0 = np.floor(v).astype(np.intp)
        tu = u - j0
        tv = v - i0
        d = self._dist_padded
        top = d[i0, j0] * (1.0 - tu) + d[i0, j0 + 1] * tu
        bottom = d[i0 + 1, j0] * (1.0 - tu) + d[i0 + 1, j0 + 1] * tu
        value = top * (1.0 - tv) + bottom * tv - self._shrink
        return np.where(inside, value, -self._shrink)

    def is_valid(self, x: npt.ArrayLike, y: npt.ArrayLike) -> BoolArray:
        """Points where the inflated robot fits."""
        return self.clearance(x, y) >= self.inflation

    def is_valid_xy(self, xy: npt.ArrayLike) -> bool:
        p = np.asarray(xy, dtype=np.float64)
        return bool(self.is_valid(p[0], p[1]))

    def on_traversable_cell(self, xy: npt.ArrayLike) -> bool:
        """Whether the point is valid and its cell is traversable (a grid search can start
        there). A valid point can sit in a cell whose centre is a little too close to an
        obstacle; grid planners then start from the nearest traversable cell instead."""
        p = np.asarray(xy, dtype=np.float64)
        r, c = self.grid.world_to_cell(p[0], p[1])
        inside = bool(self.grid.in_bounds(r, c))
        return inside and bool(self.traversable[int(r), int(c)]) and self.is_valid_xy(p)

    # --- motion queries ------------------------------------------------------------------
    def _segment_samples(
        self, p0: FloatArray, p1: FloatArray
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp]]:
        """Sample points along each segment, spaced ≤ res/2, with each segment's first index."""
        length = np.hypot(p1[:, 0] - p0[:, 0], p1[:, 1] - p0[:, 1])
        counts = np.maximum(np.ceil(length / (0.5 * self.resolution)).astype(np.intp), 1) + 1
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        owner = np.repeat(np.arange(len(counts)), counts)
        t = (np.arange(int(counts.sum())) - starts[owner]) / (counts[owner] - 1)
        x = p0[owner, 0] + (p1[owner, 0] - p0[owner, 0]) * t
        y = p0[owner, 1] + (p1[owner, 1] - p0[owner, 1]) * t
        return x, y, starts

    def segments_valid(self, p0: npt.ArrayLike, p1: npt.ArrayLike) -> BoolArray:
        """For N segments p0[i] → p1[i] (arrays (N, 2)), whether each is collision free."""
        a = np.atleast_2d(np.asarray(p0, dtype=np.float64))
        b = np.atleast_2d(np.asarray(p1, dtype=np.float64))
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        x, y, starts = self._segment_samples(a, b)
        ok = self.clearance(x, y) >= self.inflation
        return np.logical_and.reduceat(ok, starts)

    def segments_min_clearance(self, p0: npt.ArrayLike, p1: npt.ArrayLike) -> FloatArray:
        """For N segments, the smallest clearance (m) sampled along each."""
        a = np.atleast_2d(np.asarray(p0, dtype=np.float64))
        b = np.atleast_2d(np.asarray(p1, dtype=np.float64))
        if len(a) == 0:
            return np.zeros(0)
        x, y, starts = self._segment_samples(a, b)
        return np.minimum.reduceat(self.clearance(x, y), starts)

    def motion_valid(self, p0: npt.ArrayLike, p1: npt.ArrayLike) -> bool:
        return bool(self.segments_valid(p0, p1)[0])

    def path_valid(self, xy: npt.ArrayLike) -> bool:
        """Whether a polyline (N, 2) is collision free (a single point: that point)."""
        p = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        if len(p) == 0:
            return False
        if len(p) == 1:
            return self.is_valid_xy(p[0])
        return bool(self.segments_valid(p[:-1], p[1:]).all())

    def first_invalid_segment(self, xy: npt.ArrayLike) -> int | None:
        """Index of the first blocked segment of a polyline, None when all are free."""
        p = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        if len(p) < 2:
            return None if len(p) == 1 and self.is_valid_xy(p[0]) else 0
        bad = np.flatnonzero(~self.segments_valid(p[:-1], p[1:]))
        return int(bad[0]) if bad.size else None

    # --- helpers for planners --------------------------------------------------------------
    def nearest_traversable(self, xy: npt.ArrayLike, max_distance: float) -> FloatArray | None:
        """Centre of the traversable cell nearest `xy` within max_distance (m), or None."""
        p = np.asarray(xy, dtype=np.float64)
        r, c = self.grid.world_to_cell(p[0], p[1])
        reach = int(math.ceil(max_distance / self.resolution)) + 1
        r0, r1 = max(int(r) - reach, 0), min(int(r) + reach + 1, self.grid.rows)
        c0, c1 = max(int(c) - reach, 0), min(int(c) + reach + 1, self.grid.cols)
        if r0 >= r1 or c0 >= c1:
            return None
        rr, cc = np.nonzero(self.traversable[r0:r1, c0:c1])
        if rr.size == 0:
            return None
        cx, cy = self.grid.cell_to_world(rr + r0, cc + c0)
        d = np.hypot(cx - p[0], cy - p[1])
        k = int(np.argmin(d))
        if d[k] > max_distance:
            return None
        return np.array([cx[k], cy[k]])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Axis-aligned world bounds (xmin, ymin, xmax, ymax) of the grid."""
        corners_r = np.array([0, 0, self.grid.rows, self.grid.rows], dtype=np.float64) - 0.5
        corners_c = np.array([0, self.grid.cols, 0, self.grid.cols], dtype=np.float64) - 0.5
        x, y = self.grid.cell_to_world(corners_r, corners_c)
        return float(x.min()), float(y.min()), float(x.max()), float(y.max())


def wide_unknown(grid: GridMap, occupied: int, free: int, min_width: int) -> BoolArray:
    """Unknown cells, without the patches narrower than min_width cells (with min_width > 1)."""
    unknown = grid.unknown_mask(occupied, free)
    if min_width > 1:
        unknown = ndimage.binary_opening(
            unknown, structure=np.ones((min_width, min_width), dtype=bool)
        )
    return unknown


def despeckle(
    grid: GridMap,
    min_unknown_width: int = 3,
    occupied: int = OCCUPIED_THRESHOLD,
    free: int = FREE_THRESHOLD,
) -> GridMap:
    """A copy of `grid` where unknown patches narrower than min_unknown_width cells are free.

    Far from the robot, diverging rays leave unobserved cells between them; planning with
    unknown-as-obstacle would see that speckle as a wall. Only non-occupied cells change.
    """
    speckle = grid.unknown_mask(occupied, free) & ~wide_unknown(
        grid, occupied, free, min_unknown_width
    )
    out = grid.copy()
    out.data[speckle & ~grid.occupied_mask(occupied)] = 0
    return out
