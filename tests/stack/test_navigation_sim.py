"""Map-based navigation in the MuJoCo simulator, in-process: plan + follow, explore → save → plan,
and navigate (the same map, the start pose not given).

Each run is `ScenarioRunner(..., in_process=True)`: the group's own node classes
(configs/plan.toml: map server, planner, follower; configs/explore.toml: mapper, planner,
follower, explore) with the sim group and the fusion node (encoders + GPS + compass), in this
process on the in-memory bus, in lockstep. The robot navigates on the fused pose; ground
truth only judges the run. configs/navigate.toml has no fusion: global MCL on encoders,
sonar and IR, the planner and follower on its map pose.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from omnizen.sim.maze import maze_world
from tests.stack.sim_worlds import run, small_world, world_file


def small_maze(tmp_path: Path) -> str:
    return world_file(tmp_path, maze_world(3, 3, seed=1, cell=1.0))


@pytest.mark.timeout(120)
@pytest.mark.parametrize("world, algorithm", [("room", "rrtstar"), ("maze3", "astar")])
def test_known_map_navigation_reaches_the_goal_without_touching_anything(world, algorithm, tmp_path):
    if world == "maze3":
        world = small_maze(tmp_path)
    result, runner = run(world, "plan", max_sim_time=60.0,
                         extra_params={"planner": {"algorithm": algorithm, "seed": 1}})
    assert result.outcome == "reached", result.summary()
    assert math.dist(result.final_pose[:2], runner.goal) < 0.1  # the follower's 5 cm, on the estimate
    assert result.collisions == 0 and result.min_clearance_m > 0.02
    # the drive is about as long as the plan: no detours, no oscillation
    path = runner.planned_path
    assert path is not None and len(path) > 1
    planned = float(np.hypot(*np.diff(path[:, :2], axis=0).T).sum())
    assert result.path_length_m < 1.1 * planned + 0.3


@pytest.mark.timeout(120)
def test_explore_then_save_then_plan_on_the_saved_map(tmp_path):
    # With the optional lidar, to keep the test short; sonar + IR exploration is measured by
    # benchmarks/bench_explore.py and tests/integration/test_scenarios.py.
    # a small room with a pillar: exploring it with the lidar takes ~15 s of sim time
    world = small_world(tmp_path, "small_room", (3.0, 2.4), (0.7, 0.7), (2.3, 1.7), boxes=(((1.7, 1.3), (0.4, 0.4)),))
    saved = tmp_path / "small_room_map"
    explored, _ = run(world, "explore", lidar=True, max_sim_time=60.0, save_map=str(saved))
    assert explored.outcome == "reached", explored.summary()  # no reachable frontier left
    assert explored.collisions == 0
    scores = explored.map_agreement
    assert scores is not None
    # the space the robot's centre can reach in the real world is mapped free, not occupied
    assert scores["free_centre"] > 0.95, scores
    assert scores["false_obstacles"] < 0.01, scores

    result, _ = run(world, "plan", map_file=str(saved.with_suffix(".yaml")), max_sim_time=60.0)
    assert result.outcome == "reached" and result.collisions == 0, result.summary()


@pytest.mark.timeout(180)
def test_navigate_finds_itself_on_the_map_then_reaches_the_goal():
    # The room: the robot is not told where it starts; it turns, follows walls until the
    # localizer has converged (and stayed so over 2 s and 1 m), then plans and drives.
    result, runner = run("room", "navigate", max_sim_time=90.0, seed=0)
    assert result.outcome == "reached", result.summary()
    assert result.localization_time_s is not None and result.localization_time_s <= 30.0, result
    assert math.dist(result.final_pose[:2], runner.goal) <= 0.25  # the true position
    assert result.collisions == 0
    assert result.pose_error_m is not None and result.pose_error_m <= 0.10
