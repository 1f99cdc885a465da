"""The static shapes a world is built of, shared by world files and map images."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

DEFAULT_HEIGHT = 0.3


@dataclass(frozen=True)
class Box:
    """An upright box: centre (x, y), full extents (sx, sy) along its own axes, yaw (rad)."""

    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float = 0.0
    height: float = DEFAULT_HEIGHT

    def corners(self) -> FloatArray:
        """The 4 footprint corners, counter-clockwise, shape (4, 2)."""
        hx, hy = 0.5 * self.size[0], 0.5 * self.size[1]
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)
