"""A* on the inflated grid: 8-connected, octile heuristic, no corner cutting.

The grid search runs on `ClearanceMap.traversable`. A diagonal step is allowed only when both
orthogonal neighbours are traversable, which keeps every step inside cells whose corners are
valid, so the resulting polyline passes the continuous motion check (see clearance.py).
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

SQRT2 = math.sqrt(2.0)


def astar_grid(
    traversable: BoolArray, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]] | None:
    """Shortest 8-connected cell path (row, col) from start to goal, both included; None if none.

    Step costs are 1 and √2 (cell units); the octile heuristic is admissible and consistent, so
    the path is optimal on this graph.
    """
    rows, cols = traversable.shape
    if not (
        0 <= start[0] < rows
        and 0 <= start[1] < cols
        and 0 <= goal[0] < rows
        and 0 <= goal[1] < cols
    ):
        return None
    if not (traversable[start] and traversable[goal]):
        return None
    # Flat indices on a grid padded with one blocked ring: neighbours need no bounds checks.
    w = cols + 2
    free = np.pad(traversable, 1, constant_values=False).ravel().tolist()
    s = (start[0] + 1) * w + start[1] + 1
    g = (goal[0] + 1) * w + goal[1] + 1
    gr, gc = divmod(g, w)
    orth = (1, -1, w, -w)
    # diagonal offset -> the two orthogonal offsets it must not cut between
    diag = ((w + 1, w, 1), (w - 1, w, -1), (-w + 1, -w, 1), (-w - 1, -w, -1))

    cost = {s: 0.0}
    parent = {s: s}
    closed = set()
    r0, c0 = divmod(s, w)
    dr, dc = abs(r0 - gr), abs(c0 - gc)
    heap = [(max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc), 0.0, s)]
    push, pop = heapq.heappush, heapq.heappop
    while heap:
        _, g_here, cur = pop(heap)
        if cur in closed:
            continue
        if cur == g:
            break
        closed.add(cur)
        candidates = [(cur + o, 1.0) for o in orth if free[cur + o]]
        candidates += [
            (cur + d, SQRT2)
            for d, a, b in diag
            if free[cur + d] and free[cur + a] and free[cur + b]
        ]
        for nxt, step in candidates:
            if nxt in closed:
                continue
            new_cost = g_here + step
            if new_cost < cost.get(nxt, math.inf):
                cost[nxt] = new_cost
                parent[nxt] = cur
                nr, nc = divmod(nxt, w)
                dr, dc = abs(nr - gr), abs(nc - gc)
                push(heap, (new_cost + max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc), new_cost, nxt))
    else:
        return None
    path = [g]
    while path[-1] != s:
        path.append(parent[path[-1]])
    path.reverse()
    return [(p // w - 1, p % w - 1) for p in path]


def compress_collinear(cells: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """Drop the cells of a grid path where the step direction does not change."""
    c = np.asarray(cells, dtype=np.intp)
    if len(c) <= 2:
        return c
    step = np.diff(c, axis=0)
    turn = np.any(step[1:] != step[:-1], axis=1)
    keep = np.concatenate(([True], turn, [True]))
    return c[keep]
