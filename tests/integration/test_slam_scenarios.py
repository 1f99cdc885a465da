"""SLAM end to end: `omnizen scenario --slam` explores a small room through real processes and
saves the SLAM map; `--behaviour navigate --map` then localizes on that map and reaches the
goal. With the lidar, to keep the runs short (sonar + IR SLAM is measured by
benchmarks/bench_slam.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.stack.sim_worlds import small_world

from .conftest import Scenario
from .test_scenarios import assert_reached

pytestmark = pytest.mark.timeout(300)


def slam_room(folder: Path) -> str:
    """4 m x 3 m with a box and a partition off-centre: one way round, not symmetric (navigate
    must find itself on the map globally)."""
    return small_world(folder, "slam_room", (4.0, 3.0), (0.7, 0.7), (3.3, 2.3),
                       boxes=(((2.0, 1.2), (0.5, 0.5)),), walls=(((2.8, 3.0), (2.8, 2.1)),))


def test_explore_with_slam_then_navigate_on_the_saved_map(run_scenario: Scenario, tmp_path: Path) -> None:
    world = slam_room(tmp_path)
    saved = tmp_path / "slam_map"
    code, result = run_scenario(world, "--behaviour", "explore", "--slam", "--lidar", "--max-sim-time", "120",
                                "--save-map", str(saved))
    assert result["outcome"] == "reached" and code == 0, result  # no reachable frontier left
    assert result["collisions"] == 0
    assert result["map_agreement"]["free_centre"] > 0.95 and result["map_agreement"]["false_obstacles"] < 0.01
    slam = result["slam"]
    assert slam["keyframes"] > 0 and slam["loops_false"] == 0
    assert slam["ate_m"] < 0.05 and result["pose_rmse_m"] < 0.1  # on state/pose_map
    assert result["odometry"]["ate_m"] is not None  # fusion's pose, scored beside it
    assert saved.with_suffix(".yaml").exists() and saved.with_suffix(".pgm").exists()

    code, result = run_scenario(world, "--behaviour", "navigate", "--map", str(saved.with_suffix(".yaml")),
                                "--lidar", "--in-process", "--max-sim-time", "120")
    assert_reached(code, result)
    assert result["initial_pose"] is False  # it found itself on the SLAM map
    assert result["pose_error_m"] is not None and result["pose_error_m"] < 0.1
