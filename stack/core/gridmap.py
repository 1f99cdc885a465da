"""The shared 2D occupancy grid: ROS `nav_msgs/OccupancyGrid` conventions in a numpy array.

`data[row, col]` is int8: -1 unknown, 0..100 occupancy probability in percent. Row 0 is the
lowest y (as in ROS, and unlike the image rows of a map_server PGM). `origin` = (x, y, yaw) is
the pose, in the map frame, of the outer (lower-left) corner of cell (0, 0); the grid's +col
axis points along that yaw. Cell (r, c) spans [c, c+1) × [r, r+1) in grid units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from omnizen.stack.runtime import msgs

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

UNKNOWN = -1
FREE = 0
OCCUPIED = 100
# Classification thresholds on the 0..100 value, the ones map_server/map_saver use for trinary maps.
OCCUPIED_THRESHOLD = 65
FREE_THRESHOLD = 25


@dataclass
class GridMap:
    """An occupancy grid with its placement in the map frame."""

    data: npt.NDArray[np.int8]
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str = field(default="map")

    def __post_init__(self) -> None:
        self.data = np.asarray(self.data, dtype=np.int8)
        if self.data.ndim != 2:
            raise ValueError(f"GridMap data must be 2-D, got shape {self.data.shape}")
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise ValueError(f"GridMap resolution must be positive, got {self.resolution}")
        if self.data.size and (self.data.min() < UNKNOWN or self.data.max() > OCCUPIED):
            raise ValueError("GridMap cells must be -1 (unknown) or 0..100")
        x, y, yaw = (float(v) for v in self.origin)
        self.origin = (x, y, yaw)

    # --- construction -------------------------------------------------------------------
    @classmethod
    def filled(
        cls,
        width_m: float,
        height_m: float,
        resolution: float,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        value: int = UNKNOWN,
    ) -> GridMap:
        """A grid covering width_m × height_m (rounded up to whole cells), every cell `value`."""
        cols = math.ceil(width_m / resolution - 1e-9)
        rows = math.ceil(height_m / resolution - 1e-9)
        return cls(np.full((rows, cols), value, dtype=np.int8), resolution, origin)

    @classmethod
    def from_occupancy(
        cls,
        occupied: npt.ArrayLike,
        resolution: float,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        unknown: npt.ArrayLike | None = None,
    ) -> GridMap:
        """A trinary grid from a boolean obstacle mask (row 0 = lowest y) and optional unknown mask."""
        occ = np.asarray(occupied, dtype=bool)
        data = np.where(occ, OCCUPIED, FREE).astype(np.int8)
        if unknown is not None:
            data[np.asarray(unknown, dtype=bool)] = UNKNOWN
        return cls(data, resolution, origin)

    @classmethod
    def from_msg(cls, msg: msgs.OccupancyGrid) -> GridMap:
        """From the `map` topic's message."""
        o = np.asarray(msg.origin, dtype=np.float64)
        return cls(
            np.asarray(msg.data, dtype=np.int8),
            float(msg.resolution),
            (o[0], o[1], o[2]),
            msg.header.frame or "map",
        )

    def to_msg(self) -> msgs.OccupancyGrid:
        """As the `map` topic's message (the header is filled in when it is published)."""
        msg = msgs.OccupancyGrid(
            resolution=self.resolution, origin=np.array(self.origin), data=self.data
        )
        msg.header.frame = self.frame
        return msg

    def copy(self) -> GridMap:
        return GridMap(self.data.copy(), self.resolution, self.origin, self.frame)

    # --- shape ----------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        return int(self.data.shape[0])

    @property
    def cols(self) -> int:
        return int(self.data.shape[1])

    @property
    def width(self) -> float:
        """Extent along the grid's column axis (m)."""
        return self.cols * self.resolution

    @property
    def height(self) -> float:
        """Extent along the grid's row axis (m)."""
        return self.rows * self.resolution

    # --- transforms (vectorised) ------------------------------------------------------------
    def world_to_grid(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Continuous grid coordinates (col, row) in cell units: cell (r, c) spans [c, c+1)×[r, r+1)."""
        ox, oy, yaw = self.origin
        dx = np.asarray(x, dtype=np.float64) - ox
        dy = np.asarray(y, dtype=np.float64) - oy
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        return dx / self.resolution, dy / self.resolution

    def world_to_cell(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[IntArray, IntArray]:
        """Integer cell indices (row, col) containing the points; may lie outside the grid."""
        gc, gr = self.world_to_grid(x, y)
        return np.floor(gr).astype(np.intp), np.floor(gc).astype(np.intp)

    def cell_to_world(
        self, row: npt.ArrayLike, col: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """World (x, y) of cell centres."""
        gc = (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        gr = (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        ox, oy, yaw = self.origin
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            gc, gr = c * gc - s * gr, s * gc + c * gr
        return gc + ox, gr + oy

    def in_bounds(self, row: npt.ArrayLike, col: npt.ArrayLike) -> BoolArray:
        r = np.asarray(row)
        c = np.asarray(col)
        return (r >= 0) & (r < self.rows) & (c >= 0) & (c < self.cols)

    def cell_centres(self) -> tuple[FloatArray, FloatArray]:
        """World (x, y) of every cell centre, each of shape (rows, cols)."""
        rr, cc = np.mgrid[0 : self.rows, 0 : self.cols]
        return self.cell_to_world(rr, cc)

    # --- classification --------------------------------------------------------------------
    def occupied_mask(self, threshold: int = OCCUPIED_THRESHOLD) -> BoolArray:
        """Cells at or above `threshold` percent."""
        return self.data >= threshold

    def free_mask(self, threshold: int = FREE_THRESHOLD) -> BoolArray:
        """Known cells at or below `threshold` percent."""
        return (self.data >= 0) & (self.data <= threshold)

    def unknown_mask(
        self, occupied: int = OCCUPIED_THRESHOLD, free: int = FREE_THRESHOLD
    ) -> BoolArray:
        """Cells that are neither free nor occupied (-1, or a value between the thresholds)."""
        return ~(self.occupied_mask(occupied) | self.free_mask(free))

    def value_at(
        self, x: npt.ArrayLike, y: npt.ArrayLike, outside: int = UNKNOWN
    ) -> npt.NDArray[np.int8]:
        """Cell values at world points; `outside` for points off the grid."""
        r, c = self.world_to_cell(x, y)
        inside = self.in_bounds(r, c)
        out = np.full(np.shape(r), outside, dtype=np.int8)
        out[inside] = self.data[r[inside], c[inside]]
        return out

    def same_geometry(self, other: GridMap) -> bool:
        """True when both grids have the same shape, resolution and origin."""
        return (
            self.data.shape == other.data.shape
            and self.resolution == other.resolution
            and self.origin == other.origin
        )
