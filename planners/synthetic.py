"""Seeded synthetic occupancy maps for planner tests and benchmarks.

Until the simulator's world/maze generators are the common source of maps, these give
reproducible obstacle fields: a walled rectangle with random boxes and discs.
"""

from __future__ import annotations

import numpy as np

from omnizen.stack.core.gridmap import GridMap


def walled_box(width: float, height: float, resolution: float, wall: float = 0.1) -> GridMap:
    """An empty rectangle (free inside) with a wall of thickness `wall` on every side."""
    grid = GridMap.filled(width, height, resolution, value=0)
    k = max(int(round(wall / resolution)), 1)
    grid.data[:k, :] = 100
    grid.data[-k:, :] = 100
    grid.data[:, :k] = 100
    grid.data[:, -k:] = 100
    return grid


def add_box(grid: GridMap, x0: float, y0: float, x1: float, y1: float, value: int = 100) -> None:
    """Fill the axis-aligned world box [x0, x1] × [y0, y1] (origin yaw 0) with `value`."""
    xs, ys = grid.cell_centres()
    inside = (xs >= min(x0, x1)) & (xs <= max(x0, x1)) & (ys >= min(y0, y1)) & (ys <= max(y0, y1))
    grid.data[inside] = value


def add_disc(grid: GridMap, cx: float, cy: float, radius: float, value: int = 100) -> None:
    xs, ys = grid.cell_centres()
    grid.data[np.hypot(xs - cx, ys - cy) <= radius] = value


def random_obstacle_map(
    seed: int,
    width: float = 10.0,
    height: float = 10.0,
    resolution: float = 0.05,
    obstacles: int = 14,
    keep_clear: tuple[tuple[float, float], ...] = ((1.0, 1.0), (9.0, 9.0)),
    clear_radius: float = 0.7,
) -> GridMap:
    """A walled room with `obstacles` random boxes and discs, none within clear_radius of the
    `keep_clear` points (default: the corners used as start and goal)."""
    rng = np.random.default_rng(seed)
    grid = walled_box(width, height, resolution)
    xs, ys = grid.cell_centres()
    keep = np.zeros(grid.data.shape, dtype=bool)
    for px, py in keep_clear:
        keep |= np.hypot(xs - px, ys - py) <= clear_radius
    for _ in range(obstacles):
        cx, cy = rng.uniform(0.5, width - 0.5), rng.uniform(0.5, height - 0.5)
        if rng.random() < 0.5:
            w, h = rng.uniform(0.3, 2.5), rng.uniform(0.2, 0.6)
            if rng.random() < 0.5:
                w, h = h, w
            shape = (np.abs(xs - cx) <= w / 2) & (np.abs(ys - cy) <= h / 2)
        else:
            shape = np.hypot(xs - cx, ys - cy) <= rng.uniform(0.2, 0.6)
        grid.data[shape & ~keep] = 100
    return grid
