import math

import numpy as np
import pytest

from omnizen.stack.core.gridmap import GridMap


def test_world_cell_round_trip_with_rotated_origin():
    grid = GridMap(np.zeros((30, 40), dtype=np.int8), 0.1, origin=(-1.5, 2.0, math.radians(30)))
    rows, cols = np.mgrid[0:30, 0:40]
    x, y = grid.cell_to_world(rows, cols)
    r, c = grid.world_to_cell(x, y)
    assert np.array_equal(r, rows) and np.array_equal(c, cols)


def test_row_zero_is_lowest_y_and_origin_is_the_outer_corner():
    grid = GridMap(np.zeros((10, 20), dtype=np.int8), 0.5, origin=(1.0, -2.0, 0.0))
    x, y = grid.cell_to_world(0, 0)
    assert (float(x), float(y)) == (1.25, -1.75)
    r, c = grid.world_to_cell([1.01, 1.01, 10.99], [-1.99, 2.99, -1.99])
    assert r.tolist() == [0, 9, 0] and c.tolist() == [0, 0, 19]
    assert not grid.in_bounds(*grid.world_to_cell(0.99, -1.0))


def test_classification_and_value_lookup():
    data = np.array([[-1, 0, 10], [50, 65, 100]], dtype=np.int8)
    grid = GridMap(data, 1.0)
    assert grid.occupied_mask().tolist() == [[False, False, False], [False, True, True]]
    assert grid.free_mask().tolist() == [[False, True, True], [False, False, False]]
    assert grid.unknown_mask().tolist() == [[True, False, False], [True, False, False]]
    assert grid.value_at([2.5, 5.0], [1.5, 0.5]).tolist() == [100, -1]


def test_rejects_bad_values():
    with pytest.raises(ValueError):
        GridMap(np.full((2, 2), 101, dtype=np.int16), 0.1)
    with pytest.raises(ValueError):
        GridMap(np.zeros((2, 2)), 0.0)
