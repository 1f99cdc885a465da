"""The traversable grid as a sparse graph, for one-to-all shortest path costs (scipy Dijkstra).

Same connectivity as A*: 8 neighbours, steps of 1 and √2 cells, no diagonal step between two
blocked orthogonal neighbours. Built with numpy (no per-cell loops); Dijkstra runs in C.
Frontier exploration uses it to cost every candidate target with one search.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))


def grid_graph(traversable: BoolArray) -> csr_matrix:
    """Symmetric sparse adjacency (edge weight in cells) between traversable cells."""
    rows, cols = traversable.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    src: list[npt.NDArray[np.intp]] = []
    dst: list[npt.NDArray[np.intp]] = []
    weight: list[FloatArray] = []
    for dr, dc, w in _STEPS:
        r0, r1 = 0, rows - dr
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = traversable[r0:r1, c0:c1]
        b = traversable[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        ok = a & b
        if dr and dc:  # diagonal: both orthogonal neighbours must be free too
            ok &= traversable[r0 + dr : r1 + dr, c0:c1] & traversable[r0:r1, c0 + dc : c1 + dc]
        i = index[r0:r1, c0:c1][ok]
        j = index[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok]
        src += [i, j]
        dst += [j, i]
        weight += [np.full(i.size, w), np.full(i.size, w)]
    n = rows * cols
    if not src:
        return csr_matrix((n, n))
    return csr_matrix(
        (np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)
    )


def cost_to_come(
    traversable: BoolArray, start: tuple[int, int], resolution: float = 1.0
) -> FloatArray:
    """Shortest 8-connected path length (m) from `start` (row, col) to every cell; inf if none."""
    rows, cols = traversable.shape
    out = np.full((rows, cols), np.inf)
    r, c = start
    if not (0 <= r < rows and 0 <= c < cols and traversable[r, c]):
        return out
    dist = dijkstra(grid_graph(traversable), directed=False, indices=r * cols + c)
    return np.asarray(dist, dtype=np.float64).reshape(rows, cols) * resolution
