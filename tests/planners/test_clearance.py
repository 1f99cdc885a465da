import numpy as np

from omnizen.planners.clearance import ClearanceMap, InflationConfig
from omnizen.planners.synthetic import add_box, random_obstacle_map, walled_box
from omnizen.stack.core.gridmap import GridMap

from .conftest import true_clearance


def test_clearance_is_conservative_and_tight():
    grid = random_obstacle_map(3)
    cmap = ClearanceMap(grid)
    rng = np.random.default_rng(1)
    pts = rng.uniform(0.2, 9.8, size=(4000, 2))
    est = cmap.clearance(pts[:, 0], pts[:, 1])
    exact = true_clearance(grid, pts)
    near = (exact > 0.2) & (exact < 1.0)  # around the inflation radius, where it matters
    assert near.sum() > 1000
    # never optimistic beyond interpolation error (mm), never more careful than res/sqrt(2)
    assert np.all(est[near] <= exact[near] + 2e-3)
    assert np.all(est[near] >= exact[near] - grid.resolution / np.sqrt(2))


def test_traversable_cells_respect_the_inflation_radius():
    grid = walled_box(4.0, 4.0, 0.05)
    add_box(grid, 1.9, 0.0, 2.1, 2.5)  # a wall from the bottom to y = 2.5
    cmap = ClearanceMap(grid, InflationConfig(robot_radius=0.25, safety_margin=0.05))
    xs, ys = grid.cell_centres()
    exact = true_clearance(grid, np.column_stack([xs.ravel(), ys.ravel()])).reshape(xs.shape)
    assert np.all(exact[cmap.traversable] >= 0.30 - 1e-9)
    # nearly everything with room to spare is traversable
    assert cmap.traversable[exact >= 0.30 + grid.resolution].all()


def test_segment_checks_catch_thin_walls_and_the_map_edge():
    grid = walled_box(4.0, 4.0, 0.05)
    add_box(grid, 2.0, 0.0, 2.04, 4.0)  # one-cell wall across the room
    cmap = ClearanceMap(grid, InflationConfig(robot_radius=0.1, safety_margin=0.0))
    assert cmap.motion_valid((0.5, 2.0), (1.5, 2.0))
    assert not cmap.motion_valid((0.5, 2.0), (3.5, 2.0))
    assert not cmap.is_valid_xy((-0.5, 2.0))
    ok = cmap.segments_valid(
        [[0.5, 1.0], [0.5, 1.0], [2.6, 3.0]], [[1.5, 3.0], [3.0, 1.0], [3.5, 3.5]]
    )
    assert ok.tolist() == [True, False, True]


def test_unknown_space_is_configurable():
    grid = walled_box(4.0, 4.0, 0.05)
    add_box(grid, 1.0, 1.0, 3.0, 3.0, value=-1)
    blocked = ClearanceMap(grid, InflationConfig(unknown_is_free=False))
    open_ = ClearanceMap(grid, InflationConfig(unknown_is_free=True))
    assert not blocked.is_valid_xy((2.0, 2.0))
    assert open_.is_valid_xy((2.0, 2.0))


def test_rotated_origin_keeps_obstacles_in_place():
    grid = GridMap(np.zeros((40, 40), dtype=np.int8), 0.05, origin=(1.0, 1.0, np.pi / 2))
    grid.data[20, 20] = 100
    x, y = grid.cell_to_world(20, 20)
    cmap = ClearanceMap(grid, InflationConfig(robot_radius=0.1, safety_margin=0.0))
    assert not cmap.is_valid_xy((float(x), float(y)))
    assert cmap.is_valid_xy((float(x) - 0.5, float(y) + 0.5))
