import math

import numpy as np
import pytest

from omnizen.planners.clearance import InflationConfig
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.planners.rrtstar import RRTStarConfig
from omnizen.planners.smoothing import path_length, smooth_path
from omnizen.planners.synthetic import add_box, random_obstacle_map, walled_box
from omnizen.stack.core.robot import load_robot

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


def test_a_path_that_had_room_is_replanned_when_the_map_takes_it():
    grid = walled_box(6.0, 3.0, 0.05)
    planner = _roomy_planner("astar", preferred=0.15)
    planner.set_map(grid)
    res = planner.plan((1.0, 1.5), (5.0, 1.5))
    assert res.ok and res.details["margin"] == 0.15
    # A wall end turns up 0.32 m beside the path: outside the footprint and the safety
    # margin (0.25 + 0.05 m), inside the room the path was planned with (0.25 + 0.15 m).
    add_box(grid, 2.95, 1.5 + 0.32, 3.05, 3.0)
    planner.set_map(grid)
    assert not planner.path_blocked(res.poses)  # as if planned at the safety margin
    assert planner.path_blocked(res.poses, margin=res.details["margin"])
    replanned = planner.plan((1.0, 1.5), (5.0, 1.5))
    assert replanned.ok and replanned.details["margin"] == 0.15
    assert not planner.path_blocked(replanned.poses, margin=replanned.details["margin"])
    # Only losing more than the safety margin's worth of the room counts: 0.42 m is kept.
    moved = walled_box(6.0, 3.0, 0.05)
    add_box(moved, 2.95, 1.5 + 0.42, 3.05, 3.0)
    planner.set_map(moved)
    assert not planner.path_blocked(res.poses, margin=res.details["margin"])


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


def _roomy_planner(algorithm: str, preferred: float = 0.15) -> Planner:
    inflation = InflationConfig(robot_radius=ROBOT.chassis_radius, safety_margin=0.05,
                                preferred_margin=preferred)
    return Planner(PlannerConfig(algorithm=algorithm, inflation=inflation, time_budget=5.0,
                                 rrtstar=RRTStarConfig(time_budget=5.0)))


def _wall_with_gap(gap: float, gap_centre: float = 2.0) -> object:
    """A 6 m x 4 m box split at x = 3 by a wall with one gap of width `gap` (m)."""
    grid = walled_box(6.0, 4.0, 0.05)
    add_box(grid, 2.9, 0.0, 3.1, gap_centre - gap / 2)
    add_box(grid, 2.9, gap_centre + gap / 2, 3.1, 4.0)
    return grid


@pytest.mark.parametrize("algorithm", ["astar", "rrtstar"])
def test_a_preferred_margin_keeps_paths_off_obstacles_where_there_is_room(algorithm, clearance_of):
    grid = random_obstacle_map(2)
    tight, roomy = _planner(algorithm), _roomy_planner(algorithm, preferred=0.15)
    tight.set_map(grid)
    roomy.set_map(grid)
    a = tight.plan((1.0, 1.0), (9.0, 9.0))
    b = roomy.plan((1.0, 1.0), (9.0, 9.0))
    assert a.ok and b.ok
    assert a.details["margin"] == 0.05 and b.details["margin"] == 0.15
    # The shortest path grazes the safety margin; the roomy one keeps the preferred one.
    assert clearance_of(grid, a.xy) < ROBOT.chassis_radius + 0.10
    assert clearance_of(grid, b.xy) >= ROBOT.chassis_radius + 0.15 - 3e-3
    assert b.length <= roomy.config.detour_limit * a.length


def test_a_gap_only_the_safety_margin_fits_is_still_used():
    gap = 2 * (ROBOT.chassis_radius + 0.05) + 0.1  # fits at 0.05 m of margin, not at 0.15 m
    planner = _roomy_planner("astar")
    planner.set_map(_wall_with_gap(gap))
    res = planner.plan((1.0, 2.0), (5.0, 2.0))
    assert res.ok and res.length < 4.2
    assert res.details["margin"] == 0.05


class _CountedAstar:
    """Wraps a planner's A* to record the clearance map of every search."""

    def __init__(self, planner: Planner) -> None:
        self.planner, self.search, self.on = planner, planner.astar, []
        planner.astar = self  # type: ignore[method-assign]

    def __call__(self, start, goal, cmap=None):
        self.on.append(cmap or self.planner.cmap)
        return self.search(start, goal, cmap)


def test_a_roomy_detour_is_taken_only_when_it_is_not_much_longer():
    # Two gaps: a tight one on the straight line, a wide one off to the side.
    tight = 2 * (ROBOT.chassis_radius + 0.05) + 0.1
    # Through the wide gap: about 1.13x the straight line at 2.6 m, 1.31x at 3.2 m.
    for wide_centre, takes_wide in ((2.6, True), (3.2, False)):
        grid = _wall_with_gap(tight, gap_centre=1.5)
        add_box(grid, 2.9, 1.5 + tight / 2, 3.1, 4.0)  # close the wall above the tight gap
        add_box(grid, 2.9, wide_centre - 0.5, 3.1, wide_centre + 0.5, value=0)  # a 1 m gap
        at_preferred = Planner(PlannerConfig(algorithm="astar", inflation=InflationConfig(
            robot_radius=ROBOT.chassis_radius, safety_margin=0.15)))
        at_preferred.set_map(grid)
        assert at_preferred.plan((1.0, 1.5), (5.0, 1.5)).ok  # a roomy way exists either way
        planner = _roomy_planner("astar")
        planner.set_map(grid)
        searches = _CountedAstar(planner)
        res = planner.plan((1.0, 1.5), (5.0, 1.5))
        assert res.ok
        assert searches.on.count(planner.cmap) == 1  # the safety-margin search is not run twice
        through_wide = bool(np.any(np.abs(np.interp(3.0, res.xy[:, 0], res.xy[:, 1]) - wide_centre) < 0.5))
        assert through_wide == takes_wide, (wide_centre, res.length, res.details["margin"])
        assert res.details["margin"] == (0.15 if takes_wide else 0.05)
