"""Map-based navigation in the MuJoCo simulator, in process: plan + follow, explore → save → plan.

Poses are the simulator's ground truth (localisation is tested elsewhere), so these runs
judge the mapper, planners and follower on real sensor models and robot dynamics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.planners.clearance import InflationConfig
from omnizen.planners.gridgraph import cost_to_come
from omnizen.planners.planner import PlannerConfig
from omnizen.stack.core.mapio import load_map, save_map
from omnizen.stack.evaluation.navigation_loop import NavigationLoop
from omnizen.stack.mapping.mapping import MapperConfig, OccupancyMapper

sim_mod = pytest.importorskip("omnizen.sim.simulator")


def _inflation(sim) -> InflationConfig:
    return InflationConfig(robot_radius=sim.robot.chassis_radius, safety_margin=0.05)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("world, algorithm", [("obstacles", "rrtstar"), ("maze", "astar")])
def test_known_map_navigation_reaches_the_goal_without_touching_anything(world, algorithm):
    sim = sim_mod.Simulator(world, seed=0)
    loop = NavigationLoop(sim, PlannerConfig(algorithm=algorithm, inflation=_inflation(sim)))
    result = loop.go_to(sim.world.goal, max_time=120.0, grid=sim.world.occupancy(0.05).to_gridmap())
    assert result.outcome == "reached"
    final = result.truth[-1]
    assert math.dist(final[:2], sim.world.goal) < 0.1
    assert result.collisions == 0 and result.min_clearance > 0.02
    # the drive is about as long as the plan: no detours, no oscillation
    planned = float(np.hypot(*np.diff(result.path[:, :2], axis=0).T).sum())
    assert result.distance < 1.1 * planned + 0.3


@pytest.mark.timeout(120)
def test_explore_then_save_then_plan_on_the_saved_map(tmp_path):
    # With the optional lidar, to keep the test short; sonar + IR exploration is measured by
    # benchmarks/bench_explore.py.
    sim = sim_mod.Simulator("room", seed=1, lidar=True)
    truth = sim.world.occupancy(0.05).to_gridmap()
    mapper = OccupancyMapper(
        MapperConfig(width=truth.width, height=truth.height, origin=truth.origin)
    )
    loop = NavigationLoop(
        sim, PlannerConfig(algorithm="astar", inflation=_inflation(sim)), mapper=mapper
    )
    explored = loop.explore(max_time=400.0)
    assert explored.outcome == "explored"
    assert explored.collisions == 0
    grid = mapper.to_gridmap()
    # the space the robot can reach in the real world is mapped free
    reach = loop.planner.set_map(truth).traversable
    r, c = truth.world_to_cell(*sim.world.start[:2])
    reach &= np.isfinite(cost_to_come(reach, (int(r), int(c))))
    assert (grid.free_mask() & reach).sum() / reach.sum() > 0.95
    assert (grid.occupied_mask() & reach).sum() / reach.sum() < 0.01

    yaml_file, _ = save_map(grid, tmp_path / "room")
    saved = load_map(yaml_file)
    sim.reset()
    nav = NavigationLoop(sim, PlannerConfig(algorithm="rrtstar", inflation=_inflation(sim)))
    result = nav.go_to(sim.world.goal, max_time=60.0, grid=saved)
    assert result.outcome == "reached" and result.collisions == 0
