"""ROS map_server maps (YAML + image) as world obstacles: occupied cells merged into boxes.

Reading the map is `omnizen.stack.core.mapio.load_map`'s job; this module only turns its occupied
cells into a few boxes so the MuJoCo model stays small.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from omnizen.sim.shapes import DEFAULT_HEIGHT, Box
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import load_map


def merge_cells(occupied: npt.NDArray[np.bool_]) -> list[tuple[int, int, int, int]]:
    """Cover the True cells with few axis-aligned rectangles (row0, col0, rows, cols).

    Each row is split into runs of True cells; a run spanning the same columns as one in the
    previous row extends that rectangle upward. Exact cover, no overlap.
    """
    occ = np.asarray(occupied, dtype=bool)
    done: list[tuple[int, int, int, int]] = []
    open_: dict[tuple[int, int], int] = {}  # (col0, cols) -> row0
    for r in range(occ.shape[0] + 1):
        runs: set[tuple[int, int]] = set()
        if r < occ.shape[0]:
            padded = np.concatenate([[False], occ[r], [False]]).astype(np.int8)
            edges = np.flatnonzero(np.diff(padded))
            runs = {(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)}
        for key in [k for k in open_ if k not in runs]:
            row0 = open_.pop(key)
            done.append((row0, key[0], r - row0, key[1]))
        for key in runs:
            open_.setdefault(key, r)
    return sorted(done)


def grid_boxes(grid: GridMap, height: float = DEFAULT_HEIGHT) -> list[Box]:
    """A grid's occupied cells as a few world boxes (the grid origin's yaw is honoured)."""
    ox, oy, yaw = grid.origin
    c, s = math.cos(yaw), math.sin(yaw)
    res = grid.resolution
    boxes = []
    for row0, col0, rows, cols in merge_cells(grid.occupied_mask()):
        lx, ly = (col0 + 0.5 * cols) * res, (row0 + 0.5 * rows) * res
        boxes.append(Box((ox + c * lx - s * ly, oy + s * lx + c * ly), (cols * res, rows * res), yaw, height))
    return boxes


def map_boxes(yaml_path: str | Path, height: float = DEFAULT_HEIGHT) -> list[Box]:
    """Load a map_server map and return its occupied cells as boxes."""
    return grid_boxes(load_map(yaml_path), height)
