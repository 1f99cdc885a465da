"""The scenario's map score: how well a built map matches the world it was built in."""

from __future__ import annotations

import numpy as np

from omnizen.planners.clearance import ClearanceMap, InflationConfig
from omnizen.sim.world import load_world
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import load_robot
from omnizen.stack.evaluation.scenario import map_agreement


def world_map(world_name: str = "room") -> tuple[object, GridMap]:
    """The world, and its obstacles as a built map would hold them (two cells wider each way)."""
    world = load_world(world_name)
    truth = world.occupancy(0.05, pad=0.1)
    return world, GridMap.from_occupancy(truth.grid, truth.resolution, (*truth.origin, 0.0))


def test_the_world_itself_scores_full_marks() -> None:
    world, grid = world_map()
    scores = map_agreement(world, grid.to_msg())
    assert scores == {"free": 1.0, "free_strict": 1.0, "free_centre": 1.0, "false_obstacles": 0.0,
                      "walls": 1.0, "walls_strict": 1.0}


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


def test_a_false_obstacle_in_the_open_counts_against_the_space_the_robot_drives() -> None:
    world, grid = world_map()
    xs, ys = grid.cell_centres()
    blob = np.hypot(xs - world.start[0], ys - world.start[1]) < 0.15
    grid.data[blob] = 100
    scores = map_agreement(world, grid.to_msg())
    assert 0 < scores["false_obstacles"] < 0.05
    assert scores["free_centre"] == 1 - scores["false_obstacles"]
    assert scores["walls"] == 1.0  # the world's walls are all still there


def test_space_the_robot_cannot_reach_counts_only_for_free() -> None:
    # A map that knows nothing farther than the robot's radius from where its centre can
    # go: all the robot can drive through, not what lies under tables or in narrow gaps.
    world, grid = world_map()
    radius = load_robot().chassis_radius
    cmap = ClearanceMap(grid, InflationConfig(robot_radius=radius))
    drivable = cmap.cell_clearance >= radius + 0.05
    grid.data[(grid.data == 0) & ~drivable] = -1
    scores = map_agreement(world, grid.to_msg())
    assert scores["free_centre"] == 1.0
    assert scores["free"] < 0.9
