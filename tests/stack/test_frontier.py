import math

import numpy as np

from omnizen.planners.clearance import InflationConfig, despeckle
from omnizen.planners.gridgraph import cost_to_come
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.behaviours.frontier import (
    FrontierConfig,
    FrontierExplorer,
    frontier_mask,
)
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.mapping.mapping import MapperConfig, OccupancyMapper

from .raycast import cast

INFLATION = InflationConfig(robot_radius=0.25, safety_margin=0.05)


def test_frontier_cells_are_free_cells_next_to_unknown():
    data = np.array(
        [
            [0, 0, 0, -1],
            [0, 100, 0, -1],
            [0, 0, 0, 50],
        ],
        dtype=np.int8,
    )
    mask = frontier_mask(GridMap(data, 1.0))
    assert mask.tolist() == [
        [False, False, True, False],
        [False, False, True, False],
        [False, False, True, False],
    ]


def test_cost_to_come_matches_octile_distance_on_an_open_grid():
    free = np.ones((20, 30), dtype=bool)
    cost = cost_to_come(free, (0, 0), resolution=0.1)
    assert math.isclose(cost[10, 25], 0.1 * (10 * math.sqrt(2) + 15), rel_tol=1e-9)
    free[5, :] = False
    assert np.isinf(cost_to_come(free, (0, 0))[10, 25])


def test_unknown_behind_walls_is_not_a_reachable_frontier():
    grid = walled_box(6.0, 6.0, 0.05)
    add_box(grid, 3.0, 3.0, 5.0, 5.0, value=100)
    add_box(grid, 3.5, 3.5, 4.5, 4.5, value=-1)  # unknown pocket sealed inside a block
    add_box(grid, 3.1, 3.1, 4.9, 4.9, value=0)  # ... with some free cells around it
    add_box(grid, 3.5, 3.5, 4.5, 4.5, value=-1)
    explorer = FrontierExplorer(FrontierConfig(inflation=INFLATION))
    step = explorer.step(grid, (1.0, 1.0))
    assert step.done and step.unreachable >= 1


def test_nearest_reachable_frontier_is_chosen_and_blacklisting_moves_on():
    grid = walled_box(8.0, 4.0, 0.05)
    add_box(grid, 6.5, 0.1, 7.9, 3.9, value=-1)  # unknown at the far end
    add_box(grid, 0.1, 0.1, 1.0, 3.9, value=-1)  # and nearer, at the start end
    explorer = FrontierExplorer(FrontierConfig(inflation=INFLATION))
    step = explorer.step(grid, (2.0, 2.0))
    assert not step.done and len(step.frontiers) == 2
    best = step.best
    assert best.target[0] < 2.0 and best.cost < 1.0
    assert best.target[0] > 1.0 + INFLATION.inflation_radius - 0.05  # stands off unknown space
    explorer.mark_failed(best)
    nxt = explorer.step(grid, (2.0, 2.0))
    assert len(nxt.frontiers) == 1 and nxt.best.target[0] > 5.0
    explorer.mark_failed(nxt.best)
    assert explorer.step(grid, (2.0, 2.0)).done


def _two_rooms() -> GridMap:
    truth = walled_box(10.0, 6.0, 0.05)
    add_box(truth, 4.9, 0.0, 5.1, 2.3)  # a dividing wall with a 1.4 m door
    add_box(truth, 4.9, 3.7, 5.1, 6.0)
    add_box(truth, 7.0, 1.5, 8.0, 2.5)  # a box in the second room
    return truth


