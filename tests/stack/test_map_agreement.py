"""The scenario's map score: how well a built map matches the world it was built in."""

from __future__ import annotations

import numpy as np

from omnizen.sim.world import load_world
from omnizen.stack.gridmap import GridMap
from omnizen.stack.scenario import map_agreement


def world_map(world_name: str = "room") -> tuple[object, GridMap]:
    """The world, and its obstacles as a built map would hold them (two cells wider each way)."""
    world = load_world(world_name)
    truth = world.occupancy(0.05, pad=0.1)
    return world, GridMap.from_occupancy(truth.grid, truth.resolution, (*truth.origin, 0.0))


def test_the_world_itself_scores_full_marks() -> None:
    world, grid = world_map()
    scores = map_agreement(world, grid.to_msg())
    assert scores == {"free": 1.0, "free_strict": 1.0, "walls": 1.0, "walls_strict": 1.0}


def test_walls_a_cell_off_count_as_walls_but_not_strictly() -> None:
    world, grid = world_map()
    occupied = grid.data == 100
    shifted = np.zeros_like(occupied)
    shifted[:, 1:] = occupied[:, :-1]  # every obstacle one cell to +x
    off = GridMap.from_occupancy(shifted, grid.resolution, grid.origin)
    scores = map_agreement(world, off.to_msg())
    assert scores["walls"] == 1.0
    assert scores["walls_strict"] < 0.9  # faces seen end-on move off their cells


def test_an_unexplored_map_scores_nothing() -> None:
    world, grid = world_map()
    unknown = GridMap.filled(7.4, 5.4, 0.05, origin=grid.origin)
    assert all(v == 0.0 for v in map_agreement(world, unknown.to_msg()).values())
