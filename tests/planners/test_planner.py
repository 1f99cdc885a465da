import math

import numpy as np
import pytest

from omnizen.planners.clearance import InflationConfig
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.planners.rrtstar import RRTStarConfig
from omnizen.planners.smoothing import path_length, smooth_path
from omnizen.planners.synthetic import add_box, random_obstacle_map, walled_box
from omnizen.stack.robot import load_robot

ROBOT = load_robot()
INFLATION = InflationConfig(robot_radius=ROBOT.chassis_radius, safety_margin=0.05)


def _planner(algorithm: str, budget: float = 5.0) -> Planner:
    """A generous wall-clock budget: these tests judge paths, not speed (see the benchmark),
    and must not fail on a loaded machine. RRT* stops early at its cost threshold anyway."""
    return Planner(
        PlannerConfig(
            algorithm=algorithm,
            inflation=INFLATION,
            time_budget=budget,
            rrtstar=RRTStarConfig(time_budget=budget),
        )
    )


@pytest.mark.parametrize("algorithm", ["astar", "rrtstar"])
@pytest.mark.parametrize("seed", [0, 2, 5])
def test_path_is_valid_and_clears_obstacles_by_the_margin(algorithm, seed, clearance_of):
    grid = random_obstacle_map(seed)
    planner = _planner(algorithm)
    planner.set_map(grid)
    res = planner.plan((1.0, 1.0, 0.0), (9.0, 9.0, math.pi / 2))
    assert res.ok, res.message
    assert res.poses[0, :2] == pytest.approx((1.0, 1.0))
    assert res.poses[-1] == pytest.approx((9.0, 9.0, math.pi / 2))
    assert planner.cmap.path_valid(res.xy)
    # independent check against the occupied cell squares: robot radius + margin, to 3 mm
    assert clearance_of(grid, res.xy) >= INFLATION.inflation_radius - 3e-3
    assert res.length == pytest.approx(path_length(res.xy))
    assert res.length >= math.hypot(8.0, 8.0) - 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_rrtstar_is_close_to_astar(seed):
    grid = random_obstacle_map(seed)
    astar, rrt = _planner("astar"), _planner("rrtstar")
    astar.set_map(grid)
    rrt.set_map(grid)
    a = astar.plan((1.0, 1.0), (9.0, 9.0))
    r = rrt.plan((1.0, 1.0), (9.0, 9.0))
    assert a.ok and r.ok
    assert r.algorithm in ("rrtstar", "astar (shorter)")  # RRT* found a path of its own
    own = float(r.details.get("rrt_length", r.length))  # RRT*'s smoothed path
    assert own <= 1.05 * a.length
    assert r.length <= min(own, 1.05 * a.length) + 1e-9  # the facade keeps the shorter


def test_enclosed_goal_reports_no_path():
    grid = walled_box(6.0, 6.0, 0.05)
    add_box(grid, 3.5, 3.5, 5.5, 3.6)
    add_box(grid, 3.5, 5.4, 5.5, 5.5)
    add_box(grid, 3.5, 3.5, 3.6, 5.5)
    add_box(grid, 5.4, 3.5, 5.5, 5.5)
    for algorithm in ("astar", "rrtstar"):
        planner = _planner(algorithm)
        planner.set_map(grid)
        res = planner.plan((1.0, 1.0), (4.5, 4.5))
        assert not res.ok
        assert res.message.startswith("no path")
        assert res.poses.shape == (0, 3)


def test_goal_inside_an_obstacle_is_no_path_and_near_a_wall_is_snapped():
    grid = walled_box(6.0, 6.0, 0.05)
    add_box(grid, 2.9, 0.0, 3.1, 4.0)
    planner = _planner("astar")
    planner.set_map(grid)
    assert not planner.plan((1.0, 1.0), (3.0, 2.0)).ok
    near_wall = planner.plan((1.0, 1.0), (2.6, 2.0))  # 0.2 m from the wall: inside the margin
    assert near_wall.ok
    assert near_wall.poses[-1, :2] == pytest.approx((2.6, 2.0))


def test_narrow_gap_wider_than_the_robot_plus_margin_is_used():
    grid = walled_box(6.0, 4.0, 0.05)
    gap = 2 * INFLATION.inflation_radius + 0.15
    add_box(grid, 2.9, 0.0, 3.1, 2.0 - gap / 2)
    add_box(grid, 2.9, 2.0 + gap / 2, 3.1, 4.0)
    for algorithm in ("astar", "rrtstar"):
        planner = _planner(algorithm)
        planner.set_map(grid)
        res = planner.plan((1.0, 2.0), (5.0, 2.0))
        assert res.ok and res.length < 4.2
    grid2 = walled_box(6.0, 4.0, 0.05)
    narrow = 2 * INFLATION.inflation_radius - 0.1
    add_box(grid2, 2.9, 0.0, 3.1, 2.0 - narrow / 2)
    add_box(grid2, 2.9, 2.0 + narrow / 2, 3.1, 4.0)
    planner = _planner("astar")
    planner.set_map(grid2)
    assert not planner.plan((1.0, 2.0), (5.0, 2.0)).ok


def test_unknown_space_blocks_unless_configured_free():
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.0, 0.0, 4.0, 4.0, value=-1)
    closed = Planner(PlannerConfig(algorithm="astar", inflation=INFLATION))
    closed.set_map(grid)
    assert not closed.plan((1.0, 2.0), (5.0, 2.0)).ok
    explore = InflationConfig(robot_radius=INFLATION.robot_radius, unknown_is_free=True)
    opened = Planner(PlannerConfig(algorithm="astar", inflation=explore))
    opened.set_map(grid)
    assert opened.plan((1.0, 2.0), (5.0, 2.0)).ok


def test_path_blocked_detects_new_obstacles():
    grid = walled_box(6.0, 4.0, 0.05)
    planner = _planner("astar")
    planner.set_map(grid)
    res = planner.plan((1.0, 2.0), (5.0, 2.0))
    assert not planner.path_blocked(res.poses)
    add_box(grid, 2.9, 1.8, 3.1, 2.2)
    planner.set_map(grid)
    assert planner.path_blocked(res.poses)
    replanned = planner.plan((1.0, 2.0), (5.0, 2.0))
    assert replanned.ok and not planner.path_blocked(replanned.poses)


def test_smoothing_never_lengthens_and_stays_valid():
    grid = random_obstacle_map(4)
    planner = _planner("astar")
    cmap = planner.set_map(grid)
    raw = planner.astar(np.array([1.0, 1.0]), np.array([9.0, 9.0]))
    smooth = smooth_path(raw, cmap)
    assert cmap.path_valid(raw) and cmap.path_valid(smooth)
    assert path_length(smooth) <= path_length(raw) + 1e-9
    assert len(smooth) <= len(raw) + 50


def test_headings_follow_the_tangent_and_end_at_the_goal_heading():
    grid = walled_box(6.0, 6.0, 0.05)
    add_box(grid, 2.9, 0.0, 3.1, 4.0)
    planner = _planner("astar")
    planner.set_map(grid)
    res = planner.plan((1.0, 1.0, 0.0), (5.0, 1.0, -1.0))
    d = np.diff(res.xy, axis=0)
    assert res.poses[:-1, 2] == pytest.approx(np.arctan2(d[:, 1], d[:, 0]))
    assert res.poses[-1, 2] == pytest.approx(-1.0)
    no_yaw = planner.plan((1.0, 1.0, 0.0), (5.0, 1.0, math.nan))
    assert no_yaw.poses[-1, 2] == pytest.approx(no_yaw.poses[-2, 2])
