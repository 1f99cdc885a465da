"""Occupancy grids are deflated only when their cells come in runs (maps), never noise."""

from __future__ import annotations

import msgpack
import numpy as np

from omnizen.stack import msgs


def body(grid: msgs.OccupancyGrid) -> dict:
    return msgpack.unpackb(grid.encode())


def test_map_like_grid_is_compressed_and_round_trips() -> None:
    cells = np.full((200, 200), -1, np.int8)
    cells[20:180, 20:180] = 0
    cells[100, 20:140] = 100
    grid = msgs.OccupancyGrid(data=cells)
    packed = body(grid)["data"]
    assert packed.get("z") is True and len(packed["b"]) < 2000
    assert np.array_equal(msgs.OccupancyGrid.decode(grid.encode()).data, cells)


def test_noise_like_grid_travels_raw_and_round_trips() -> None:
    cells = np.random.default_rng(3).integers(-1, 101, (200, 200)).astype(np.int8)
    grid = msgs.OccupancyGrid(data=cells)
    packed = body(grid)["data"]
    assert "z" not in packed and len(packed["b"]) == cells.size
    assert np.array_equal(msgs.OccupancyGrid.decode(grid.encode()).data, cells)


def test_tiny_and_empty_grids_round_trip() -> None:
    for cells in (np.zeros((0, 0), np.int8), np.array([[5]], np.int8), np.array([[0, 100]], np.int8)):
        back = msgs.OccupancyGrid.decode(msgs.OccupancyGrid(data=cells).encode())
        assert np.array_equal(back.data, cells)
