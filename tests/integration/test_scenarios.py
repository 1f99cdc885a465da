"""The main jobs end to end: `omnizen scenario` launches real process groups in the simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from .conftest import Scenario

pytestmark = pytest.mark.timeout(300)


def assert_reached(code: int, result: dict) -> None:
    assert result["outcome"] == "reached", json.dumps(result)
    assert code == 0
    assert result["reached"] is True
    if result["goal"] is not None:  # (a wall-follow lap has none)
        assert math.dist(result["final_pose"][:2], result["goal"]) < 0.5
    assert result["collisions"] == 0
    assert result["min_clearance_m"] > 0.0


def test_planned_navigation_in_the_room_reaches_the_goal(run_scenario: Scenario, tmp_path: Path) -> None:
    picture = tmp_path / "plan.png"
    code, result = run_scenario("room", "--behaviour", "plan", "--plot", str(picture),
                                "--max-sim-time", "120")
    assert_reached(code, result)
    # A planned path is nearly the shortest one (the grid reference is 8-connected, so a
    # smoothed any-angle path may even be a little shorter).
    assert result["path_length_m"] < 1.15 * result["shortest_path_m"]
    assert result["pose_rmse_m"] < 0.1
    assert picture.stat().st_size > 10_000


def test_explore_then_plan_on_the_saved_map(run_scenario: Scenario, tmp_path: Path) -> None:
    saved = tmp_path / "room_map"
    code, result = run_scenario("room", "--behaviour", "explore", "--max-sim-time", "600",
                                "--save-map", str(saved))
    assert result["outcome"] == "reached" and code == 0, result  # no reachable frontier left
    assert result["collisions"] == 0
    assert result["map_agreement"]["free"] > 0.90
    assert result["map_agreement"]["free_centre"] > 0.95  # all the robot can drive through (bench_explore's target)
    assert result["map_agreement"]["false_obstacles"] < 0.02
    assert result["map_agreement"]["walls"] > 0.85  # faces mapped to within a cell (0.92-0.97 in 7 runs)
    assert (tmp_path / "room_map.yaml").exists() and (tmp_path / "room_map.pgm").exists()

    code, result = run_scenario("room", "--behaviour", "plan", "--map", str(tmp_path / "room_map.yaml"),
                                "--goal", "6.2,4.2", "--max-sim-time", "120")
    assert_reached(code, result)


@pytest.mark.parametrize("world", ["empty", "room", "maze", "obstacles", "moving"])
def test_bug2_reaches_the_goal_in_every_shipped_world(run_scenario: Scenario, world: str) -> None:
    # the default limit (600 s): the maze's long route takes ~360 s
    code, result = run_scenario(world, "--behaviour", "bug2")
    assert_reached(code, result)
    assert result["pose_rmse_m"] < 0.2  # it navigated on the fused pose, which stayed honest


def test_bug2_reports_an_enclosed_goal_unreachable(run_scenario: Scenario) -> None:
    code, result = run_scenario("enclosed", "--behaviour", "bug2", "--max-sim-time", "600")
    assert result["outcome"] == "unreachable", result
    assert result["goal_reachable"] is False
    assert code == 0  # correctly reported
    assert result["collisions"] == 0
    assert result["hit_points"], "Bug2 must have hit the enclosure"


def test_wallfollow_exits_the_maze_with_the_right_hand_rule(run_scenario: Scenario) -> None:
    code, result = run_scenario("maze", "--behaviour", "wallfollow", "--max-sim-time", "600")
    assert_reached(code, result)


def test_wallfollow_goes_once_round_the_room(run_scenario: Scenario) -> None:
    code, result = run_scenario("room", "--behaviour", "wallfollow", "--laps", "1", "--max-sim-time", "300")
    assert_reached(code, result)  # the loop closed: back where the walk began, the same way
    assert result["message"] == "completed 1 of 1 laps"
    # Along the room's walls (7 m x 5 m, furniture adds a little): about the perimeter.
    assert 16.0 < result["path_length_m"] < 2 * (7.0 + 5.0) + 6.0


def test_navigate_localizes_on_the_map_then_reaches_the_goal(run_scenario: Scenario) -> None:
    # Not told where it starts: global MCL on sonar + IR while it looks around, then plan + follow.
    code, result = run_scenario("room", "--behaviour", "navigate", "--max-sim-time", "90")
    assert_reached(code, result)
    assert math.dist(result["final_pose"][:2], result["goal"]) <= 0.25
    assert result["localization_time_s"] is not None and result["localization_time_s"] <= 30.0
    assert result["pose_error_m"] <= 0.10


def test_navigate_gives_up_at_once_in_a_symmetric_room(run_scenario: Scenario) -> None:
    # A square empty room looks the same from four poses: the start cannot be found.
    code, result = run_scenario("empty", "--behaviour", "navigate", "--max-sim-time", "60")
    assert result["outcome"] == "not_localized" and code == 1, result
    assert result["sim_time_s"] < 5.0 and result["collisions"] == 0
