"""Helpers shared by planner tests: an independent clearance measure to judge paths by."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from omnizen.stack.core.gridmap import GridMap


def densify(xy: np.ndarray, step: float) -> np.ndarray:
    pts = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(int(np.ceil(np.hypot(*(b - a)) / step)), 1)
        t = np.arange(1, n + 1)[:, None] / n
        pts.append(a + t * (b - a))
    return np.vstack(pts)


def true_clearance(grid: GridMap, points: np.ndarray) -> np.ndarray:
    """Exact distance from points to the nearest occupied cell *square* (or the map edge)."""
    rr, cc = np.nonzero(grid.occupied_mask())
    cx, cy = grid.cell_to_world(rr, cc)
    tree = cKDTree(np.column_stack([cx, cy]))
    _, idx = tree.query(points, k=min(16, len(cx)))
    centres = tree.data[idx]
    gap = np.maximum(np.abs(points[:, None, :] - centres) - grid.resolution / 2, 0.0)
    to_cells = np.hypot(gap[..., 0], gap[..., 1]).min(axis=1)
    ox, oy, _ = grid.origin
    to_edge = np.minimum.reduce(
        [
            points[:, 0] - ox,
            points[:, 1] - oy,
            ox + grid.width - points[:, 0],
            oy + grid.height - points[:, 1],
        ]
    )
    return np.minimum(to_cells, to_edge)


@pytest.fixture
def clearance_of():
    def measure(grid: GridMap, xy: np.ndarray) -> float:
        return float(
            true_clearance(grid, densify(np.asarray(xy, dtype=float), grid.resolution / 4)).min()
        )

    return measure