def test_exploring_two_rooms_with_a_lidar_maps_the_reachable_space():
    truth = _two_rooms()
    mapper = OccupancyMapper(
        MapperConfig(width=10.0, height=6.0, resolution=0.05, origin=(0.0, 0.0, 0.0))
    )
    explorer = FrontierExplorer(FrontierConfig(inflation=INFLATION, arrived_tolerance=0.15))
    planner = Planner(PlannerConfig(algorithm="astar", inflation=INFLATION))
    angles = np.linspace(-math.pi, math.pi, 180, endpoint=False)
    pose = np.array([1.5, 3.0, 0.0])

    def sense(p):
        r = cast(truth, p[0], p[1], p[2] + angles, 4.0)
        mapper.update_scan(p, angles, r, 0.12, 4.0)
        mapper.clear_footprint(p, INFLATION.robot_radius)

    sense(pose)
    for _ in range(40):
        grid = mapper.to_gridmap()
        step = explorer.step(grid, pose[:2])
        if step.done:
            break
        planner.set_map(despeckle(grid))
        plan = planner.plan(pose, (*step.best.target, math.nan))
        if not plan.ok:
            explorer.mark_failed(step.best)
            continue
        for p in plan.poses[1:]:  # drive the path, sensing every 0.25 m
            seg = p[:2] - pose[:2]
            n = max(int(np.ceil(np.hypot(*seg) / 0.25)), 1)
            for k in range(1, n + 1):
                sense(np.array([*(pose[:2] + seg * k / n), p[2]]))
            pose = np.array([p[0], p[1], p[2]])
    assert step.done
    # the reachable free space of the world is mapped as free
    grid = mapper.to_gridmap()
    reach_truth = (
        Planner(PlannerConfig(algorithm="astar", inflation=INFLATION)).set_map(truth).traversable
    )
    coverage = (grid.free_mask() & reach_truth).sum() / reach_truth.sum()
    assert coverage > 0.98


def test_a_corridor_mouth_gets_a_target_at_the_frontier_not_at_the_near_edge_of_reach():
    # A 1 m start cell whose only exit is a corridor seen from inside as a diagonal edge of
    # known space (the shipped maze's start). The target must be where the corridor can be
    # looked into (about view_distance from it), not the reachable cell nearest the robot
    # within reach_radius.
    grid = walled_box(4.0, 4.0, 0.05)
    add_box(grid, 1.0, 0.05, 1.05, 1.0, value=100)  # the start cell's wall on the right
    add_box(grid, 0.05, 1.0, 3.95, 3.95, value=-1)  # unknown: all above y = 1 ...
    add_box(grid, 1.05, 0.05, 3.95, 1.0, value=-1)  # ... and right of the start cell ...
    add_box(grid, 0.05, 1.0, 1.2, 1.6, value=0)  # ... but the corridor's mouth
    cfg = FrontierConfig(inflation=InflationConfig(robot_radius=0.25, safety_margin=0.05, unknown_is_free=True))
    step = FrontierExplorer(cfg).step(grid, (0.5, 0.5))
    assert step.best is not None
    cells = step.best.cells_xy
    gap = np.min(np.hypot(cells[:, 0] - step.best.target[0], cells[:, 1] - step.best.target[1]))
    assert abs(gap - cfg.view_distance) < 0.1
    assert step.best.target[1] > 1.0  # in the corridor's mouth, not next to the start


def test_targets_keep_the_preferred_margin_where_there_is_room() -> None:
    grid = walled_box(8.0, 4.0, 0.05)
    add_box(grid, 4.0, 0.1, 7.9, 3.9, value=-1)  # unknown beyond x = 4
    robot = (1.0, 0.45)  # beside the bottom wall: the cheapest target is beside it too
    wall_gap = {}
    for preferred in (0.0, 0.15):
        inflation = InflationConfig(robot_radius=0.25, safety_margin=0.05, preferred_margin=preferred)
        step = FrontierExplorer(FrontierConfig(inflation=inflation)).step(grid, robot)
        assert not step.done and len(step.frontiers) == 1
        wall_gap[preferred] = step.frontiers[0].target[1] - 0.1  # from the wall's inner face
    assert wall_gap[0.0] < 0.25 + 0.15
    assert wall_gap[0.15] >= 0.25 + 0.15
