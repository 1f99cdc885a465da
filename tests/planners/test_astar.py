import math

import numpy as np

from omnizen.planners.astar import astar_grid, compress_collinear


def test_open_grid_path_has_octile_length():
    free = np.ones((30, 50), dtype=bool)
    cells = astar_grid(free, (2, 3), (20, 45))
    assert cells[0] == (2, 3) and cells[-1] == (20, 45)
    steps = np.diff(np.array(cells), axis=0)
    assert np.abs(steps).max() == 1
    length = np.hypot(steps[:, 0], steps[:, 1]).sum()
    assert math.isclose(length, 18 * math.sqrt(2) + 24, rel_tol=1e-9)


def test_goes_around_a_wall_without_cutting_corners():
    free = np.ones((20, 20), dtype=bool)
    free[0:15, 10] = False
    cells = np.array(astar_grid(free, (0, 0), (0, 19)))
    assert free[cells[:, 0], cells[:, 1]].all()
    assert cells[:, 0].max() >= 15  # had to pass above the wall
    for (r0, c0), (r1, c1) in zip(cells[:-1], cells[1:], strict=True):
        if r0 != r1 and c0 != c1:
            assert free[r0, c1] and free[r1, c0]


def test_enclosed_goal_has_no_path():
    free = np.ones((20, 20), dtype=bool)
    free[8:13, 8] = free[8:13, 12] = free[8, 8:13] = free[12, 8:13] = False
    assert astar_grid(free, (0, 0), (10, 10)) is None
    assert astar_grid(free, (0, 0), (8, 8)) is None  # goal in an obstacle


def test_compress_keeps_only_turns():
    cells = [(0, 0), (0, 1), (0, 2), (1, 3), (2, 4), (2, 5)]
    assert compress_collinear(cells).tolist() == [[0, 0], [0, 2], [2, 4], [2, 5]]
